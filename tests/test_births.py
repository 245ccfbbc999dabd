"""Births, memory and moves: the proposal is exact and finds the surface, the memory keeps
a posterior's shape, the random walk leaves its target invariant."""
import numpy as np
import pytest

from golden.model.births import Births, Space
from golden.model.contact import closest_point, signed_distance
from golden.model.frames import euler_to_R
from golden.model.kinds import KINDS, PARAMS, shape_terms
from golden.model.likelihood import Measurement
from golden.model.memory import ObjectMemory
from golden.model.moves import RandomWalk
from golden.model.prior import Noise, ObjectPrior, Prior

TRUTH = {
    "plane": dict(pz=0.01, thx=0.05, thy=-0.03),
    "sphere": dict(px=0.1, py=0.0, pz=0.05, r=0.06),
    "cylinder": dict(px=0.1, pz=0.05, thx=0.05, thz=0.1, r=0.05),
    "ellipsoid": dict(px=0.1, py=0.0, pz=0.05, thx=0.1, thy=-0.1, thz=0.3, a=0.08, b=0.05, c=0.04),
    "hyperboloid1": dict(px=0.1, py=0.0, pz=0.05, thx=0.1, thy=-0.1, thz=0.3, a=0.05, b=0.06, c=0.08),
    "hyperboloid2": dict(px=0.1, py=0.0, pz=0.05, thx=0.1, thy=-0.1, thz=0.3, a=0.05, b=0.06, c=0.08),
    "cone": dict(px=0.1, py=0.0, pz=0.05, thx=0.1, thy=-0.1, thz=0.3, a=0.05, b=0.06, c=0.08),
    "elliptic_cylinder": dict(px=0.1, pz=0.05, thx=0.1, thy=-0.1, thz=0.3, a=0.05, c=0.08),
    "hyperbolic_cylinder": dict(px=0.1, pz=0.05, thx=0.1, thy=-0.1, thz=0.3, a=0.05, c=0.08),
}
C_TRUE = 0.1


def _setup(name):
    """A prior box around the truth, and a noise-free contact measurement on the surface."""
    kind, tr = KINDS[name], TRUTH[name]
    ranges = {p: (v - 0.1, v + 0.1) if p.startswith("th") else (v - 0.05, v + 0.05) for p, v in tr.items()}
    for p in ("r", "a", "b", "c"):
        if p in ranges:
            ranges[p] = (max(ranges[p][0], 0.02), ranges[p][1])
    if name == "cone":  # its scale is held
        ranges["c"] = (tr["c"], tr["c"])
    prior = Prior((0.08, 0.12), (ObjectPrior("o", name, ranges),), Noise(distance=0.0005, friction=0.2))
    row = np.array([tr.get("r", 0.0) if p == "a" and "r" in tr else tr.get(p, 0.0) for p in PARAMS])
    R = euler_to_R(row[3], row[4], row[5])
    if kind.is_plane:
        p_s, n_e = np.array([0.03, -0.02, 0.0]), np.array([0.0, 0.0, 1.0])
    else:
        l, d = shape_terms(np.array([kind.code]), row[None])
        q = np.array([0.08, 0.02, 0.09]) if name == "cone" else np.array([0.12, 0.03, 0.05])
        p_s = closest_point(q[None], l[0], d[0])[0][0]
        n_e = l[0] * p_s
    X, n = row[:3] + R @ p_s, R @ n_e / np.linalg.norm(n_e)
    z = -n
    x = np.cross([0.0, 1.0, 0.0], z)
    x /= np.linalg.norm(x)
    R_m = np.column_stack([x, np.cross(z, x), z])
    F = 10.0 * n
    return kind, prior, Measurement(R_m, X - C_TRUE * z, F, np.cross(C_TRUE * z, F))


@pytest.mark.parametrize("name", sorted(TRUTH))
def test_the_proposal_is_exact_and_puts_the_surface_at_the_tip(name):
    """E_q[P_init / q h(x)] = E_P_init[h(x)] (the weights are exact: their mean is 1 and a
    box's share matches the prior's), and far more fresh particles lie within 3 s_d of
    the tip than P_init alone puts there."""
    kind, prior, meas = _setup(name)
    rng = np.random.default_rng(1)
    births = Births(Space(prior), prior.noise, rng)
    n = 40000
    obj = np.ones(n, dtype=np.int64)
    th, c, log_ratio = births.draw(obj, [None, None], (C_TRUE, 1e-8), meas)
    w = np.exp(log_ratio)
    assert w.mean() == pytest.approx(1.0, abs=0.04)
    assert w.max() <= 1 / 0.25 + 1e-9  # the defensive component bounds the weights
    lo, hi = Space(prior).lo[1], Space(prior).hi[1]
    col = int(np.argmax(hi - lo))
    half = th[:, col] < 0.5 * (lo[col] + hi[col])  # a half of the box: P_init's share 1/2
    assert np.mean(w * half) == pytest.approx(0.5, abs=0.04)
    tips = meas.p_m + c[:2000, None] * meas.R_m[:, 2]
    near = np.mean([abs(signed_distance(kind, th[i], tips[i:i + 1])[0]) < 1.5e-3 for i in range(2000)])
    th0, c0, _ = births.draw(obj[:2000], [None, None], (C_TRUE, 1e-8), None)
    tips0 = meas.p_m + c0[:, None] * meas.R_m[:, 2]
    near0 = np.mean([abs(signed_distance(kind, th0[i], tips0[i:i + 1])[0]) < 1.5e-3 for i in range(2000)])
    assert near > max(0.15, 4 * near0), (near, near0)


def test_the_memory_keeps_a_curved_posterior():
    """A banana-shaped sample: the mixture's density follows it (the held-out sample is
    more probable under it than under the one Gaussian of its moments), and its moments
    are the sample's."""
    rng = np.random.default_rng(2)

    def banana(n):
        a = rng.normal(size=n)
        return np.column_stack([a, 0.5 * a**2 + 0.1 * rng.normal(size=n), 0.1 * rng.normal(size=n)])

    x, held = banana(4000), banana(4000)
    mix = ObjectMemory.fit(x, np.full(3, 1e-6))
    one = ObjectMemory.gaussian(x.mean(axis=0), np.cov(x, rowvar=False))
    assert mix.weights.size > 1
    assert mix.logpdf(held).mean() > one.logpdf(held).mean() + 0.2
    assert np.allclose(mix.mean, x.mean(axis=0), atol=0.05)
    assert np.allclose(mix.cov, np.cov(x, rowvar=False), atol=0.05)
    draws = mix.sample_given_c(np.zeros(20000), rng)  # theta | c = 0
    cond = x[np.abs(x[:, -1]) < 0.02, :-1]
    assert np.allclose(draws.mean(axis=0), cond.mean(axis=0), atol=0.1)


def test_the_memorys_stacked_densities_are_the_components_bit_for_bit():
    """The mixture's densities evaluate every component in one stacked solve, with its
    factors computed once per memory: the values are those of one Gaussian at a time,
    bit for bit (the filter's results do not depend on how they are batched)."""
    rng = np.random.default_rng(5)
    x = rng.normal(size=(3000, 6)) * np.linspace(0.5, 2.0, 6)
    x[:, 0] += 3.0 * (rng.random(3000) < 0.4)
    mix = ObjectMemory.fit(x, np.full(6, 1e-3))
    assert mix.weights.size > 1
    pts, c = rng.normal(size=(40, 6)), rng.normal(size=40)

    def one_at_a_time(theta, dims):
        logw, means, chols = mix.conditional(c)
        comp = []
        for k in range(mix.weights.size):
            L = np.linalg.cholesky((chols[k] @ chols[k].T)[np.ix_(dims, dims)])
            z = np.linalg.solve(L, (theta[:, dims] - means[:, k][:, dims]).T)
            comp.append(logw[:, k] + (-0.5 * np.sum(z * z, axis=0) - np.sum(np.log(np.diag(L)))
                                      - 0.5 * len(dims) * np.log(2 * np.pi)))
        comp = np.stack(comp, axis=1)
        m = comp.max(axis=1, keepdims=True)
        return (m + np.log(np.sum(np.exp(comp - m), axis=1, keepdims=True)))[:, 0]

    for dims in ([0, 1, 2, 3, 4], [1, 3]):
        assert np.array_equal(mix.logpdf_given_c(pts[:, :-1], c, dims=np.array(dims)), one_at_a_time(pts[:, :-1], dims))


def test_the_random_walk_leaves_its_target_invariant():
    """Started from the target (a narrow, correlated Gaussian), many steps keep its mean
    and covariance."""
    rng = np.random.default_rng(3)
    cov = np.array([[1.0, 0.95], [0.95, 1.0]]) * 1e-4
    Li = np.linalg.inv(np.linalg.cholesky(cov))

    def target(x, ll=None):
        z = x @ Li.T
        ll = -0.5 * np.sum(z * z, axis=1) if ll is None else ll
        return ll, ll

    x = rng.multivariate_normal([0, 0], cov, 20000)
    stats = {"moves": 0, "accepted": 0}
    walk = RandomWalk(steps=6, max_steps=6)
    x2, _, _ = walk.move(x, target(x), target, cov, (np.full(2, -1.0), np.full(2, 1.0)), rng, stats)
    assert 0.2 < stats["accepted"] / stats["moves"] < 0.8
    assert np.allclose(np.cov(x2, rowvar=False), cov, rtol=0.06, atol=1e-6)
    assert np.mean(np.any(x2 != x, axis=1)) > 0.8
