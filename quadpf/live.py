"""The filter from Python, one sample at a time (``docs/interfaces.md``, "Python API"):

    with quadpf.Filter("build/prior.json", particles=4096) as f:
        for sample in samples:            # mappings or NamedTuples of the CSV's columns
            step = f.step(sample)         # step.prob, step.map, step.estimate
        doc = f.result()                  # the result file's content, refined

The same ``golden.model.filter.Run`` as ``quadpf run``: a file and its samples give the
same probabilities for the same seed.
"""
import gc
import json
import time
from pathlib import Path
from typing import NamedTuple

from golden.model.filter import FilterConfig, Run
from golden.model.prior import Prior

from .backends import make_backend
from .io import read_prior, result_document
from .io.prior import parse_prior
from .io.sample import sample_from

__all__ = ["Filter", "Step", "LIVE_BUDGET"]

LIVE_BUDGET = 1.0  # the live default: a step's resample-move work at most this many times its own likelihood's


class Step(NamedTuple):
    """One filtered sample: its time, P(O_k) per name of the prior (``no_contact``
    first), the most probable name, that object's current estimate (``params``/``std``
    by the prior's names and ``probe_length``; for ``no_contact`` the probe length
    only) and the step's wall time in ms."""
    t: float
    prob: dict
    map: str
    estimate: dict | None
    latency_ms: float


def load_prior(prior):
    """A ``Prior`` from a prior file's path, its parsed JSON (a dict) or a ``Prior``."""
    if isinstance(prior, Prior):
        return prior
    if isinstance(prior, dict):
        return parse_prior(json.dumps(prior), "<prior dict>")
    if isinstance(prior, (str, Path)):
        return read_prior(prior)
    raise TypeError(f"prior must be a path, a dict or a Prior, not {type(prior).__name__}")


class Filter:
    """The particle filter over ``prior`` fed one sample at a time. ``backend`` a name
    of ``quadpf.backends.BACKENDS`` (its options as keyword arguments, e.g.
    ``simulator="verilator"``); ``move_budget`` the resample-move's likelihood
    evaluations per step (``FilterConfig.move_budget``; None moves every particle at its
    resampling, as ``quadpf run`` does by default)."""

    def __init__(self, prior, particles=20000, backend="float", seed=0, move_budget=None, **backend_options):
        self.prior = load_prior(prior)
        self.config = FilterConfig(particles=particles, move_budget=move_budget)
        self._backend = make_backend(backend, self.prior, **backend_options)
        try:
            self.run = Run(self.prior, self.config, seed, self._backend)
            self.run.filter.warm_up()
        except BaseException:
            self._backend.close()
            raise
        # Python's full garbage collection walks every object alive, the compiler's
        # hundreds of thousands among them: 50-80 ms in the middle of a step. What
        # exists now lives as long as the process anyway.
        gc.collect()
        gc.freeze()
        self.names = self.run.names

    def step(self, sample, settle=True):
        """Filter one sample (a mapping or NamedTuple of the demonstration's columns, or
        a sequence in their order); returns its ``Step``. A bad sample raises
        ``quadpf.io.sample.SampleError`` and leaves the filter as it was. With
        ``settle=False`` the step's housekeeping (resampling, moves) is left for
        ``settle()`` or the next step, so the answer comes first: the same filter."""
        t0 = time.perf_counter()
        s = sample_from(sample, len(self.run) + 1, after=self.run.t[-1] if len(self.run) else None)
        prob = self.run.step(s.t, s.p, s.q, s.wrench, settle=False)
        j = int(prob.argmax())
        est = self.run.estimate(j)  # at the answer, as the stream's line has it
        if settle:
            self.run.settle()
        return Step(s.t, {n: float(p) for n, p in zip(self.names, prob)}, self.names[j], est,
                    1e3 * (time.perf_counter() - t0))

    def settle(self):
        """The last step's housekeeping, if ``step(settle=False)`` left it."""
        self.run.settle()

    def __len__(self):
        return len(self.run)

    def result(self, refine=True):
        """The result file's content (``docs/interfaces.md``, "Result file") of the
        samples so far; with ``refine`` the environment model is the batch refinement."""
        return result_document(self.run.result(refine))

    def close(self):
        self._backend.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
