"""Constants and factories the test files share (no test file imports another).

- ``NOISE``, ``CONST``: the datapath tests' noise model (s_d 0.5 mm, the paper's wrench
  sigmas) and its constants; ``CLOSED``: the closed-form kinds (plane, sphere, cylinder);
  ``MODEL``: the bit-accurate closed-form lane for ``NOISE``;
- ``batch``, ``batch_and_meas``: registers of near-surface particles (every seventh
  no contact) and of their measurement;
- ``numpy_summary``, ``assert_results_equal``: the engine's summaries in NumPy, and
  results compared with the failing rows named;
- ``random_frames``: (cmd, payload) pairs of every length, half of them starting
  with a sync byte.
"""
import numpy as np
from cases import surface_batch

from golden.fixed.host import prepare_measurement, prepare_particles
from golden.fixed.model import FixedModel
from golden.model.kinds import KINDS
from golden.model.likelihood import Constants
from golden.model.prior import Noise
from hdl.lane import particle_layout
from hdl.top import N_KINDS
from quadpf import protocol as p

NOISE = Noise(distance=0.0005)
CONST = Constants.from_noise(NOISE)
CLOSED = list(KINDS.values())[:3]  # plane, sphere, cylinder
MODEL = FixedModel(NOISE, general=False)
P_LAYOUT = particle_layout(MODEL.graph)


def batch(seed, n):
    """Particle registers of n near-surface particles (every seventh: no contact) and
    the measurement's registers."""
    regs, mregs, _ = batch_and_meas(seed, n)
    return regs, mregs


def batch_and_meas(seed, n):
    rng = np.random.default_rng(seed)
    code, *geo, meas = surface_batch(rng, n, CLOSED)
    code = np.where(np.arange(n) % 7 == 3, -1, code)
    return (prepare_particles(code, *geo, general=False), prepare_measurement(meas, CONST),
            meas)


def numpy_summary(kind, ll, flags):
    max_ll = np.full(N_KINDS, -(1 << 23), np.int64)
    count = np.zeros(N_KINDS, np.int64)
    flag_count = np.zeros((N_KINDS, 4), np.int64)
    for k in range(N_KINDS):
        sel = kind == k
        count[k] = sel.sum()
        if sel.any():
            max_ll[k] = ll[sel].max()
        for b in range(4):
            flag_count[k, b] = ((flags[sel] >> b) & 1).sum()
    return max_ll, count, flag_count


def assert_results_equal(got, want):
    for name, a, b in zip(("ll", "r", "flags"), want, got):
        bad = np.flatnonzero(a != b)
        assert bad.size == 0, f"{name} differs at {bad[:5]}: model {a[bad[:5]]}, board {b[bad[:5]]}"


def random_frames(rng, n, max_len):
    """n (cmd, payload) pairs of a ``random.Random``: lengths 0, 1, ``max_len`` and
    random ones, every other payload starting with 0xA5, which must not look like a sync
    byte."""
    lengths = [0, 1, max_len] + [rng.randrange(max_len + 1) for _ in range(n - 3)]
    return [(rng.randrange(256), bytes([p.SYNC] * (i % 2)) + rng.randbytes(k - i % 2)
             if k else b"") for i, k in enumerate(lengths)]
