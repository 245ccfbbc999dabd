"""A demonstration: the measured tool pose and wrench at each step, what the filter
reads; read from a file (``quadpf.io``) or made by the synthesiser
(``golden.scenes.synth``), which also gives its prior and its ground truth."""
from dataclasses import dataclass, fields, replace

import numpy as np

from .likelihood import Measurement
from .prior import Prior

__all__ = ["QUAT_TOL", "Truth", "Demonstration"]

QUAT_TOL = 1e-3  # a quaternion whose norm is further than this from 1 is an error


def _frozen(a):
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class Truth:
    """A synthetic demonstration's ground truth: the true probe length, each object's
    name, kind and parameters (the prior file's names), and per step the true tip,
    normal force (0 out of contact), tool pose (p, q) and noise-free wrench in {t}."""
    probe_length: float
    objects: tuple
    tip: np.ndarray
    normal_force: np.ndarray
    p: np.ndarray
    q: np.ndarray
    wrench: np.ndarray

    def __post_init__(self):
        for f in fields(self):
            if isinstance(getattr(self, f.name), np.ndarray):
                object.__setattr__(self, f.name, _frozen(getattr(self, f.name)))

    def __getitem__(self, k):
        return replace(self, **{f.name: getattr(self, f.name)[k] for f in fields(self)
                                if isinstance(getattr(self, f.name), np.ndarray)})


@dataclass(frozen=True, eq=False)
class Demonstration:
    """``t`` (T,) s strictly increasing; ``p`` (T, 3) m and ``q`` (T, 4) (qw, qx, qy, qz),
    unit norm within ``QUAT_TOL``, the pose of the tool frame {t} in the world;
    ``wrench`` (T, 6) (fx, fy, fz, mx, my, mz), N and Nm, on the probe in {t} about its
    origin; ``labels`` the true object name (or ``no_contact``) per step, or None:
    ground truth for scoring, which the filter never reads. ``source`` names where it
    came from (a file's path), ``prior`` and ``truth`` are the synthesiser's.

    The arrays are read-only copies; a fault is a ValueError naming the array and the
    index."""
    t: np.ndarray
    p: np.ndarray
    q: np.ndarray
    wrench: np.ndarray
    labels: tuple | None = None
    source: str = ""
    prior: Prior | None = None
    truth: Truth | None = None

    def __post_init__(self):
        t = _frozen(self.t)
        if t.ndim != 1 or t.size == 0:
            raise ValueError(f"t must be a non-empty 1-d array, got shape {t.shape}")
        n = t.size
        arrays = {"t": t}
        for name, m in (("p", 3), ("q", 4), ("wrench", 6)):
            a = _frozen(getattr(self, name))
            if a.shape != (n, m):
                raise ValueError(f"{name} must have shape ({n}, {m}), got {a.shape}")
            arrays[name] = a
        for name, a in arrays.items():
            if not np.isfinite(a).all():
                raise ValueError(f"{name} holds NaN or infinity at index "
                                 f"{tuple(int(i) for i in np.argwhere(~np.isfinite(a))[0])}")
        if n > 1 and not (np.diff(t) > 0).all():
            k = int(np.flatnonzero(np.diff(t) <= 0)[0]) + 1
            raise ValueError(f"t must be strictly increasing; t[{k}] = {t[k]!r} <= t[{k - 1}] = "
                             f"{t[k - 1]!r}")
        norm = np.linalg.norm(arrays["q"], axis=1)
        if (np.abs(norm - 1) > QUAT_TOL).any():
            k = int(np.flatnonzero(np.abs(norm - 1) > QUAT_TOL)[0])
            raise ValueError(f"q[{k}] has norm {norm[k]:.6g}; it must be 1 within {QUAT_TOL:g}")
        labels = self.labels
        if labels is not None:
            labels = tuple(labels)
            if len(labels) != n:
                raise ValueError(f"labels has {len(labels)} entries, expected {n}")
            for k, s in enumerate(labels):
                if not isinstance(s, str) or not s or s != s.strip() or "\n" in s or "\r" in s:
                    raise ValueError(f"labels[{k}] = {s!r}: a label must be a non-empty string "
                                     f"without surrounding whitespace or line breaks")
        for name, a in arrays.items():
            object.__setattr__(self, name, a)
        object.__setattr__(self, "labels", labels)

    def __len__(self):
        return len(self.t)

    def __getitem__(self, k):
        """The steps of the slice ``k``, as a demonstration of their own."""
        if not isinstance(k, slice):
            raise TypeError(f"a demonstration is sliced by steps, not indexed by {type(k).__name__}")
        return replace(self, t=self.t[k], p=self.p[k], q=self.q[k], wrench=self.wrench[k],
                       labels=None if self.labels is None else self.labels[k],
                       truth=None if self.truth is None else self.truth[k])

    def measurement(self, k):
        """Step k as the filter takes it (the wrench in the world, once)."""
        return Measurement.from_sample(self.p[k], self.q[k], self.wrench[k])
