"""``golden.model.contact.closest_point`` against an independent 50-digit oracle (tests/oracle.py).

Every quadric kind but the plane, a few shapes each (semi-axes 0.02 .. 0.2 m, unequal and
nearly equal), on random points (inside and outside, within 1 mm of the surface, up to
1 m away, exactly on it) and on a fixed list of degenerate points (centre, axes, symmetry
planes, the one-sheet hyperboloid's split closest points, the cone's apex and axis).
The oracle itself is checked against a second method (dense sampling + Newton), against
closed forms (sphere, circular cone, one-sheet hyperboloid) and against the reference
values of Geometric Tools' DistPointHyperellipsoid tests (``docs/model.md``).
"""
import functools
import math

import numpy as np
import pytest
from oracle import multistart_distance, oracle_distance, oracle_solve  # tests/conftest.py

from golden.model.contact import closest_point
from golden.model.kinds import KINDS, shape_terms

TOL = 1e-9  # m, on r and on p_cl
# p_cl is compared (to TOL) where the oracle's closest point is unique, every other
# candidate point more than 1e-9 m away from it is at least P_MARGIN farther from q, and a
# relative change of 1e-12 in any one input (l_i or q_i) moves it by less than 1e-10 m
# (oracle ``cond`` <= COND_MAX). Elsewhere (a circle or pair of closest points, a near tie
# such as q 1e-13 m off a symmetry plane, an ill-conditioned point such as q 1e-7 m off
# the axis of semi-axes equal to 1e-13 m) any answer is accepted that is on the surface
# and at the oracle's distance from q. r is always compared.
P_MARGIN = 1e-12  # m
COND_MAX = 100.0  # m per unit relative change of an input
QUADRICS = [name for name in KINDS if name != "plane"]
NEARLY = 1e-9  # m, the "nearly equal" semi-axis offset
RANDOM = ("box", "near", "far", "on_surface")  # labels of the random points

# Semi-axes (a, b, c); sphere and cylinder use a as the radius (b, c are ignored). Round
# values, nearly equal pairs (1e-9 m apart), and the non-round shapes of REGRESSIONS
# (below), on which the degenerate points of this file once made golden.model.contact fail.
SHAPES = {
    "sphere": [(0.02, 0, 0), (0.1, 0, 0), (0.2, 0, 0)],
    "cylinder": [(0.02, 0, 0), (0.1, 0, 0), (0.2, 0, 0), (0.08874716930660707, 0, 0)],
    "ellipsoid": [(0.1, 0.07, 0.04), (0.02, 0.2, 0.05), (0.1, 0.1 + NEARLY, 0.05),
                  (0.05, 0.05, 0.15), (0.12, 0.12, 0.12 + NEARLY),
                  (0.12184931978343533, 0.032467715982871875, 0.03246781598287188)],
    "hyperboloid1": [(0.1, 0.1, 0.1), (0.05, 0.12, 0.03), (0.1, 0.1 + NEARLY, 0.2),
                     (0.2, 0.02, 0.08),
                     (0.09502988007569489, 0.026879706841257043, 0.032501090654439645)],
    "hyperboloid2": [(0.1, 0.1, 0.1), (0.03, 0.15, 0.08), (0.1, 0.1 + NEARLY, 0.05),
                     (0.09485697695408746, 0.06482899476564011, 0.04518834986672681)],
    "cone": [(0.1, 0.1, 0.1), (0.05, 0.15, 0.1), (0.1, 0.1 + NEARLY, 0.03),
             (0.02, 0.2, 0.2), (0.1257657077674726, 0.12766231618234003, 0.08892946633891552)],
    "elliptic_cylinder": [(0.2, 0, 0.1), (0.03, 0, 0.15), (0.1, 0, 0.1 + NEARLY),
                          (0.09657441214026684, 0, 0.031472257666987906),
                          (0.049480513535385684, 0, 0.049480513545385685)],
    "hyperbolic_cylinder": [(0.1, 0, 0.1), (0.05, 0, 0.15), (0.2, 0, 0.02),
                            (0.031777563833009885, 0, 0.02085554063346685)],
}


def _terms(kind, abc):
    row = np.zeros((1, 9))
    row[0, 6:] = abc
    l, delta = shape_terms(np.array([KINDS[kind].code]), row)
    return l[0], float(delta[0])


def _semi(l):
    """Per-axis scale: the semi-axis, or 0.1 m along an axis without a term."""
    return np.where(l != 0, 1.0 / np.sqrt(np.abs(np.where(l != 0, l, 1.0))), 0.1)


def _on_surface(kind, s, n, rng):
    """n random points on the surface (float64, so within rounding of it)."""
    phi = rng.uniform(0, 2 * np.pi, n)
    x = np.zeros((n, 3))
    if kind in ("sphere", "ellipsoid"):
        u = rng.normal(size=(n, 3))
        x = s * u / np.linalg.norm(u, axis=1, keepdims=True)
    elif kind in ("cylinder", "elliptic_cylinder"):
        x[:, 0], x[:, 2] = s[0] * np.cos(phi), s[2] * np.sin(phi)
        x[:, 1] = rng.uniform(-0.3, 0.3, n)
    elif kind == "hyperboloid1":
        u = rng.uniform(-2, 2, n)
        x[:, 0], x[:, 1] = s[0] * np.cosh(u) * np.cos(phi), s[1] * np.cosh(u) * np.sin(phi)
        x[:, 2] = s[2] * np.sinh(u)
    elif kind == "hyperboloid2":
        u = rng.uniform(0, 2, n)
        x[:, 0], x[:, 1] = s[0] * np.sinh(u) * np.cos(phi), s[1] * np.sinh(u) * np.sin(phi)
        x[:, 2] = rng.choice([-1.0, 1.0], n) * s[2] * np.cosh(u)
    elif kind == "cone":
        t = rng.uniform(-0.6, 0.6, n) / s.max()
        x[:, 0], x[:, 1], x[:, 2] = s[0] * t * np.cos(phi), s[1] * t * np.sin(phi), s[2] * t
    elif kind == "hyperbolic_cylinder":
        u = rng.uniform(-2, 2, n)
        x[:, 0] = rng.choice([-1.0, 1.0], n) * s[0] * np.cosh(u)
        x[:, 1], x[:, 2] = rng.uniform(-0.3, 0.3, n), s[2] * np.sinh(u)
    else:  # pragma: no cover
        raise ValueError(kind)
    return x


def _random_points(kind, l, rng, n_box=10, n_near=10, n_far=8, n_on=4):
    s = _semi(l)
    pts, labels = [], []
    box = rng.uniform(-2, 2, (n_box, 3)) * s  # around the shape: inside and outside
    pts.append(box)
    labels += ["box"] * n_box
    x = _on_surface(kind, s, n_near, rng)  # within 1 mm of the surface, both sides
    nrm = l * x
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    off = rng.uniform(-1e-3, 1e-3, n_near)
    off[:3] = [1e-6, -1e-7, 1e-9]
    pts.append(x + off[:, None] * nrm)
    labels += ["near"] * n_near
    u = rng.normal(size=(n_far, 3))  # up to 1 m away
    pts.append(u / np.linalg.norm(u, axis=1, keepdims=True) * rng.uniform(0.2, 1.0, (n_far, 1)))
    labels += ["far"] * n_far
    pts.append(_on_surface(kind, s, n_on, rng))
    labels += ["on_surface"] * n_on
    return np.concatenate(pts), labels


def _degenerate_points(kind, l, delta, rng):
    """Centre, axes, symmetry planes, near-symmetry planes and kind-specific points."""
    s = _semi(l)
    pts = [np.zeros(3)]
    labels = ["centre"]
    for i in range(3):
        for t in (0.3, 1.0, 1.001, 2.5, 8.0):
            for sgn in (1.0, -1.0):
                p = np.zeros(3)
                p[i] = sgn * t * s[i]
                pts.append(p)
                labels.append(f"axis{i}")
    for i in range(3):  # symmetry planes q_i = 0, inside and outside
        for scale in (0.4, 2.0):
            p = rng.uniform(-1, 1, 3) * s * scale
            p[i] = 0.0
            pts.append(p)
            labels.append(f"plane{i}")
            for eps in (1e-6, 1e-9):  # just off the plane
                p2 = p.copy()
                p2[i] = eps
                pts.append(p2)
                labels.append(f"near_plane{i}")
    for i in range(3):  # just off each axis, inside and outside
        for t in (0.4, 1.7):
            for eps in (1e-5, 1e-9):
                p = np.zeros(3)
                p[i] = t * s[i]
                p[(i + 1) % 3] = -eps
                p[(i + 2) % 3] = 0.3 * eps
                pts.append(p)
                labels.append(f"near_axis{i}")
    if kind == "hyperboloid1":
        for rho in (1.5, 2.5, 3.0, 5.0, 10.0):
            for d in ((1, 0, 0), (0, 1, 0), (np.sqrt(0.5), np.sqrt(0.5), 0)):
                pts.append(rho * s * np.array(d))
                labels.append("throat_plane")
    if kind == "cone":
        for z in (1e-3, 0.05, 0.3, 1.0):
            for sgn in (1.0, -1.0):
                pts.append(np.array([0.0, 0.0, sgn * z]))
                labels.append("cone_axis")
        pts.append(np.array([1e-9, 0.0, 0.0]))
        labels.append("near_apex")
    return np.array(pts), labels


@functools.lru_cache(maxsize=None)
def _cases(kind):
    """Every (q, l, delta, label) of a kind, with the oracle's answer (computed once)."""
    rng = np.random.default_rng(1000 + KINDS[kind].code)
    Q, L, D, labels, shape = [], [], [], [], []
    for j, abc in enumerate(SHAPES[kind]):
        l, delta = _terms(kind, abc)
        for q, lab in (_random_points(kind, l, rng), _degenerate_points(kind, l, delta, rng)):
            Q.append(q)
            L.append(np.broadcast_to(l, q.shape))
            D.append(np.full(len(q), delta))
            labels += lab
            shape += [j] * len(q)
    Q, L, D = np.concatenate(Q), np.concatenate(L), np.concatenate(D)
    res = [oracle_solve(q, l, d) for q, l, d in zip(Q, L, D)]
    return Q, L, D, labels, shape, res


def _f(x, l, delta):
    return float(np.sum(l * x * x) + delta)


# ---------------------------------------------------------------------------------------
# The oracle on its own.
# ---------------------------------------------------------------------------------------

GT_ELLIPSOID = [  # Geometric Tools, DistPointHyperellipsoid, semi-axes (3, 2, 1)
    ((3.0, 2.0, 1.0), 1.7195130895885649, (2.2905863765120924, 1.1786589518792594,
                                           0.26403513462241590)),
    ((0.0, 0.0, 0.125), 0.765625, (0.0, 0.0, 1.0)),
    ((1.0, 0.0, 0.125), 0.65855532662493643, (1.1064014385777148, 0.0, 0.92950858323173235)),
]
GT_ELLIPSE = [  # ellipse (2, 1) as the elliptic cylinder x^2/4 + z^2 = 1 (axis y)
    ((2.0, 0.25, 1.0), 0.31111865868329103, (1.6649685472319564, 0.25, 0.55404867492132592)),
    ((1.0, -0.5, 0.0), 2.0 / 3.0, (4.0 / 3.0, -0.5, math.sqrt(5.0) / 3.0)),
]


def _gt_cases():
    out = []
    l, d = _terms("ellipsoid", (3.0, 2.0, 1.0))
    out += [(q, l, d, d2, p) for q, d2, p in GT_ELLIPSOID]
    l, d = _terms("elliptic_cylinder", (2.0, 0.0, 1.0))
    out += [(q, l, d, d2, p) for q, d2, p in GT_ELLIPSE]
    return out


def test_oracle_distance_api():
    l, d = _terms("sphere", (0.1, 0, 0))
    r, p = oracle_distance(np.array([0.3, 0.0, 0.4]), l, d)
    assert isinstance(r, float) and abs(r - 0.4) <= 1e-15
    assert p.shape == (3,) and np.allclose(p, [0.06, 0.0, 0.08], rtol=0, atol=1e-16)
    r, p = oracle_distance(np.array([0.0, 0.0, 0.05]), l, d)
    assert abs(r + 0.05) <= 1e-15 and np.allclose(p, [0, 0, 0.1], rtol=0, atol=1e-16)


def test_gt_shape_terms():
    l, d = _terms("ellipsoid", (3.0, 2.0, 1.0))
    assert np.allclose(l, [1 / 9, 1 / 4, 1]) and d == -1.0
    l, d = _terms("elliptic_cylinder", (2.0, 0.0, 1.0))
    assert np.allclose(l, [1 / 4, 0, 1]) and d == -1.0


@pytest.mark.parametrize("q,l,delta,d2,p", _gt_cases())
def test_oracle_reference_values(q, l, delta, d2, p):
    res = oracle_solve(q, l, delta)
    assert abs(float(res.d2) - d2) <= 1e-12 * d2
    assert np.sign(res.r) == np.sign(_f(np.array(q), l, delta))
    if q[0] == 1.0 and q[2] == 0.0:  # ellipse (1, 0): the pair (4/3, +-sqrt(5)/3)
        assert not res.unique
        assert np.allclose(np.abs(res.p), np.abs(p), rtol=0, atol=1e-14)
    else:
        assert res.unique
        assert np.allclose(res.p, p, rtol=0, atol=1e-14)


def test_oracle_sphere_closed_form():
    rng = np.random.default_rng(1)
    for r in (0.02, 0.1, 0.2):
        l, delta = _terms("sphere", (r, 0, 0))
        for q in rng.normal(size=(20, 3)) * rng.uniform(0.001, 0.5, (20, 1)):
            res = oracle_solve(q, l, delta)
            n = np.linalg.norm(q)
            assert abs(res.r - (n - r)) <= 1e-15
            assert np.allclose(res.p, r * q / n, rtol=0, atol=1e-15)
        res = oracle_solve(np.zeros(3), l, delta)  # the centre: the whole sphere
        assert res.r == -r and not res.unique


def _circular_cone_distance(q, a, c):
    """Distance from q to x^2 + y^2 = (a/c)^2 z^2 in the (rho, z) half plane."""
    rho, z = math.hypot(q[0], q[1]), q[2]
    best = math.inf
    for sz in (1.0, -1.0):  # the two generator rays (a, +-c) t, t >= 0
        u = np.array([a, sz * c]) / math.hypot(a, c)
        t = max(0.0, rho * u[0] + z * u[1])
        best = min(best, math.hypot(rho - t * u[0], z - t * u[1]))
    return best


def test_oracle_circular_cone_closed_form():
    rng = np.random.default_rng(2)
    for a, c in ((0.1, 0.1), (0.05, 0.2), (0.2, 0.03)):
        l, delta = _terms("cone", (a, a, c))
        for q in np.concatenate([rng.normal(size=(25, 3)) * 0.3, [[0, 0, 0.2], [0, 0, -0.1],
                                                                   [0.1, 0, 0], [0, 0, 0]]]):
            res = oracle_solve(q, l, delta)
            assert abs(abs(res.r) - _circular_cone_distance(q, a, c)) <= 1e-15


def test_oracle_one_sheet_hyperboloid_split_points():
    """x^2 + y^2 - z^2 = 1 (x 0.1 m) at (rho, 0, 0): (rho/2, 0, +-sqrt(rho^2/4 - 1)), rho > 2."""
    l, delta = _terms("hyperboloid1", (0.1, 0.1, 0.1))
    for rho in (2.2, 2.5, 3.0, 5.0, 10.0):
        res = oracle_solve((0.1 * rho, 0.0, 0.0), l, delta)
        expect = 0.1 * np.array([rho / 2, 0.0, math.sqrt(rho * rho / 4 - 1)])
        assert not res.unique
        assert np.allclose(np.abs(res.p), expect, rtol=0, atol=1e-15)
        assert abs(res.r - 0.1 * math.sqrt(rho * rho / 2 - 1)) <= 1e-15
    for rho in (1.2, 1.5, 1.9):  # below 2 the throat (1, 0, 0) is the closest point
        res = oracle_solve((0.1 * rho, 0.0, 0.0), l, delta)
        assert res.unique
        assert np.allclose(res.p, [0.1, 0, 0], rtol=0, atol=1e-15)
        assert abs(res.r - 0.1 * (rho - 1)) <= 1e-15


@pytest.mark.parametrize("kind", QUADRICS)
def test_oracle_against_multistart(kind):
    """The oracle's point is on the surface, and no point a second method finds is nearer.

    The second method samples a parameterisation of the surface densely and polishes the
    best samples by Newton on the Lagrange system (float64); it runs on the random points
    of the kind's first two shapes and on the degenerate points of its first shape.
    """
    Q, L, D, labels, shape_of, res = _cases(kind)
    bad = []
    checked = 0
    for q, l, d, lab, o, sh in zip(Q, L, D, labels, res, shape_of):
        if sh >= 2 or (sh == 1 and lab not in RANDOM):
            continue
        checked += 1
        dist = abs(o.r)
        # On the surface (first-order distance to it) and at the distance it claims.
        g = 2 * np.linalg.norm(l * o.p)
        fp = abs(_f(o.p, l, d))
        if fp > 1e-13 * max(g, 1e-300) and fp > 1e-24:
            bad.append(("off surface", lab, q, fp, g))
        if abs(np.linalg.norm(q - o.p) - dist) > 1e-15:
            bad.append(("|q-p| != |r|", lab, q, np.linalg.norm(q - o.p), dist))
        if np.sign(o.r) != np.sign(_f(q, l, d)) and dist > 1e-15:
            bad.append(("sign", lab, q, o.r, _f(q, l, d)))
        dm, _ = multistart_distance(q, l, d)
        if dist > dm + 1e-12:
            bad.append(("oracle not minimal", lab, q, dist, dm))
        if dm > dist + TOL:
            bad.append(("multistart did not reach the oracle", lab, q, dist, dm))
    assert checked >= 100
    assert not bad, bad[:10]


# ---------------------------------------------------------------------------------------
# The implementation under test.
# ---------------------------------------------------------------------------------------

@pytest.mark.parametrize("q,l,delta,d2,p", _gt_cases())
def test_closest_point_reference_values(q, l, delta, d2, p):
    p_cl, r = closest_point(np.array([q]), np.array([l]), np.array([delta]))
    p_cl, r = np.asarray(p_cl), np.asarray(r)
    assert p_cl.shape == (1, 3) and r.shape == (1,)
    assert abs(r[0] ** 2 - d2) <= 1e-12 * d2, (q, r[0] ** 2, d2)
    assert np.sign(r[0]) == np.sign(_f(np.array(q), l, delta))
    if q[0] == 1.0 and q[2] == 0.0:
        assert np.allclose(np.abs(p_cl[0]), np.abs(p), rtol=0, atol=1e-12), (q, p_cl[0], p)
    else:
        assert np.allclose(p_cl[0], p, rtol=0, atol=1e-12), (q, p_cl[0], p)


def _compare(q, l, d, o, p, r, label):
    """None if the implementation's (p, r) at q agrees with the oracle's answer o."""
    where = dict(label=label, q=q.tolist(), l=l.tolist(), delta=d)
    if not (np.all(np.isfinite(p)) and np.isfinite(r)):
        return dict(where, err="not finite", r=r, p=p.tolist())
    if abs(r - o.r) > TOL:
        return dict(where, err="r", r=r, r_oracle=o.r, p=p.tolist(), p_oracle=o.p.tolist())
    if o.unique and o.margin > P_MARGIN and o.cond <= COND_MAX:
        if np.linalg.norm(p - o.p) > TOL:
            return dict(where, err="p_cl", r=r, r_oracle=o.r, p=p.tolist(),
                        p_oracle=o.p.tolist())
        return None
    # Not unique, a near tie or ill-conditioned: on the surface, at the oracle's distance.
    on = abs(oracle_solve(p, l, d).r)
    at = abs(np.linalg.norm(q - p) - abs(o.r))
    if on > TOL or at > TOL:
        return dict(where, err="p_cl off the closest set", off_surface=on, distance_error=at,
                    p=p.tolist(), p_oracle=o.p.tolist())
    return None


def _run_one(closest_point, q, l, d):
    """The implementation at one point; an exception is reported as a failure."""
    try:
        p, r = closest_point(q[None], l[None], np.array([d]))
    except Exception as exc:  # noqa: BLE001 - any exception is a finding
        return None, None, f"{type(exc).__name__}: {exc}"
    return np.asarray(p, dtype=float)[0], float(np.asarray(r, dtype=float)[0]), None


@pytest.mark.parametrize("kind", QUADRICS)
def test_closest_point_matches_oracle(kind):
    Q, L, D, labels, _, res = _cases(kind)
    bad, raised = [], set()
    try:
        p_cl, r = closest_point(Q.copy(), L.copy(), D.copy())
    except Exception:  # noqa: BLE001 - find the points that raise, one by one
        p_cl, r = np.full(Q.shape, np.nan), np.full(len(Q), np.nan)
        for k in range(len(Q)):
            pk, rk, err = _run_one(closest_point, Q[k], L[k], D[k])
            if err:
                raised.add(k)
                bad.append(dict(label=labels[k], q=Q[k].tolist(), l=L[k].tolist(),
                                delta=D[k], err=err))
            else:
                p_cl[k], r[k] = pk, rk
    else:
        p_cl, r = np.asarray(p_cl, dtype=float), np.asarray(r, dtype=float)
        assert p_cl.shape == Q.shape and r.shape == (len(Q),)
    for k, (q, l, d, lab, o) in enumerate(zip(Q, L, D, labels, res)):
        if k in raised:
            continue
        fail = _compare(q, l, d, o, p_cl[k], r[k], lab)
        if fail:
            bad.append(fail)
    assert not bad, f"{len(bad)} of {len(Q)} points fail, first ones: {bad[:8]}"


# Points where golden.model.contact failed when these tests were written (kind, semi-axes, q).
REGRESSIONS = [
    # ZeroDivisionError: the bisection lands exactly on the pole of an axis where q_i = 0.
    ("cylinder", (0.08874716930660707, 0, 0), (0.0, 0.01473925198444679, -0.0)),
    ("elliptic_cylinder", (0.09657441214026684, 0, 0.031472257666987906),
     (0.026939843548359363, 0.03253437433343314, 0.0)),
    ("cone", (0.1257657077674726, 0.12766231618234003, 0.08892946633891552),
     (-0.562281814703538, -0.46663156946369627, -0.0)),
    ("hyperboloid1", (0.09502988007569489, 0.026879706841257043, 0.032501090654439645),
     (0.17979226258718944, -1e-09, 0.0)),
    ("hyperboloid2", (0.09485697695408746, 0.06482899476564011, 0.04518834986672681),
     (1e-05, 0.015339183556140399, -0.0)),
    ("hyperbolic_cylinder", (0.031777563833009885, 0, 0.02085554063346685), (-0.0, -0.0, -1e-07)),
    ("ellipsoid", (0.12184931978343533, 0.032467715982871875, 0.03246781598287188),
     (-0.020394159897440242, 0.0, 1e-11)),
    # r off by ~1e-7 m: semi-axes 1e-11 m apart (l within EIG_TOL) are merged into one
    # eigenspace, and the finite bracket then excludes the root (g(a) < 0).
    ("hyperboloid1", (0.03896954816121787, 0.03896954817121787, 0.07147182350617537),
     (-1e-07, -1e-05, -0.0)),
    ("ellipsoid", (0.04662950054586537, 0.04662950053586537, 0.1862354025620122),
     (-1e-05, 1e-11, 1e-15)),
    ("elliptic_cylinder", (0.049480513535385684, 0, 0.049480513545385685),
     (-1e-13, 0.03917031371956317, -1e-05)),
]


@pytest.mark.parametrize("kind,abc,q", REGRESSIONS)
def test_closest_point_regressions(kind, abc, q):
    l, d = _terms(kind, abc)
    q = np.array(q)
    o = oracle_solve(q, l, d)
    p, r, err = _run_one(closest_point, q, l, d)
    assert err is None, repr(dict(q=q.tolist(), l=l.tolist(), delta=d, err=err))
    fail = _compare(q, l, d, o, p, r, "regression")
    assert fail is None, repr(fail)


def test_closest_point_one_sheet_hyperboloid_split_points():
    l, delta = _terms("hyperboloid1", (0.1, 0.1, 0.1))
    rho = np.array([2.2, 2.5, 3.0, 5.0, 10.0])
    Q = np.zeros((len(rho), 3))
    Q[:, 0] = 0.1 * rho
    p_cl, r = closest_point(Q, np.tile(l, (len(rho), 1)), np.full(len(rho), delta))
    p_cl, r = np.asarray(p_cl), np.asarray(r)
    assert np.allclose(r, 0.1 * np.sqrt(rho ** 2 / 2 - 1), rtol=0, atol=TOL)
    assert np.allclose(p_cl[:, 0], 0.05 * rho, rtol=0, atol=TOL)
    assert np.allclose(p_cl[:, 1], 0.0, rtol=0, atol=TOL)
    assert np.allclose(np.abs(p_cl[:, 2]), 0.1 * np.sqrt(rho ** 2 / 4 - 1), rtol=0, atol=TOL)
