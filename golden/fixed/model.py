"""The ``fixed`` likelihood backend: the bit-accurate model of the datapath."""
from dataclasses import dataclass

import numpy as np

from ..model.backend import BackendBase
from ..model.likelihood import Measurement
from ..model.prior import Noise
from . import formats as FX
from .dataflow import evaluate
from .formats import FORMATS as F
from .host import anchor_point, cone_table, flags_of, pe_registers, prepare, prepare_measurement, prepare_particles
from .lane import CONE_TABLE, build_lane

MEASURED_CACHE = 4096  # measurements whose registers a FixedModel keeps


@dataclass
class FixedModel(BackendBase):
    """The bit-accurate model as a likelihood backend of the golden filter
    (``golden.model.backend.LikelihoodBackend``: floats in, floats and flags out)."""
    noise: Noise = Noise()
    steps: int = FX.BISECTION_STEPS
    general: bool = True
    name = "fixed"

    def __post_init__(self):
        self.graph = build_lane(self.steps, self.general)
        self.tables = {CONE_TABLE: cone_table(self.noise)}  # (checks the noise model)
        self._measured = {}  # a batch's measurement registers, by the measurement and the noise model

    def _measurement(self, batch, h, const):
        """``prepare_measurement`` of the batch's h-th measurement, once per measurement
        and noise model: a resample-move's episode is the same few dozen every step, and
        quantising them in Python was most of a live step (30 of 60 ms at 4,096 particles)."""
        key = (batch.R_m[h].tobytes(), batch.p_m[h].tobytes(), batch.force[h].tobytes(),
               batch.torque[h].tobytes(), const)
        regs = self._measured.get(key)
        if regs is None:
            if len(self._measured) >= MEASURED_CACHE:
                self._measured.clear()
            regs = self._measured[key] = prepare_measurement(
                Measurement(batch.R_m[h], batch.p_m[h], batch.force[h], batch.torque[h]), const)
        return regs

    def evaluate_regs(self, particle, meas_regs):
        """Integer registers in, integer outputs (ll, r) and flags out."""
        out, ovf = evaluate(self.graph, particle, meas_regs, tables=self.tables)
        return out["ll"], out["r"], flags_of(out, ovf)

    def log_lik(self, geometry, meas, const):
        """``golden.model.likelihood.log_lik`` through the datapath: (log L, flags)."""
        ll, _, flags = self.evaluate_regs(*prepare(*geometry, meas, const, self.general))
        return F["ll"].real(ll), flags

    def log_lik_sum(self, geometry, batch, const):
        """``golden.model.likelihood.log_lik_sum`` (the resample-move's batch) with this model's
        numbers. Always the NumPy model: in the ``rtl`` backend too, the move's history
        re-evaluations are the host's (bit-equal to the datapath, by test), so the
        simulated RTL computes every measurement update and the run fits its time."""
        kind, R_e, p_e, l, delta, c = geometry
        n, H = kind.shape[0], batch.weight.shape[0]
        regs = prepare_particles(kind, R_e, p_e, l, delta, c, self.general)
        metas = [self._measurement(batch, h, const) for h in range(H)]
        # one evaluation over the n x H (particle, measurement) pairs; only p_e depends
        # on the measurement (its anchor), once per anchor cell
        pes = {}
        for h in range(H):
            a = anchor_point(batch.p_m[h])
            if tuple(a) not in pes:
                pes[tuple(a)] = pe_registers(kind, R_e, np.asarray(p_e, dtype=float), l, a)
        per_h = [pes[tuple(anchor_point(batch.p_m[h]))] for h in range(H)]
        tiled = {k: (np.concatenate([pe[k] for pe in per_h]) if k in per_h[0] else np.tile(v, H))
                 for k, v in regs.items()}
        meas = {k: np.repeat(np.array([m[k] for m in metas], dtype=np.int64), n) for k in metas[0]}
        out, _ = evaluate(self.graph, tiled, meas, tables=self.tables)
        return F["ll"].real(out["ll"]).reshape(H, n).T @ batch.weight
