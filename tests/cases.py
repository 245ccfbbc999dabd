"""Particle sets for the datapath's tests: every kind near its surface, with a
measurement whose force presses along the surface normal (so the log-likelihoods
span the range that matters), plus the edge cases."""
import numpy as np

from golden.model.contact import closest_point
from golden.model.frames import rotvec_to_R
from golden.model.kinds import KINDS, shape_terms
from golden.model.likelihood import Measurement
from golden.model.prior import Noise

GENERAL = [k for k in KINDS.values() if k.code > 2]
NOISE_MODELS = {  # one bitstream, run-time noise: the two s_d and a sensor-like model
    "s_d 0.5 mm": Noise(distance=0.0005), "s_d 2.5 mm (paper)": Noise(),
    "sensors' sigmas": Noise(distance=0.0005, force=1.0, torque=0.05, friction=0.15),
    "wide ends": Noise(distance=0.02, force=30.0, torque=5.0, friction=0.3, max_force=30.0, pull_force=3.0)}


def random_rotation(rng, n):
    v = rng.normal(size=(n, 3))
    v *= (rng.uniform(0, np.pi, n) / np.linalg.norm(v, axis=1))[:, None]
    return rotvec_to_R(v)


def _align(a, b):
    """Rotations taking unit vectors a (n, 3) to b (n, 3)."""
    axis = np.cross(a, b)
    s = np.linalg.norm(axis, axis=1)
    cosang = np.sum(a * b, axis=1)
    ang = np.arctan2(s, cosang)
    axis = np.where(s[:, None] > 1e-12, axis / np.maximum(s, 1e-300)[:, None], np.array([1.0, 0, 0]))
    return rotvec_to_R(axis * ang[:, None])


def shapes(rng, kind, n, smin=0.01, smax=0.1, aspect=6.0):
    """Parameter rows (n, 9) of one kind: semi-axes within [smin, smax], aspect bounded."""
    th = np.zeros((n, 9))
    base = rng.uniform(smin, smax / 2, n)
    for col in (6, 7, 8):
        th[:, col] = np.minimum(base * rng.uniform(1, aspect, n), smax)
    if kind.name in ("sphere", "cylinder"):
        th[:, 6] = rng.uniform(smin, smax, n)
    return th


def surface_batch(rng, n, kinds, r_sigma=0.008, phi=(2.0, 30.0), friction=0.2, seed_meas=None):
    """n particles of the given kinds and one measurement: each particle's contact point
    X is at a signed distance ~N(0, r_sigma) from its surface, its world normal near
    -f. Returns (kind, R_e, p_e, l, delta, c, meas)."""
    kind_objs = [kinds[i] for i in rng.integers(0, len(kinds), n)]
    code = np.array([k.code for k in kind_objs])
    th = np.zeros((n, 9))
    for k in sorted(set(kind_objs), key=lambda k: k.code):
        rows = code == k.code
        th[rows] = shapes(rng, k, int(rows.sum()))
    l, delta = shape_terms(code, th)
    # a surface point per particle: project a random point (radial scaling) onto it
    q0 = rng.normal(size=(n, 3)) * np.maximum(th[:, 6:9], 0.01)
    p_s, _ = closest_point(q0, l, delta)
    plane = code == 0
    p_s[plane] = np.c_[rng.uniform(-0.2, 0.2, (plane.sum(), 2)), np.zeros(plane.sum())]
    ne = l * p_s
    ne[plane] = [0, 0, 1]
    nrm = np.linalg.norm(ne, axis=1)
    bad = nrm == 0
    ne[bad], nrm[bad] = [0, 0, 1], 1
    ne /= nrm[:, None]
    # the tool: a random pose; the force along -n_world plus some friction
    Rm = random_rotation(rng, 1)[0]
    pm = rng.uniform(-0.3, 0.3, 3)
    c = rng.uniform(0.08, 0.15, n)
    X = pm + c[:, None] * Rm[:, 2]
    fdir = rng.normal(size=3)
    fdir /= np.linalg.norm(fdir)
    n_world = fdir + 0.05 * rng.normal(size=(n, 3))
    n_world /= np.linalg.norm(n_world, axis=1)[:, None]
    R_e = _align(ne, n_world) @ rotvec_to_R(ne * rng.uniform(-np.pi, np.pi, n)[:, None])
    r = rng.normal(0, r_sigma, n)
    q = p_s + r[:, None] * ne
    p_e = X - np.einsum("nij,nj->ni", R_e, q)
    mag = rng.uniform(*phi)
    t = np.cross(fdir, rng.normal(size=3))
    f_world = mag * fdir + friction * mag * t / np.linalg.norm(t) + rng.normal(0, 0.5, 3)
    lever = c.mean() * Rm[:, 2]
    m_world = np.cross(lever, f_world) + rng.normal(0, 0.1, 3)
    meas = Measurement(Rm, pm, f_world, m_world)
    return code, R_e, p_e, l, delta, c, meas


def float_distance(code, R_e, p_e, l, delta, c, meas):
    """The float model's signed distance of each particle (plane: q_3)."""
    X = meas.p_m + c[:, None] * meas.R_m[:, 2]
    q = np.einsum("nji,nj->ni", R_e, X - p_e)
    _, r = closest_point(q, l, delta)
    r = np.where(code == 0, q[:, 2], r)
    return r


def edge_batch(rng, kinds, n_each=6):
    """Edge cases of every kind: the contact point at the centre, on each axis (inside
    and outside), on a pole's plane (the bracket's end: the hard case), far away, at the
    edge of the position format (saturation), and shapes the datapath does not support.
    Same return as ``surface_batch``; a second measurement with a saturating force."""
    code, R_e, p_e, l, delta, c, meas = surface_batch(rng, n_each * len(kinds) * 8, kinds)
    X = meas.p_m + c[:, None] * meas.R_m[:, 2]
    semi = 1.0 / np.sqrt(np.maximum(np.abs(l), 1e-12))
    semi = np.where(l == 0, 0.05, semi)
    q = np.zeros_like(X)
    case = np.arange(code.size) % 8
    axis = rng.integers(0, 3, code.size)
    scale = rng.choice([0.3, 0.9, 1.0, 1.1, 2.0], code.size)
    rows = np.arange(code.size)
    q[case == 1] = 0.0                                              # centre / apex
    on_axis = case == 2
    q[rows[on_axis], axis[on_axis]] = (scale * semi[rows, axis])[on_axis]   # on an axis
    pole = case == 3                                                # q_k = 0: hard case
    q[pole] = rng.normal(size=(pole.sum(), 3)) * semi[pole] * 0.5
    q[rows[pole], axis[pole]] = 0.0
    far = case == 4
    q[far] = rng.normal(size=(far.sum(), 3)) * 0.5                  # far away
    sat = case == 5
    q[sat] = np.sign(rng.normal(size=(sat.sum(), 3))) * 7.9        # position format's edge
    keep = case >= 6                                                # on the surface, as drawn
    q_keep = np.einsum("nji,nj->ni", R_e, X - p_e)
    q[keep] = q_keep[keep]
    p_e = X - np.einsum("nij,nj->ni", R_e, q)
    p_e = np.clip(p_e, -7.99, 7.99)
    unsup = (case == 0) & (code > 2)                                # aspect 20, or 4 mm
    l[unsup] = l[unsup] * np.array([1.0, 400.0, 1.0]) if unsup.any() else l[unsup]
    c = c.copy()
    c[(case == 0) & (code <= 2)] = 0.0                              # zero probe length
    return code, R_e, p_e, l, delta, c, meas


def saturating_measurement(meas):
    """The same tool pose with a force and moment at the edge of their formats."""
    from golden.model.likelihood import Measurement as M
    return M(meas.R_m, meas.p_m, np.array([127.0, -127.0, 127.0]), np.array([120.0, -120.0, 3.0]))


def worst_errors(noise, kinds, rounds=6, seed=7, n=2000):
    """The fixed-point model against float on ``rounds`` batches of ``surface_batch``
    (every kind drawn, so the cases do not depend on ``kinds``), p_e re-anchored at p_m as
    the backends do. Per kind: the largest distance error where |r| <= 20 mm, the
    largest log-likelihood error where log L > -50, and the count of the latter. A
    point where float itself moves by more than 0.05 when the object moves 1 um (the
    medial axis, where the closest point jumps between two branches) is not a precision
    question: skipped."""
    from golden.fixed import formats as FX
    from golden.fixed.host import anchor_point, prepare_measurement, prepare_particles
    from golden.fixed.model import FixedModel
    from golden.model.likelihood import Constants, log_lik
    model, const, F = FixedModel(noise), Constants.from_noise(noise), FX.FORMATS
    rng = np.random.default_rng(seed)
    worst_r, worst_ll, seen = {}, {}, {}
    for _ in range(rounds):
        batch = surface_batch(rng, n, list(KINDS.values()))
        code, R_e, p_e, l, delta, c, m = batch
        regs = prepare_particles(*batch[:-1], anchor=anchor_point(m.p_m))
        ll, r, flags = model.evaluate_regs(regs, prepare_measurement(m, const))
        ll, r = F["ll"].real(ll), F["pos"].real(r)
        llf, _ = log_lik(*batch, const)
        rf = float_distance(*batch)
        assert not np.any(flags & FX.FLAG_OVERFLOW)
        err = np.abs(ll - llf)
        for i in np.flatnonzero((llf > -50) & (err > 0.05)):
            moved = [log_lik(code[i:i + 1], R_e[i:i + 1], p_e[i:i + 1] + d, l[i:i + 1], delta[i:i + 1],
                             c[i:i + 1], m, const)[0][0] for d in 1e-6 * np.eye(3)]
            if max(abs(v - llf[i]) for v in moved) > 0.05:
                err[i] = 0.0
        for k in kinds:
            s = code == k.code
            mr, ml = s & (np.abs(rf) <= 0.02), s & (llf > -50)
            seen[k.name] = seen.get(k.name, 0) + int(ml.sum())
            worst_r[k.name] = max(worst_r.get(k.name, 0), np.abs(r - rf)[mr].max(initial=0.0))
            worst_ll[k.name] = max(worst_ll.get(k.name, 0), err[ml].max(initial=0.0))
    return worst_r, worst_ll, seen
