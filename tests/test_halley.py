# amaranth: UnusedElaboratable=no
"""golden/fixed/halley.py, one pass of design D's root finder: iterated, it reaches the
float model's distance in the band within 14 passes (the hard case next to a pole
flagged); its compiled model and its RTL equal its NumPy model bit for bit.

``python tests/test_halley.py [--n 20000]`` prints the study's figures (the design
note's)."""
import argparse
import math

import numpy as np
import pytest
from root_study import bracket, points

import golden.fixed.dataflow as D
from golden.fixed import formats as FX
from golden.fixed import halley as H
from golden.fixed.compiled import compile_graph
from golden.model.contact import quadric_closest

GRAPH = H.build_pass()
LAM = H.FORMATS["lam"]


def _sample(n, seed):
    """(points' q, l, delta, the first pass's registers) of n points of root_study's
    generator: the six general kinds, signed distances in +-20 mm, a tenth next to a pole."""
    pts = points(np.random.default_rng(seed), n)
    q = np.array([p[1] for p in pts])
    l = np.array([p[2] for p in pts])
    delta = np.array([p[3] for p in pts])
    qn, ln = H.normalise(q, l)
    br = np.array([bracket(qn[i], ln[i], delta[i]) for i in range(n)])
    return q, l, delta, H.registers(qn, ln, delta, br[:, 0], br[:, 1])


def distance(lam, q, l, delta):
    """|q - p| with p_i = q_i / (1 + 2 lam l_i) (lam in q's units), the pole's coordinate
    taken from the surface where its d_k < FILL_BELOW, as the lanes do (the hard case)."""
    d = 1.0 + 2.0 * lam * l
    p = q / d
    outside = float(np.sum(l * q * q) + delta) > 0
    k = int(np.argmin(l) if outside else np.argmax(l))
    if (l[k] < 0 if outside else l[k] > 0) and d[k] < FX.FILL_BELOW:
        rest = sum(l[i] * p[i] ** 2 for i in range(3) if i != k)
        p[k] = math.copysign(math.sqrt(max(0.0, (-delta - rest) / l[k])), q[k])
    return float(np.linalg.norm(q - p))


def study(n, seed=3):
    """Iterate the NumPy model over n points: {errors_m, passes, flagged, pole_d}."""
    q, l, delta, regs = _sample(n, seed)
    lam_i, passes, flagged = H.iterate(GRAPH, regs)
    s2 = 1.0 / np.max(np.abs(l), axis=1)
    lam = LAM.real(lam_i) * s2  # lam' S^2
    err = np.array([abs(distance(lam[i], q[i], l[i], delta[i]) - abs(quadric_closest(*q[i], *l[i], delta[i])[3]))
                    for i in range(n)])
    # the float root's smallest d_i (how near a pole the point is)
    pole_d = np.array([np.min(np.abs(1.0 + 2.0 * _float_root(q[i], l[i], delta[i]) * l[i])) for i in range(n)])
    return {"errors_m": err, "passes": passes, "flagged": flagged, "pole_d": pole_d, "regs": regs}


def _float_root(q, l, delta):
    lo, hi = bracket(q, l, delta)
    for _ in range(200):
        m = 0.5 * (lo + hi)
        if m in (lo, hi):
            break
        g = delta + float(np.sum(l * q * q / (1.0 + 2.0 * m * l) ** 2))
        lo, hi = (m, hi) if g > 0 else (lo, m)
    return 0.5 * (lo + hi)


@pytest.fixture(scope="module")
def band(request):
    saved = D.COMPILED_MIN_ROWS
    D.COMPILED_MIN_ROWS = None  # the NumPy model itself
    try:
        return study(3000, seed=5)
    finally:
        D.COMPILED_MIN_ROWS = saved


def test_passes_reach_the_float_distance_in_the_band(band):
    ok = ~band["flagged"]
    assert ok.mean() > 0.998
    assert band["passes"][ok].max() <= H.PASSES_MAX and band["passes"][ok].mean() < 3.0
    assert band["errors_m"][ok].max() < 1e-6  # 10 um is the target; 0.1 um measured
    # what is flagged is the hard case: a root next to a pole
    assert np.all(band["pole_d"][band["flagged"]] < 1e-3)


def _pass_inputs(regs, passes, rng):
    """Register sets as the unit sees them: every point's first pass and, for a random
    half of them, a later one (the iterate and bracket after k passes)."""
    sets = [{k: v.copy() for k, v in regs.items()}]
    cur = {k: v.copy() for k, v in regs.items()}
    for _ in range(passes):
        out, _ = D.evaluate(GRAPH, cur, {"unused": 0})
        for k in ("lam", "lo", "hi"):
            cur[k] = out[k]
        pick = rng.random(cur["lam"].size) < 0.5
        sets.append({k: v[pick] for k, v in cur.items()})
    return {k: np.concatenate([s[k] for s in sets]) for k in regs}


def _edge_inputs(rng, n):
    """Random registers over the formats' whole ranges: d <= 0, divisions by zero,
    saturating quotients and products, brackets of any order."""
    F = H.FORMATS
    out = {}
    for k, fmt in [("q", F["q"]), ("l", F["l"])]:
        for i in range(3):
            out[f"{k}{i}"] = rng.integers(fmt.lo, fmt.hi + 1, n)
    out["l0"][: n // 4] = 0
    out["delta"] = rng.integers(-1, 2, n)
    for k in ("lam", "lo", "hi"):
        out[k] = rng.integers(LAM.lo, LAM.hi + 1, n) >> rng.integers(0, 24, n)
    out["lam"][: n // 8] = -(1 << (LAM.frac - 1))  # lam = -1/2: d = 0 where l = 1
    out["l1"][: n // 8] = 1 << H.FORMATS["l"].frac
    return out


def _equal(want, got, keys):
    for k in keys:
        bad = np.flatnonzero(want[k] != got[k])
        assert bad.size == 0, f"{k} differs at {bad[:5]}: {want[k][bad[:5]]} vs {got[k][bad[:5]]}"


def test_compiled_pass_equals_numpy(band):
    run = compile_graph(GRAPH)
    assert run is not None  # every intermediate fits int64
    rng = np.random.default_rng(11)
    for regs in (_pass_inputs(band["regs"], 4, rng), _edge_inputs(rng, 4000)):
        got, got_ovf = run(regs, {"unused": 0})
        for masked in (True, False):
            saved = D.COMPILED_MIN_ROWS
            D.COMPILED_MIN_ROWS = None
            try:
                want, want_ovf = D.evaluate(GRAPH, regs, {"unused": 0}, masked=masked)
            finally:
                D.COMPILED_MIN_ROWS = saved
            _equal(want, got, GRAPH.outputs)
            assert np.array_equal(want_ovf, got_ovf)
    assert want_ovf.sum() > 100  # the edge vectors saturate


def test_rtl_pass_equals_model(band):
    """The pass as ``make lane-size LANE=halley CHAIN=2 II=2`` builds it (deep, radix 2, chain 2,
    a pass every 2 cycles), Amaranth's simulator, random stalls: next lam (``ll``), next
    lo (``r``), the overflow, done and bracket bits (flags) equal the model's."""
    from sim.harness import RtlDatapath
    rng = np.random.default_rng(12)
    traj = _pass_inputs({k: v[:150] for k, v in band["regs"].items()}, 3, rng)
    edge = _edge_inputs(rng, 100)
    regs = {k: np.concatenate([traj[k], edge[k]]) for k in traj}
    want, ovf = D.evaluate(GRAPH, regs, {"unused": 0})
    flags = (ovf.astype(int) * FX.FLAG_OVERFLOW + want["done"] * 4 + want["flag_8"] * 8 + want["flag_16"] * 16)
    with RtlDatapath(GRAPH, lanes=1, stall=0.3, seed=3, digits=1, deep=True, chain=2, ii=2) as rtl:
        ll, r, got_flags, _ = rtl.run(regs, {"unused": 0})
    _equal({"ll": want["lam"], "r": want["lo"], "flags": flags}, {"ll": ll, "r": r, "flags": got_flags},
           ("ll", "r", "flags"))
    assert ovf.sum() > 10 and want["done"].sum() > 50 and regs["lam"].size >= 300


def test_lane_size_builds_the_pass():
    """``make lane-size LANE=halley`` synthesises this graph; a name it does not know,
    or --general with another lane, is refused (before any synthesis)."""
    from hdl.size import GRAPHS, lane_size
    from hdl.size import main as size_main
    assert len(GRAPHS["halley"]().nodes) == len(GRAPH.nodes)
    with pytest.raises(ValueError, match="lane must be one of"):
        lane_size(lane="newton")
    assert size_main(["--general", "--lane", "halley"]) == 2


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=20000)
    ap.add_argument("--seed", type=int, default=3)
    args = ap.parse_args(argv)
    r = study(args.n, args.seed)
    ok = ~r["flagged"]
    err, passes = r["errors_m"][ok], r["passes"][ok]
    print(f"{args.n} points: flagged {int(r['flagged'].sum())} (smallest d at their roots "
          f"{', '.join(f'{x:.1e}' for x in r['pole_d'][r['flagged']])}); distance error max "
          f"{err.max() * 1e6:.3f} um, 99.9% {np.quantile(err, 0.999) * 1e6:.3f} um; passes max "
          f"{passes.max()}, 99.9% {np.quantile(passes, 0.999):.0f}, median {np.median(passes):.0f}, "
          f"mean {passes.mean():.2f}; histogram {np.bincount(r['passes']).tolist()}")


if __name__ == "__main__":
    main()
