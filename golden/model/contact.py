"""Contact models: point-to-surface distance, closest point and normal (``docs/model.md``).

One implementation, shared by every backend: the float filter calls it, the fixed-point
model and the datapath are checked against it. Scalar kernels compiled with Numba, so a
particle costs what a C loop costs; vectorised wrappers loop over particles.

A quadric in its frame {e} is f(x) = sum_i l_i x_i^2 + delta (kinds.py), free space
f > 0. Its closest point is p_cl = (I + 2 lam Lambda)^-1 q, lam the root of
g(lam) = sum_i l_i q_i^2 / (1 + 2 lam l_i)^2 + delta on the interval where every
1 + 2 lam l_i > 0. g is strictly decreasing there with g(0) = f(q), so the root is
bracketed on one side of 0 (finite brackets of ``docs/model.md``) and a Newton step that
leaves the bracket is replaced by bisection: no stationary point that is not the
closest one can be returned.
"""
import math

import numpy as np
from numba import njit

# Relative width below which two eigenvalues count as one eigenspace (sphere, circular
# cylinder), and the denominator 1 + 2 lam l below which a coordinate is filled from the
# surface constraint instead of q / (1 + 2 lam l) (hard case: q off the pole's axis).
EIG_TOL = 1e-9
POLE_TOL = 1e-5
MAX_ITER = 200


@njit(cache=True, error_model="numpy")
def _g(lam, q0, q1, q2, l0, l1, l2, delta):
    """g(lam), g'(lam) (the closest point's constraint, ``docs/model.md``) and the sum of |terms|,
    the scale of g's rounding error."""
    g = delta
    dg = 0.0
    scale = abs(delta)
    for q, l in ((q0, l0), (q1, l1), (q2, l2)):
        if l != 0.0 and q != 0.0:  # a zero coordinate adds nothing, even at its pole
            s = 1.0 / (1.0 + 2.0 * lam * l)
            t = l * q * q * s * s
            g += t
            scale += abs(t)
            dg -= 4.0 * l * t * s
    return g, dg, scale


@njit(cache=True, error_model="numpy")
def quadric_closest(q0, q1, q2, l0, l1, l2, delta):
    """Closest point (p0, p1, p2) on sum l_i x_i^2 + delta = 0 to q, and the signed
    distance r (positive where f(q) > 0)."""
    f0 = l0 * q0 * q0 + l1 * q1 * q1 + l2 * q2 * q2 + delta
    if f0 == 0.0:
        return q0, q1, q2, 0.0
    outside = f0 > 0.0
    # The pole bounding the active side: the most negative l outside, the largest
    # positive l inside; S is its eigenspace.
    lp = min(l0, l1, l2) if outside else max(l0, l1, l2)
    has_pole = lp < 0.0 if outside else lp > 0.0
    in0 = has_pole and abs(l0 - lp) <= EIG_TOL * abs(lp)
    in1 = has_pole and abs(l1 - lp) <= EIG_TOL * abs(lp)
    in2 = has_pole and abs(l2 - lp) <= EIG_TOL * abs(lp)
    qs = math.sqrt((q0 * q0 if in0 else 0.0) + (q1 * q1 if in1 else 0.0)
                   + (q2 * q2 if in2 else 0.0))
    # The bracket uses the pole's own axis only (a nearly equal eigenvalue merged into S
    # would loosen the bound past the root).
    if lp == l0:
        qk = abs(q0)
    elif lp == l1:
        qk = abs(q1)
    else:
        qk = abs(q2)
    # Finite bracket [a, b] (``docs/model.md``, the finite brackets).
    if outside:
        a = 0.0
        if has_pole:
            p0 = 0.0
            for q, l in ((q0, l0), (q1, l1), (q2, l2)):
                if l > 0.0:
                    p0 += l * q * q
            b = max(0.0, (1.0 - qk * math.sqrt(-lp / (p0 + delta))) / (-2.0 * lp))
        else:
            s = 0.0
            for q, l in ((q0, l0), (q1, l1), (q2, l2)):
                if l > 0.0:
                    s += q * q / l
            b = 0.5 * math.sqrt(s / -delta)
    else:
        b = 0.0
        n0 = 0.0
        for q, l in ((q0, l0), (q1, l1), (q2, l2)):
            if l < 0.0:
                n0 -= l * q * q
        a = min(0.0, (qk * math.sqrt(lp / (n0 - delta)) - 1.0) / (2.0 * lp))
    # Safeguarded Newton on the decreasing g: keep g(a) >= 0 >= g(b).
    lam = 0.0
    for _ in range(MAX_ITER):
        g, dg, scale = _g(lam, q0, q1, q2, l0, l1, l2, delta)
        if g > 0.0:
            a = lam
        elif g < 0.0:
            b = lam
        if abs(g) <= 4e-16 * scale:  # zero to within g's own rounding: lam is the root
            break
        step = lam - g / dg if dg < 0.0 else a - 1.0
        if not (a < step < b):
            step = 0.5 * (a + b)
        if abs(step - lam) <= 2e-16 * abs(lam) or b - a <= 2e-16 * max(abs(a), abs(b)):
            lam = step
            break
        lam = step
    p0 = q0 / (1.0 + 2.0 * lam * l0)
    p1 = q1 / (1.0 + 2.0 * lam * l1)
    p2 = q2 / (1.0 + 2.0 * lam * l2)
    if has_pole and 1.0 + 2.0 * lam * lp < POLE_TOL:
        # At (or next to) the pole: the eigenspace coordinates come from f(p) = 0.
        rest = -delta
        if not in0:
            rest -= l0 * p0 * p0
        if not in1:
            rest -= l1 * p1 * p1
        if not in2:
            rest -= l2 * p2 * p2
        norm = math.sqrt(max(0.0, rest / lp))
        if qs > 0.0:
            k = norm / qs
            p0 = q0 * k if in0 else p0
            p1 = q1 * k if in1 else p1
            p2 = q2 * k if in2 else p2
        else:  # the hard case proper: any point of the circle; take the last axis of S
            if in2:
                p2 = norm
                p0 = 0.0 if in0 else p0
                p1 = 0.0 if in1 else p1
            elif in1:
                p1 = norm
                p0 = 0.0 if in0 else p0
            else:
                p0 = norm
    d = math.sqrt((q0 - p0) ** 2 + (q1 - p1) ** 2 + (q2 - p2) ** 2)
    return p0, p1, p2, d if outside else -d


@njit(cache=True)
def _closest_many(q, l, delta, p, r):
    for i in range(q.shape[0]):
        p[i, 0], p[i, 1], p[i, 2], r[i] = quadric_closest(
            q[i, 0], q[i, 1], q[i, 2], l[i, 0], l[i, 1], l[i, 2], delta[i])


def closest_point(q, l, delta):
    """Vectorised closest point: q (N, 3), l (N, 3), delta (N,) -> p_cl (N, 3), r (N,)."""
    q = np.ascontiguousarray(q, dtype=np.float64).reshape(-1, 3)
    l = np.ascontiguousarray(np.broadcast_to(l, q.shape), dtype=np.float64)
    delta = np.ascontiguousarray(np.broadcast_to(delta, q.shape[:1]), dtype=np.float64)
    p = np.empty_like(q)
    r = np.empty(q.shape[0])
    _closest_many(q, l, delta, p, r)
    return p, r


def signed_distance(kind, row, X):
    """Signed distance of world points X (N, 3) to one object: ``kind`` a kinds.Kind,
    ``row`` its 9 parameters (kinds.PARAMS). Positive in free space."""
    from .frames import euler_to_R
    from .kinds import shape_terms
    row = np.asarray(row, dtype=float)
    q = (np.asarray(X, dtype=float) - row[:3]) @ euler_to_R(row[3], row[4], row[5])
    if kind.is_plane:
        return q[:, 2]
    l, delta = shape_terms(np.full(1, kind.code), row[None])
    return closest_point(q, l[0], delta[0])[1]
