"""The likelihood backend: the seam between the filter and whatever evaluates its
particles (the float model here, ``golden.fixed.model.FixedModel``,
``sim.harness.RtlModel``, the board's ``quadpf.driver.Driver``).

Rules every backend keeps (``docs/interfaces.md``, "Likelihood backends"):

1. ``log_lik(geometry, meas, const)`` returns ``(log L, flags)`` of every particle,
   float64 (N,) and uint8 (N,), for one measurement; a backend of the datapath returns
   its own numbers, which need not equal the float model's.
2. ``log_lik_sum(geometry, batch, const)`` returns sum_h w_h log L(z_h) (N,) over a
   ``Batch`` of weighted measurements (the resample-move's history), with the same
   numbers as ``log_lik``'s.
3. ``close()`` releases what the backend holds (a simulator, a serial port); a closed
   backend is not called again. Every backend is a context manager that closes itself.
4. ``name`` is the result file's ``backend``.
"""
from typing import NamedTuple, Protocol

import numpy as np

from .likelihood import Batch, Constants, Measurement, log_lik, log_lik_sum

__all__ = ["Geometry", "LikelihoodBackend", "BackendBase", "FloatModel", "check_backend"]


class Geometry(NamedTuple):
    """The particles' host-side geometry (``golden.model.kinds.geometry`` and c):
    kind codes (N,) int (-1: no contact), R_e (N, 3, 3), p_e (N, 3), l (N, 3),
    delta (N,), c (N,) the probe lengths."""
    kind: np.ndarray
    R_e: np.ndarray
    p_e: np.ndarray
    l: np.ndarray
    delta: np.ndarray
    c: np.ndarray


class LikelihoodBackend(Protocol):
    """What the filter calls to weigh its particles (the module's rules)."""
    name: str

    def log_lik(self, geometry: Geometry, meas: Measurement, const: Constants) -> tuple:
        """(log L, flags) of every particle for one measurement."""

    def log_lik_sum(self, geometry: Geometry, batch: Batch, const: Constants) -> np.ndarray:
        """sum_h w_h log L(z_h) of every particle over a batch."""

    def close(self) -> None:
        """Release the backend's resources."""

    def __enter__(self): ...

    def __exit__(self, *exc): ...


_MEMBERS = ("name", "log_lik", "log_lik_sum", "close", "__enter__", "__exit__")


def check_backend(backend):
    """``backend`` if it has every member of :class:`LikelihoodBackend`, else a
    TypeError naming the ones it lacks."""
    missing = [m for m in _MEMBERS if not hasattr(backend, m)]
    if missing:
        raise TypeError(f"{type(backend).__name__} is not a likelihood backend: it lacks "
                        f"{', '.join(missing)} (golden.model.backend.LikelihoodBackend)")
    return backend


class BackendBase:
    """A backend's context manager and a ``close`` with nothing to release."""

    def close(self):
        """Nothing to release."""

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class FloatModel(BackendBase):
    """The float golden model (``golden.model.likelihood``), the reference."""
    name = "float"

    def log_lik(self, geometry, meas, const):
        return log_lik(*geometry, meas, const)

    def log_lik_sum(self, geometry, batch, const):
        return log_lik_sum(*geometry, batch, const)
