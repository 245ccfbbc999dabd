"""How many iterations each bracketed root finder needs for the general quadrics, in
float, over the band the likelihood needs (docs/design/general-root-finder.md):
``python tests/root_study.py [--n 20000] [--out build/root_study.json]``.

Points lie at signed distances uniform in +-8 sigma_d (sigma_d = 2.5 mm, the ranges'
widest: +-20 mm) from random surfaces of the six general kinds (semi-axes 8-100 mm,
aspect up to 8, the datapath's supported shapes), a tenth of them next to a pole's
axis. For each point and method: the iterations until the distance is within 1 um of
the exact one (the closest point from lambda as p = q / (1 + 2 lambda l)), from the
finite bracket of docs/model.md (golden/model/contact.py) or from one Newton step at 0
(the Sampson estimate). Prints the largest, 99.9% and median counts per method, writes
JSON."""
import argparse
import json
import math
from pathlib import Path

import numpy as np
from cases import shapes

from golden.model.contact import quadric_closest
from golden.model.kinds import KINDS, shape_terms

GENERAL = ("ellipsoid", "hyperboloid1", "hyperboloid2", "cone", "elliptic_cylinder", "hyperbolic_cylinder")
BAND = 0.020  # m: 8 sigma_d at sigma_d = 2.5 mm
TOL = 1e-6  # m: the distance's target error
MAX = 60


def g_terms(lam, q, l, delta):
    s = 1.0 / (1.0 + 2.0 * lam * l)
    t = l * q * q * s * s
    return delta + t.sum(), -4.0 * (l * t * s).sum(), 24.0 * (l * l * t * s * s).sum()


def distance(lam, q, l):
    return math.sqrt(float(np.sum((q - q / (1.0 + 2.0 * lam * l)) ** 2)))


def bracket(q, l, delta):
    """The finite bracket [a, b] of docs/model.md (the same as quadric_closest's)."""
    f0 = float(np.sum(l * q * q) + delta)
    outside = f0 > 0
    lp = l.min() if outside else l.max()
    k = int(np.argmin(l) if outside else np.argmax(l))
    qk = abs(q[k])
    if outside:
        if lp < 0:
            p0 = float(np.sum(np.where(l > 0, l * q * q, 0.0)))
            return 0.0, max(0.0, (1.0 - qk * math.sqrt(-lp / (p0 + delta))) / (-2.0 * lp))
        s = float(np.sum(np.where(l > 0, q * q / np.where(l > 0, l, 1.0), 0.0)))
        return 0.0, 0.5 * math.sqrt(s / -delta)
    n0 = float(np.sum(np.where(l < 0, -l * q * q, 0.0)))
    return min(0.0, (qk * math.sqrt(lp / (n0 - delta)) - 1.0) / (2.0 * lp)), 0.0


def bisection(q, l, delta, a, b, d_star):
    for k in range(MAX):
        m = 0.5 * (a + b)
        if abs(distance(m, q, l) - d_star) <= TOL:
            return k + 1
        if g_terms(m, q, l, delta)[0] > 0:
            a = m
        else:
            b = m
    return MAX


def newton(q, l, delta, a, b, d_star, halley=False, safeguard=True, start=0.0):
    """Newton (or Halley) from lambda = ``start`` on the decreasing g, the bracket kept;
    a step leaving it is a bisection (counted). Returns (iterations, bisections)."""
    lam, bis = start, 0
    for k in range(MAX):
        g, dg, d2g = g_terms(lam, q, l, delta)
        if g > 0:
            a = lam
        elif g < 0:
            b = lam
        step = g / dg
        if halley:
            step = step / (1.0 - 0.5 * step * d2g / dg)
        nxt = lam - step
        if not (a < nxt < b):
            if not safeguard:
                return MAX, bis
            nxt, bis = 0.5 * (a + b), bis + 1
        lam = nxt
        if abs(distance(lam, q, l) - d_star) <= TOL:
            return k + 1, bis
    return MAX, bis


def points(rng, n):
    """(kind name, q (3,), l (3,), delta) of n points in the band."""
    out = []
    while len(out) < n:
        name = GENERAL[rng.integers(len(GENERAL))]
        kind = KINDS[name]
        th = shapes(rng, kind, 1, smin=0.008, smax=0.1, aspect=8.0)
        l, delta = shape_terms(np.array([kind.code]), th)
        l, delta = l[0], float(delta[0])
        x = rng.normal(size=3) * np.maximum(th[0, 6:9], 0.01)
        if rng.random() < 0.1:  # next to a pole's axis
            x[rng.integers(3)] *= 1e-3
        p0, p1, p2, _ = quadric_closest(*x, *l, delta)
        p = np.array([p0, p1, p2])
        nrm = l * p
        if not np.linalg.norm(nrm) > 0:
            continue
        nrm /= np.linalg.norm(nrm)
        q = p + rng.uniform(-BAND, BAND) * nrm
        d_true = quadric_closest(*q, *l, delta)[3]
        if abs(d_true) > BAND:
            continue
        out.append((name, q, l, delta))
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--n", type=int, default=20000)
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--out", default="build/root_study.json")
    args = ap.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    methods = ("bisection", "newton", "newton_from_g_positive_end", "halley", "halley_from_g_positive_end",
               "newton_unguarded")
    rows = {m: [] for m in methods}
    kinds = []
    bis, pole = {m: 0 for m in methods if m.startswith(("newton_from", "halley", "newton"))}, 0
    for name, q, l, delta in points(rng, args.n):
        a, b = bracket(q, l, delta)
        lo, hi = a, b
        for _ in range(200):  # the exact root, to the last bit
            m = 0.5 * (lo + hi)
            if m in (lo, hi):
                break
            lo, hi = (m, hi) if g_terms(m, q, l, delta)[0] > 0 else (lo, m)
        lam = 0.5 * (lo + hi)
        if np.min(np.abs(1.0 + 2.0 * lam * l)) < 1e-5:  # at a pole: the surface fills p, no root needed
            pole += 1
            continue
        d_star = distance(lam, q, l)
        rows["bisection"].append(bisection(q, l, delta, a, b, d_star))
        kinds.append(name)
        left = a if a < 0 else 0.0  # the end where g >= 0: 0 outside, a inside
        for m, h, x0 in (("newton", False, 0.0), ("halley", True, 0.0), ("newton_from_g_positive_end", False, left),
                         ("halley_from_g_positive_end", True, left)):
            k, nb = newton(q, l, delta, a, b, d_star, halley=h, start=x0)
            rows[m].append(k)
            bis[m] += nb > 0
        rows["newton_unguarded"].append(newton(q, l, delta, a, b, d_star, safeguard=False)[0])
        bis["newton_unguarded"] = rows["newton_unguarded"].count(MAX)
    out = {"points": len(rows["bisection"]), "pole_points": pole, "band_m": BAND, "tol_m": TOL, "methods": {}}
    for m, ks in rows.items():
        ks = np.array(ks)
        kind = np.array(kinds)
        out["methods"][m] = {"max": int(ks.max()), "q999": float(np.quantile(ks, 0.999)),
                             "median": float(np.median(ks)), "mean": float(ks.mean()),
                             "failed": int(np.sum(ks >= MAX)),
                             "safeguard_used": bis.get(m),
                             "max_by_kind": {k: int(ks[kind == k].max()) for k in GENERAL if np.any(kind == k)}}
        print(f"{m}: iterations to {TOL * 1e6:g} um: max {ks.max()}, 99.9% {np.quantile(ks, 0.999):.0f}, "
              f"median {np.median(ks):.0f}, mean {ks.mean():.2f}; not converged in {MAX}: {np.sum(ks >= MAX)}"
              + (f"; a bisection step on {bis[m]} points" if m in bis else "")
              + "; max by kind " + ", ".join(f"{k} {v}" for k, v in out["methods"][m]["max_by_kind"].items()))
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=1))
    print(f"{out['points']} points, {pole} at a pole; wrote {args.out}")


if __name__ == "__main__":
    main()
