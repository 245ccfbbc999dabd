"""Independent high-precision oracle for the distance from a point to a central quadric.

The surface is f(x) = sum_i l_i x_i^2 + delta = 0 (free space f > 0). This module shares
no code with ``golden.model.contact``: it does not use the bracketed root of ``docs/model.md`` but
enumerates *every* stationary point of ||x - q||^2 on f(x) = 0 in mpmath at 50 digits and
keeps the nearest one.

Candidates (every one of them is a point on the surface, so the minimum over them is an
upper bound of the true distance, and it equals the distance because the true minimiser
is always among them):

(a) generic Lagrange points: x_i = q_i / (1 + 2 lam l_i), with lam a real root of the
    polynomial obtained by clearing the denominators of
    g(lam) = sum_i l_i q_i^2 / (1 + 2 lam l_i)^2 + delta. Axes with equal l are merged
    into one eigenspace first and eigenspaces where q has no component are left out (they
    would only add spurious double roots at their pole), so the polynomial has degree
    <= 6 and no common factors. Roots by Aberth iteration at 50 digits from numpy's
    float64 roots (``mpmath.polyroots`` as the fallback).
(b) the "hard case" points at a pole lam = -1/(2 L), one per distinct nonzero L: the
    other coordinates follow from lam, the eigenspace of L is filled from the constraint
    (a circle, a pair of points or one point), in the direction of q's eigenspace
    component if it has one, else along the eigenspace's last axis.
(c) axes with l_i = 0 (cylinders) keep x_i = q_i.
(d) the singular points of the surface (grad f = 0 on f = 0): the cone's apex (line).

A second, unrelated method, ``multistart_distance``, samples a parameterisation of the
surface densely and polishes the best samples by Newton on the Lagrange system in float64;
the tests use it to check the oracle.
"""
import math
from dataclasses import dataclass

import mpmath
import numpy as np
from mpmath import mp, mpf

DPS = 50
MAX_DPS = 400
_ON_SURFACE = mpf("1e-20")  # relative residual |f(x)| / (sum |l_i| x_i^2 + |delta|)
_SAME_POINT = 1e-12  # m: candidates closer than this are one point
_APART = 1e-9  # m: candidates this far apart are different answers (OracleResult.margin)
_ABERTH_DONE = mpf("1e-20")  # relative size of the last Aberth step that ends it
_TIE = mpf("1e-24")  # relative d^2 tie between two distinct candidates: not unique


@dataclass(frozen=True)
class OracleResult:
    r: float  # signed distance, sign(f(q)) * ||q - p||
    p: np.ndarray  # (3,) a closest point
    unique: bool  # False where the closest point is not unique (a circle, a pair, ...)
    d2: object  # mpf: squared distance (at ``dps`` digits)
    fq: object  # mpf: f(q)
    n_candidates: int
    margin: float  # m: how much farther the nearest candidate > 1e-9 m away is (0: a tie)
    dps: int  # digits the answer was computed with
    cond: float  # m: max_k |theta_k| ||dp/dtheta_k|| over theta = (l, q) (inf: singular)


def _pmul(a, b):
    """Product of two polynomials, coefficient lists lowest degree first."""
    out = [mpf(0)] * (len(a) + len(b) - 1)
    for i, ai in enumerate(a):
        for j, bj in enumerate(b):
            out[i + j] += ai * bj
    return out


def _padd(a, b):
    n = max(len(a), len(b))
    a = list(a) + [mpf(0)] * (n - len(a))
    b = list(b) + [mpf(0)] * (n - len(b))
    return [x + y for x, y in zip(a, b)]


def _polyval(c, x):
    """Value and derivative (Horner) of a polynomial, coefficients lowest degree first."""
    v = mpf(0) * x
    d = mpf(0) * x
    for ck in reversed(c):
        d = d * x + v
        v = v * x + ck
    return v, d


def _aberth(c, iters=200):
    """All complex roots by Aberth-Ehrlich iteration at the working precision.

    Starts from numpy's float64 roots, nudged into the complex plane; returns None when
    it does not converge (the caller then falls back to ``mpmath.polyroots``).
    """
    deg = len(c) - 1
    cf = np.array([float(v) for v in reversed(c)])
    if not np.all(np.isfinite(cf)) or cf[0] == 0:
        return None
    z0 = np.roots(cf)
    if len(z0) != deg or not np.all(np.isfinite(z0)):
        return None
    # Nudge every guess off the real axis, differently each, so that real guesses of a
    # near-double root can turn into a complex pair (and coincident guesses separate).
    z = [mpmath.mpc(complex(v) * (1 + 1e-9 * np.exp(1j * (2.1 * k + 0.4))))
         + mpmath.mpc(0, 1e-30) * (k + 1) for k, v in enumerate(z0)]
    for _ in range(iters):
        biggest = mpf(0)
        new = []
        inv = {}
        for k in range(deg):
            for j in range(k):
                diff = z[k] - z[j]
                if diff == 0:
                    return None
                inv[k, j] = 1 / diff
                inv[j, k] = -inv[k, j]
        for k in range(deg):
            v, d = _polyval(c, z[k])
            if v == 0:
                new.append(z[k])
                continue
            if d == 0:
                return None
            w = v / d
            s = sum(inv[k, j] for j in range(deg) if j != k)
            den = 1 - w * s
            step = w / den if den != 0 else w
            new.append(z[k] - step)
            biggest = max(biggest, abs(step) / (1 + abs(z[k])))
        z = new
        # Cubic convergence: a last step below 1e-20 leaves an error far below 1e-50.
        if biggest <= _ABERTH_DONE:
            return z
    return None


def _real_roots(c):
    """Real roots of a polynomial (lowest degree first) at the working precision, and the
    precision (digits) that keeps 30 digits of every root.

    Clustered roots (nearly equal semi-axes, q next to an axis) are ill-conditioned: a
    cluster of k roots of relative width w loses about (k - 1) log10(1/w) digits, so the
    caller repeats the solve at the precision asked for.
    """
    c = list(c)
    while c and c[-1] == 0:
        c.pop()
    if len(c) <= 1:
        return [], 0
    roots = _aberth(c)
    polish = roots is None
    if roots is None:  # not converged from the float64 guesses: mpmath's own solver
        for steps, extra in ((200, 60), (1000, 200), (5000, 600)):
            try:
                roots = mpmath.polyroots(c, maxsteps=steps, extraprec=extra, asc=True)
                break
            except mpmath.libmp.NoConvergence:
                continue
    if roots is None:
        raise RuntimeError("polyroots did not converge")
    if not isinstance(roots, (list, tuple)):
        roots = [roots]
    roots = [mpmath.mpc(z) for z in roots]
    # Relative condition number of each root: sum_k |c_k| |z|^k / (|z| |P'(z)|), with
    # P'(z_i) = c_n prod_{j != i} (z_i - z_j); the solve keeps 30 digits of every root.
    worst = mpf(1)
    cabs = [abs(ck) for ck in c]
    for i, z in enumerate(roots):
        dp = c[-1]
        for j, w in enumerate(roots):
            if j != i:
                dp *= z - w
        size = mpf(0)
        az = abs(z)
        for ck in reversed(cabs):
            size = size * az + ck
        den = abs(z) * abs(dp)
        if den == 0:
            worst = mpmath.inf
            break
        worst = max(worst, size / den)
    need = 30 + int(float(mpmath.log10(worst))) if worst < mpmath.inf else 10**6
    out = []
    for z in roots:
        if abs(z.imag) > mpf("1e-12") * (1 + abs(z)):
            continue  # genuinely complex; near-real pairs are kept and checked on f
        x = z.real
        for _ in range(20 if polish else 0):  # Newton polish, keep only improvements
            v, d = _polyval(c, x)
            if v == 0 or d == 0:
                break
            x_new = x - v / d
            v_new, _ = _polyval(c, x_new)
            if abs(v_new) >= abs(v):
                break
            x = x_new
        out.append(x)
    return out, need


def oracle_solve(q, l, delta):
    """All the information the oracle has about one point (see ``OracleResult``).

    Solved at DPS = 50 digits, and again at more digits while the roots of the polynomial
    are clustered more tightly than that resolves (nearly equal semi-axes, q next to an
    axis), up to MAX_DPS.
    """
    dps = DPS
    while True:
        res, need = _solve_at(q, l, delta, dps)
        if need <= dps or dps >= MAX_DPS:
            break
        dps = min(MAX_DPS, max(2 * dps, need))
    if res is None:
        raise RuntimeError(f"oracle found no surface point for q={q}, l={l}, delta={delta}")
    return res


def _solve_at(q, l, delta, dps):
    with mp.workdps(dps):
        qm = [mpf(float(v)) for v in np.asarray(q, dtype=float).reshape(3)]
        lm = [mpf(float(v)) for v in np.asarray(l, dtype=float).reshape(3)]
        dm = mpf(float(delta))

        def f(x):
            return sum(li * xi * xi for li, xi in zip(lm, x)) + dm

        def on_surface(x):
            scale = sum(abs(li) * xi * xi for li, xi in zip(lm, x)) + abs(dm)
            return scale == 0 or abs(f(x)) <= _ON_SURFACE * scale

        fq = f(qm)
        active = [i for i in range(3) if lm[i] != 0]
        values = sorted(set(lm[i] for i in active))
        groups = [(L, [i for i in active if lm[i] == L]) for L in values]
        # Candidates (x, family, lam, stationary): family = one of a circle or a pair of
        # closest points; stationary = a Lagrange point (lam its multiplier / 2).
        cands = []

        if fq == 0:
            cands.append((list(qm), False, mpf(0), True))

        # (a) generic roots of the cleared-denominator polynomial.
        weighted = []
        for L, idx in groups:
            w = sum(qm[i] ** 2 for i in idx)
            if w != 0:
                weighted.append((L, w))
        sq = [_pmul([mpf(1), 2 * L], [mpf(1), 2 * L]) for L, _ in weighted]
        poly = [mpf(0)]
        for g, (L, w) in enumerate(weighted):
            term = [L * w]
            for h in range(len(weighted)):
                if h != g:
                    term = _pmul(term, sq[h])
            poly = _padd(poly, term)
        term = [dm]
        for s in sq:
            term = _pmul(term, s)
        poly = _padd(poly, term)
        real_roots, need = _real_roots(poly)
        for lam in real_roots:
            x = list(qm)
            ok = True
            for i in active:
                den = 1 + 2 * lam * lm[i]
                if qm[i] == 0:
                    x[i] = mpf(0)
                elif den == 0:
                    ok = False
                else:
                    x[i] = qm[i] / den
            if ok:
                cands.append((x, False, lam, True))

        # (b) hard cases at each pole.
        for L, idx in groups:
            lam = -1 / (2 * L)
            x = list(qm)
            rest = mpf(0)
            for i in active:
                if i in idx:
                    continue
                x[i] = qm[i] / (1 + 2 * lam * lm[i])
                rest += lm[i] * x[i] ** 2
            rho2 = (-dm - rest) / L
            if rho2 < 0:
                continue
            rho = mpmath.sqrt(rho2)
            nq = mpmath.sqrt(sum(qm[i] ** 2 for i in idx))
            if nq > 0:
                for i in idx:
                    x[i] = rho * qm[i] / nq
                cands.append((x, False, lam, False))
            else:
                for sgn in (1, -1):
                    y = list(x)
                    for i in idx:
                        y[i] = mpf(0)
                    y[idx[-1]] = sgn * rho
                    cands.append((y, rho > 0, lam, True))

        # (d) singular points of the surface (cone apex / apex line).
        if dm == 0:
            x = list(qm)
            for i in active:
                x[i] = mpf(0)
            cands.append((x, False, None, True))

        scored = []
        for x, family, lam, stationary in cands:
            if not on_surface(x):
                continue
            d2 = sum((xi - qi) ** 2 for xi, qi in zip(x, qm))
            scored.append((d2, x, family, lam, stationary))
        if not scored:
            return None, max(need, 2 * dps)
        scored.sort(key=lambda t: t[0])
        d2, x, family, lam, stationary = scored[0]
        dist = mpmath.sqrt(d2)
        unique = not family
        margin = mpmath.inf  # distance gap to the nearest candidate > _APART away
        for d2b, xb, _, lamb, statb in scored[1:]:
            sep = mpmath.sqrt(sum((a - b) ** 2 for a, b in zip(x, xb)))
            if sep <= _SAME_POINT and statb and not stationary:
                lam, stationary = lamb, True  # the same point as a stationary one
            if sep > _APART:
                margin = min(margin, mpmath.sqrt(d2b) - dist)
            if sep > _SAME_POINT and d2b - d2 <= _TIE * (1 + d2):
                unique = False
        if not unique:
            margin = mpf(0)
        sign = 1 if fq > 0 else (-1 if fq < 0 else 0)
        r = sign * dist
        return OracleResult(float(r), np.array([float(v) for v in x]), unique, d2, fq,
                            len(scored), float(margin), dps,
                            _condition(x, lam, qm, lm) if unique else math.inf), need


def _condition(x, lam, qm, lm):
    """Sensitivity of the closest point to componentwise relative changes of l and q.

    Implicit function theorem on F(p, mu) = (p - q + mu Lambda p, f(p)) = 0 with
    mu = 2 lam: dp/dtheta = -[J^-1 dF/dtheta]_p, J = [[I + mu Lambda, Lambda p],
    [2 (Lambda p)^T, 0]]. Returns max_k |theta_k| ||dp/dtheta_k|| (m): a relative change
    eps of any one input moves p by about eps times this. inf where J is singular (a
    circle or pair of closest points, the cone's apex).
    """
    if lam is None:
        return math.inf
    mu = 2 * lam  # J and the right-hand sides are formed at full precision; only the
    # magnitude of the answer matters, so the solve itself is done in float64.
    J = np.zeros((4, 4))
    B = np.zeros((4, 6))
    for i in range(3):
        J[i, i] = float(1 + mu * lm[i])
        J[i, 3] = float(lm[i] * x[i])
        J[3, i] = float(2 * lm[i] * x[i])
        B[i, i] = float(mu * x[i]) * float(abs(lm[i]))  # d/dl_i, scaled by |l_i|
        B[3, i] = float(x[i] * x[i]) * float(abs(lm[i]))
        B[i, 3 + i] = -float(abs(qm[i]))  # d/dq_i, scaled by |q_i|
    try:
        with np.errstate(all="ignore"):
            if not np.linalg.cond(J) < 1e15:
                return math.inf
            dz = np.linalg.solve(J, B)
    except np.linalg.LinAlgError:
        return math.inf
    return float(np.max(np.linalg.norm(dz[:3], axis=0)))


def oracle_distance(q, l, delta):
    """(signed distance, closest point (3,)) of one point q to sum l_i x_i^2 + delta = 0."""
    res = oracle_solve(q, l, delta)
    return res.r, res.p


def oracle_batch(Q, L, D):
    """``oracle_solve`` over rows: Q (N, 3), L (N, 3) or (3,), D (N,) or scalar."""
    Q = np.asarray(Q, dtype=float).reshape(-1, 3)
    L = np.broadcast_to(np.asarray(L, dtype=float), Q.shape)
    D = np.broadcast_to(np.asarray(D, dtype=float), Q.shape[:1])
    return [oracle_solve(q, l, d) for q, l, d in zip(Q, L, D)]


# ---------------------------------------------------------------------------------------
# Second, independent method: dense sampling of a parameterisation + Newton (float64).
# ---------------------------------------------------------------------------------------

def _surface_samples(q, l, delta, n_u=128, n_phi=96):
    """Points (M, 3) on the surface from an explicit parameterisation of its kind."""
    l = np.asarray(l, dtype=float)
    pos = [i for i in range(3) if l[i] > 0]
    neg = [i for i in range(3) if l[i] < 0]
    zero = [i for i in range(3) if l[i] == 0]
    s = np.where(l != 0, 1.0 / np.sqrt(np.abs(np.where(l != 0, l, 1.0))), 0.0)
    reach = 2.0 * np.linalg.norm(q) + 2.0 * s.max()
    umax = np.arcsinh(reach / s[l != 0].min()) + 0.5
    phi = np.linspace(0.0, 2 * np.pi, n_phi, endpoint=False)
    pts = []
    if delta < 0 and len(pos) == 3:  # ellipsoid
        th = np.linspace(0.0, np.pi, n_u)
        T, P = np.meshgrid(th, phi, indexing="ij")
        x = np.zeros(T.shape + (3,))
        x[..., pos[0]] = s[pos[0]] * np.sin(T) * np.cos(P)
        x[..., pos[1]] = s[pos[1]] * np.sin(T) * np.sin(P)
        x[..., pos[2]] = s[pos[2]] * np.cos(T)
        pts.append(x.reshape(-1, 3))
    elif delta < 0 and len(pos) == 2 and len(neg) == 1:  # one sheet
        u = np.linspace(-umax, umax, n_u)
        U, P = np.meshgrid(u, phi, indexing="ij")
        x = np.zeros(U.shape + (3,))
        x[..., pos[0]] = s[pos[0]] * np.cosh(U) * np.cos(P)
        x[..., pos[1]] = s[pos[1]] * np.cosh(U) * np.sin(P)
        x[..., neg[0]] = s[neg[0]] * np.sinh(U)
        pts.append(x.reshape(-1, 3))
    elif delta < 0 and len(pos) == 1 and len(neg) == 2:  # two sheets
        u = np.linspace(0.0, umax, n_u)
        U, P = np.meshgrid(u, phi, indexing="ij")
        for sgn in (1.0, -1.0):
            x = np.zeros(U.shape + (3,))
            x[..., pos[0]] = sgn * s[pos[0]] * np.cosh(U)
            x[..., neg[0]] = s[neg[0]] * np.sinh(U) * np.cos(P)
            x[..., neg[1]] = s[neg[1]] * np.sinh(U) * np.sin(P)
            pts.append(x.reshape(-1, 3))
    elif delta == 0 and len(pos) == 2 and len(neg) == 1:  # cone
        tmax = reach / s[l != 0].min()
        t = np.geomspace(1e-12 * tmax, tmax, n_u // 2)
        t = np.concatenate([-t[::-1], [0.0], t])
        Tt, P = np.meshgrid(t, phi, indexing="ij")
        x = np.zeros(Tt.shape + (3,))
        x[..., pos[0]] = s[pos[0]] * Tt * np.cos(P)
        x[..., pos[1]] = s[pos[1]] * Tt * np.sin(P)
        x[..., neg[0]] = s[neg[0]] * Tt
        pts.append(x.reshape(-1, 3))
    elif delta < 0 and len(pos) == 2 and len(zero) == 1:  # (elliptic) cylinder
        P = np.linspace(0.0, 2 * np.pi, 4 * n_phi, endpoint=False)
        x = np.zeros(P.shape + (3,))
        x[:, pos[0]] = s[pos[0]] * np.cos(P)
        x[:, pos[1]] = s[pos[1]] * np.sin(P)
        x[:, zero[0]] = q[zero[0]]
        pts.append(x)
    elif delta < 0 and len(pos) == 1 and len(neg) == 1 and len(zero) == 1:  # hyperbolic cyl
        u = np.linspace(-umax, umax, 8 * n_u)
        for sgn in (1.0, -1.0):
            x = np.zeros(u.shape + (3,))
            x[:, pos[0]] = sgn * s[pos[0]] * np.cosh(u)
            x[:, neg[0]] = s[neg[0]] * np.sinh(u)
            x[:, zero[0]] = q[zero[0]]
            pts.append(x)
    else:
        raise ValueError(f"no parameterisation for l={l}, delta={delta}")
    return np.concatenate(pts)


def multistart_distance(q, l, delta, starts=16, iters=40):
    """Distance (unsigned) and point from sampling + Newton on the Lagrange system.

    Every value returned is the distance to a point verified to lie on the surface, so it
    is an upper bound of the true distance; it is the distance when a start converged to
    the global minimiser.
    """
    q = np.asarray(q, dtype=float)
    l = np.asarray(l, dtype=float)
    X = _surface_samples(q, l, delta)
    d = np.linalg.norm(X - q, axis=1)
    best = int(np.argmin(d))
    best_d, best_x = float(d[best]), X[best].copy()
    order = np.argsort(d)[:starts]
    x = X[order].copy()
    g = l * x
    gg = np.einsum("ij,ij->i", g, g)
    mu = np.where(gg > 0, np.einsum("ij,ij->i", g, q - x) / np.where(gg > 0, gg, 1), 0.0)
    n = len(x)
    for _ in range(iters):
        g = l * x
        F = np.concatenate([x - q + mu[:, None] * g,
                            0.5 * (np.einsum("ij,ij->i", l * x, x) + delta)[:, None]], axis=1)
        J = np.zeros((n, 4, 4))
        J[:, :3, :3] = np.eye(3) + mu[:, None, None] * np.diag(l)
        J[:, :3, 3] = g
        J[:, 3, :3] = g
        with np.errstate(all="ignore"):  # minimum-norm step: a circle of solutions is fine
            step = np.einsum("nij,nj->ni", np.linalg.pinv(J, rcond=1e-13), F)
        step[~np.all(np.isfinite(step), axis=1)] = 0.0
        x = x - step[:, :3]
        mu = mu - step[:, 3]
        if np.all(np.abs(step[:, :3]) <= 1e-17 * (1 + np.abs(x))):
            break
    with np.errstate(all="ignore"):
        fx = np.einsum("ij,ij->i", l * x, x) + delta
        scale = np.einsum("ij,ij->i", np.abs(l) * x, x) + abs(delta)
        good = np.isfinite(fx) & (np.abs(fx) <= 1e-12 * np.maximum(scale, 1e-300))
    if good.any():
        dn = np.linalg.norm(x[good] - q, axis=1)
        k = int(np.argmin(dn))
        if dn[k] < best_d:
            best_d, best_x = float(dn[k]), x[good][k]
    return best_d, best_x
