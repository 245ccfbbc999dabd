"""The built-in synthetic demonstration: timing, geometry, wrench model, noise and prior.

Geometry is recomputed here from the issue's numbers, independently of golden.scenes.demo.
"""
from itertools import groupby
from operator import attrgetter

import numpy as np
import pytest

from golden.model.frames import euler_to_R, quat_to_R
from golden.model.kinds import KINDS
from golden.model.prior import Noise
from golden.scenes.demo import make_demo

C = 0.1025
MU = 0.25
R_TABLE, P_TABLE = euler_to_R(0.03, -0.02, 0.0), np.array([0.0, 0.0, 0.010])
R_DRUM, P_DRUM, R_D = euler_to_R(0.02, 0.0, -0.05), np.array([0.20, 0.0, 0.075]), 0.05
DRUM_Y = (-0.16, 0.04)  # the drum is a finite cylinder (it would cut the ball otherwise)
P_BALL, R_B = np.array([0.17, 0.16, 0.055]), 0.045
NAMES = ("table", "drum", "ball")


def surface_distance(name, X):
    """Signed distance of points X (..., 3) to an object (finite drum), > 0 outside."""
    if name == "table":
        return (X - P_TABLE) @ R_TABLE[:, 2]
    if name == "ball":
        return np.linalg.norm(X - P_BALL, axis=-1) - R_B
    q = (X - P_DRUM) @ R_DRUM
    dr = np.hypot(q[..., 0], q[..., 2]) - R_D
    dy = np.maximum(DRUM_Y[0] - q[..., 1], q[..., 1] - DRUM_Y[1])
    outside = np.hypot(np.maximum(dr, 0), np.maximum(dy, 0))
    return np.where((dr <= 0) & (dy <= 0), np.maximum(dr, dy), outside)


def outward_normal(name, X):
    if name == "table":
        return np.broadcast_to(R_TABLE[:, 2], X.shape)
    if name == "ball":
        return (X - P_BALL) / R_B
    q = (X - P_DRUM) @ R_DRUM
    q[:, 1] = 0.0
    return (q / np.linalg.norm(q, axis=1, keepdims=True)) @ R_DRUM.T


@pytest.fixture(scope="module", params=[0, 7])
def seed(request):
    return request.param


@pytest.fixture(scope="module")
def demo(seed):
    return make_demo(seed)


@pytest.fixture(scope="module")
def lab(demo):
    return np.array(demo.labels)


def runs(labels):
    """(label, first index, length) of each run."""
    out, i = [], 0
    for k, g in groupby(labels):
        n = len(list(g))
        out.append((k, i, n))
        i += n
    return out


def contact_normals(demo, lab):
    n = np.zeros_like(demo.truth.tip)
    for name in NAMES:
        on = lab == name
        n[on] = outward_normal(name, demo.truth.tip[on])
    return n


def test_sample_rate_and_shapes(demo):
    T = len(demo.t)
    assert demo.t[0] == 0.0 and np.all(np.diff(demo.t) > 0)
    assert np.allclose(np.diff(demo.t), 0.01, atol=1e-12)
    assert 25.0 <= T / 100 <= 30.0
    assert demo.p.shape == (T, 3) and demo.q.shape == (T, 4) and demo.wrench.shape == (T, 6)
    assert demo.truth.tip.shape == (T, 3) and demo.truth.normal_force.shape == (T,) and len(demo.labels) == T


def test_seed_reproducible_and_noise_varies(demo, seed):
    again, other = make_demo(seed), make_demo(seed + 1)
    for f in ("t", "p", "q", "wrench", "truth.tip", "truth.normal_force", "truth.p", "truth.q", "truth.wrench"):
        assert np.array_equal(attrgetter(f)(demo), attrgetter(f)(again)), f
    assert demo.labels == again.labels == other.labels
    assert demo.truth.objects == other.truth.objects and demo.truth.probe_length == other.truth.probe_length
    assert demo.prior == other.prior
    noise0, noise1 = demo.p - demo.truth.p, other.p - other.truth.p
    assert abs(np.corrcoef(noise0.ravel(), noise1.ravel())[0, 1]) < 0.1
    assert not np.allclose(demo.wrench - demo.truth.wrench, other.wrench - other.truth.wrench)


def test_label_sequence_and_durations(demo):
    rl = runs(demo.labels)
    assert [k for k, _, _ in rl] == ["no_contact", "table", "no_contact", "drum", "no_contact",
                                     "ball", "no_contact", "table", "no_contact"]
    dur = np.array([n for _, _, n in rl]) / 100
    assert 0.4 <= dur[0] <= 0.6 and 0.4 <= dur[-1] <= 0.6
    assert np.all((dur[[2, 4, 6]] >= 0.8) & (dur[[2, 4, 6]] <= 1.5))
    assert np.all((dur[[1, 3, 5]] >= 4.5) & (dur[[1, 3, 5]] <= 6.0)) and 3.5 <= dur[7] <= 5.0


def test_tip_on_labelled_surface(demo, lab):
    for name in NAMES:
        assert np.abs(surface_distance(name, demo.truth.tip[lab == name])).max() < 1e-9, name
    q = (demo.truth.tip[lab == "drum"] - P_DRUM) @ R_DRUM  # only the finite part of the drum
    assert q[:, 1].min() >= -0.125 and q[:, 1].max() <= 0.005


def test_clearance_of_tip_and_probe(demo, lab):
    t_change = demo.t[np.flatnonzero(lab[1:] != lab[:-1]) + 1] - 0.005  # boundaries
    near = np.min(np.abs(demo.t[:, None] - t_change[None, :]), axis=1) < 0.15
    free = (lab == "no_contact") & ~near
    z = quat_to_R(demo.truth.q)[:, :, 2]
    assert np.allclose(demo.truth.p + C * z, demo.truth.tip, atol=1e-12)
    probe = demo.truth.p[:, None] + C * np.linspace(0, 1, 21)[None, :, None] * z[:, None]
    for name in NAMES:
        d_tip, d_probe = surface_distance(name, demo.truth.tip), surface_distance(name, probe)
        other = (lab != name) & (lab != "no_contact")
        assert d_tip[other].min() >= 0.005 and d_tip[free].min() >= 0.005, name
        assert d_probe[other].min() >= 0.01 and d_probe[free].min() >= 0.005, name
        assert d_probe[lab == name][:, :-1].min() > 0.0, name  # the probe stays out of it


def test_noise_free_wrench_model(demo, lab):
    R = quat_to_R(demo.truth.q)
    F = np.einsum("tij,tj->ti", R, demo.truth.wrench[:, :3])
    M = np.einsum("tij,tj->ti", R, demo.truth.wrench[:, 3:])
    n, phi, con = contact_normals(demo, lab), demo.truth.normal_force, lab != "no_contact"
    Fn = (F * n).sum(1)
    assert np.abs(Fn - phi)[con].max() < 1e-9
    Ft = np.linalg.norm(F - Fn[:, None] * n, axis=1)
    assert np.all(Ft[con] <= MU * phi[con] * (1 + 1e-9))
    assert np.abs(M - np.cross(C * R[:, :, 2], F)).max() < 1e-12
    assert np.all(demo.truth.wrench[~con] == 0) and np.all(phi[~con] == 0)
    # Coulomb friction opposes the sliding: where the tip slides fast, |F_t| ~ mu phi.
    v = np.gradient(demo.truth.tip, 0.01, axis=0)
    v_t = v - (v * n).sum(1, keepdims=True) * n
    slide = con & (np.linalg.norm(v_t, axis=1) > 0.02)
    assert slide.sum() > 0.5 * con.sum()
    assert np.allclose(Ft[slide], MU * phi[slide], rtol=1e-2)
    assert np.all(((F - Fn[:, None] * n) * v_t).sum(1)[slide] < 0)


def test_normal_force_profile(demo, lab):
    phi, dips = demo.truth.normal_force, 0
    for name, i0, n in runs(demo.labels):
        if name == "no_contact":
            continue
        f = phi[i0:i0 + n]
        assert f.min() > 0 and f.max() <= 15.0
        assert np.mean((f >= 5) & (f <= 15)) > 0.9
        assert f[0] < 1.0 and f[-1] < 1.0 and f[15] > 4.0 and f[-16] > 4.0  # ~0.1 s ramps
        inner = f[20:-20] < 1.5
        for low, g in groupby(inner):
            k = len(list(g))
            if low:
                dips += 1
                assert 0.05 <= k / 100 <= 0.25
        assert f[20:-20].min() >= 0.5
    assert 2 <= dips <= 4


def test_tilt_range(demo, lab):
    z = quat_to_R(demo.truth.q)[:, :, 2]
    cosang = np.clip((-z * contact_normals(demo, lab)).sum(1), -1, 1)
    ang = np.degrees(np.arccos(cosang))
    for name, i0, n in runs(demo.labels):
        if name != "no_contact":
            a = ang[i0:i0 + n]
            assert a.max() < 45.0 and a.max() - a.min() >= 25.0, name


def test_surface_coverage(demo, lab):
    first = runs(demo.labels)[1]
    tab = (demo.truth.tip[first[1]:first[1] + first[2]] - P_TABLE) @ R_TABLE
    assert np.ptp(tab[:, 0]) > 0.08 and np.ptp(tab[:, 1]) > 0.08
    assert tab[:, 0].min() >= -0.12 and tab[:, 0].max() <= 0.02 and np.abs(tab[:, 1]).max() <= 0.1
    q = (demo.truth.tip[lab == "drum"] - P_DRUM) @ R_DRUM
    th = np.degrees(np.arctan2(q[:, 0], q[:, 2]))
    assert th.min() < -50 and th.max() > 50 and np.abs(th).max() < 65 and np.ptp(q[:, 1]) > 0.08
    b = demo.truth.tip[lab == "ball"] - P_BALL
    colat = np.degrees(np.arccos(b[:, 2] / R_B))
    az = np.degrees(np.arctan2(b[:, 1], b[:, 0]))
    far = colat > 45
    assert colat.max() < 65
    assert len(np.unique((az[far] // 60).astype(int))) >= 3  # several azimuths


def test_noise_levels(demo):
    assert np.std(demo.p - demo.truth.p) == pytest.approx(90e-6, rel=0.2)
    dR = np.swapaxes(quat_to_R(demo.truth.q), 1, 2) @ quat_to_R(demo.q)
    rotvec = 0.5 * np.stack([dR[:, 2, 1] - dR[:, 1, 2], dR[:, 0, 2] - dR[:, 2, 0], dR[:, 1, 0] - dR[:, 0, 1]], 1)
    assert np.std(rotvec) == pytest.approx(0.5e-3, rel=0.2)
    e = demo.wrench - demo.truth.wrench
    assert np.std(e[:, :3]) == pytest.approx(0.3, rel=0.2)
    assert np.std(e[:, 3:]) == pytest.approx(0.02, rel=0.2)


def test_quaternions_unit(demo):
    assert np.allclose(np.linalg.norm(demo.q, axis=1), 1.0, atol=1e-12)
    assert np.all(demo.q[:, 0] >= 0)


def test_truth_and_prior(demo):
    truth = demo.truth
    assert truth.probe_length == C
    objs = {o["name"]: o for o in truth.objects}
    assert {n: o["kind"] for n, o in objs.items()} == {"table": "plane", "drum": "cylinder", "ball": "sphere"}
    assert objs["table"]["params"] == pytest.approx({"pz": 0.010, "thx": 0.03, "thy": -0.02})
    assert objs["drum"]["params"] == pytest.approx({"px": 0.20, "pz": 0.075, "thx": 0.02, "thz": -0.05, "r": 0.05})
    assert objs["ball"]["params"] == pytest.approx({"px": 0.17, "py": 0.16, "pz": 0.055, "r": 0.045})
    prior = demo.prior
    # The distance sigma sized to the synthetic camera (golden/scenes/demo.py).
    assert prior.noise == Noise(distance=0.0005)
    widths = {"table": {"pz": 0.16, "thx": 0.2, "thy": 0.2},
              "drum": {"px": 0.2, "pz": 0.2, "thx": 0.2, "thz": 0.2, "r": 0.1},
              "ball": {"px": 0.16, "py": 0.16, "pz": 0.16, "r": 0.1}}

    def check(lo, hi, width, value):
        assert hi - lo == pytest.approx(width) and lo < value < hi
        assert 0.10 <= abs(value - 0.5 * (lo + hi)) / width <= 0.35

    check(*prior.probe_length, 0.100, C)
    assert [o.name for o in prior.objects] == ["table", "drum", "ball"]
    for o in prior.objects:
        assert o.kind == objs[o.name]["kind"]
        assert set(o.ranges) == set(KINDS[o.kind].params) == set(objs[o.name]["params"])
        for pname, (lo, hi) in o.ranges.items():
            check(lo, hi, widths[o.name][pname], objs[o.name]["params"][pname])
        if "r" in o.ranges:
            assert o.ranges["r"][0] >= 0.005
