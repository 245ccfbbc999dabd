"""Which evaluations the datapath flags, and why: a likelihood backend that wraps the
bit-accurate model and counts, over a run, each flag bit and each saturating node that
clipped (``make scenes --fixed``'s breakdown of the flagged evaluations).

An ll at its floor (FLAG_FAR: a contact far beyond the residue's clamp) or an
unsupported general quadric is the model's verdict, not a fault; a clipped intermediate
(FLAG_OVERFLOW) is a format too narrow for the data, and the node says which."""
from dataclasses import dataclass, field

import numpy as np

from ..model.backend import BackendBase, Geometry
from . import formats as FX
from .dataflow import evaluate
from .host import prepare
from .model import FixedModel

__all__ = ["FlagCensus"]

BITS = {"degenerate": FX.FLAG_DEGENERATE, "overflow": FX.FLAG_OVERFLOW, "far": FX.FLAG_FAR,
        "unsupported": FX.FLAG_UNSUPPORTED}
NAMED_MAX = 20000  # per step: the overflowing rows re-evaluated node by node (the slow NumPy path)


@dataclass
class FlagCensus(BackendBase):
    """A ``FixedModel`` that counts its flags: ``bits`` (name -> evaluations with the
    bit), ``clipped`` (node -> clipped evaluations, from the overflowing rows)."""
    model: FixedModel
    bits: dict = field(default_factory=lambda: dict.fromkeys(BITS, 0))
    clipped: dict = field(default_factory=dict)

    @property
    def name(self):
        return self.model.name

    def log_lik(self, geometry, meas, const):
        ll, flags = self.model.log_lik(geometry, meas, const)
        for k, b in BITS.items():
            self.bits[k] += int(np.count_nonzero(flags & b))
        rows = np.flatnonzero(flags & FX.FLAG_OVERFLOW)[:NAMED_MAX]
        if rows.size:
            sub = Geometry(*(np.asarray(a)[rows] for a in geometry))
            particle, meas_regs = prepare(*sub, meas, const, self.model.general)
            evaluate(self.model.graph, particle, meas_regs, clips=self.clipped, tables=self.model.tables)
        return ll, flags

    def log_lik_sum(self, geometry, batch, const):
        return self.model.log_lik_sum(geometry, batch, const)

    def close(self):
        self.model.close()

    def to_json(self):
        return {"bits": dict(self.bits), "clipped_nodes": dict(sorted(self.clipped.items(), key=lambda kv: -kv[1]))}
