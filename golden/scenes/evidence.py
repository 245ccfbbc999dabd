"""The batch evidence over a stretch where the filter was confidently wrong: is the filter
true to its model there, or is it a defect?

Over the stretch's steps, each hypothesis's marginal likelihood under the filter's own
model (its likelihood, with the sensor noise the run measured,
``RunResult.sensor_noise``): no contact's is exact; an object's integrates its prior
box (and the probe length's posterior at the end of the run), estimated by importance
sampling from the births' measurement-driven proposal (golden/model/births.py) at a few
of the stretch's measurements, the best of those estimates kept. Where the wrong
hypothesis's evidence is at least 9 times the label's (the odds at which P(truth) < 0.1
is no more than the data say), the data favour it and a filter true to its model
follows them; otherwise (the label's larger, or the two within that factor, as scene
07's elliptic cylinder, whose first contacts a circular one explains about as well) the
filter should not have been that sure of the other. The label's log-likelihood at the
true object and probe length is reported beside it.
"""
import math
from dataclasses import replace

import numpy as np

from ..model.births import Births, Space
from ..model.kinds import KINDS, geometry, params_row
from ..model.likelihood import Batch, Constants, log_lik, log_lik_none, log_lik_sum
from ..model.prior import NO_CONTACT

__all__ = ["stretch_evidence"]

DRAWS = 4000  # proposal draws per anchor measurement
DECIDES = math.log(9.0)  # the data favour a hypothesis when its evidence is 9 times the other's
ANCHORS = 3  # measurements of the stretch the proposal is built at


def _logmeanexp(x):
    top = np.max(x)
    return float(top + np.log(np.mean(np.exp(x - top)))) if np.isfinite(top) else -np.inf


def _constants(demo, result):
    noise = demo.prior.noise
    sn = result.sensor_noise
    if sn:
        noise = replace(noise, unloaded_force=sn["force"], unloaded_torque=sn["torque"])
    return Constants.from_noise(noise)


def _at_truth(demo, const, meas, name):
    o = next(o for o in demo.truth.objects if o["name"] == name)
    args = geometry(np.array([KINDS[o["kind"]].code]), params_row(o["params"])[None])
    c = np.array([demo.truth.probe_length])
    return float(sum(log_lik(*args, c, m, const)[0][0] for m in meas))


def _evidence(demo, result, const, meas, name, rng):
    """log p(stretch | object ``name``), its prior box and c's final posterior."""
    space = Space(demo.prior)
    j = demo.prior.names.index(name)
    births = Births(space, demo.prior.noise, rng)
    batch = Batch.stack(meas, np.ones(len(meas)), const)
    c_memory = (result.probe_length.mean, result.probe_length.std ** 2)
    best = -np.inf
    for a in np.unique(np.linspace(0, len(meas) - 1, ANCHORS).round().astype(int)):
        theta, c, log_ratio = births.draw(np.full(DRAWS, j), [None] * (space.n_obj + 1), c_memory, meas[a])
        ll = log_lik_sum(*geometry(np.full(DRAWS, space.kind_of[j]), theta), c, batch, const)
        best = max(best, _logmeanexp(np.where(np.isfinite(log_ratio), log_ratio + ll, -np.inf)))
    return best


def stretch_evidence(demo, result, stretch, seed=0):
    """For one of score.calibration's stretches: ``{"label", "given_to"}`` the two
    hypotheses' log evidence over it, ``label_at_truth`` the label's log-likelihood at
    the truth (None for no contact), and ``data_favour``: the name whose evidence is at
    least 9 times the other's, or None."""
    t = np.asarray(demo.t)
    steps = np.flatnonzero((t >= stretch["from_s"] - 1e-9) & (t <= stretch["to_s"] + 1e-9))
    meas = [demo.measurement(k) for k in steps]
    const = _constants(demo, result)
    rng = np.random.default_rng(seed)
    ev = {}
    for key in ("label", "given_to"):
        name = stretch[key]
        ev[key] = (float(sum(log_lik_none(m, const) for m in meas)) if name == NO_CONTACT
                   else _evidence(demo, result, const, meas, name, rng))
    truth = None if stretch["label"] == NO_CONTACT else _at_truth(demo, const, meas, stretch["label"])
    gap = ev["given_to"] - ev["label"]
    favour = stretch["given_to"] if gap >= DECIDES else stretch["label"] if gap <= -DECIDES else None
    return {**ev, "label_at_truth": truth, "data_favour": favour}
