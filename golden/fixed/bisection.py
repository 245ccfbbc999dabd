"""The bisection lane's root finder: the closest point of a central quadric in
normalised form by a fixed number of division-free bisection steps on P's Bernstein
coefficients and a chord step on the last bracket (``docs/datapath.md``)."""
from . import formats as FX
from .dataflow import Fmt
from .formats import FORMATS as F


def closest_point_general(g, gi, q, steps, is_gen):
    """The bisection lane: closest point of a central quadric in normalised form."""
    qn_f, u_f, t_f = F["qn"], F["u"], F["t"]
    pn_f, pos = F["pn"], F["pos"]
    out = {}
    with g.guard(is_gen):
        l = [gi["l0"], gi["l1"], gi["l2"]]
        qn = [g.mul(q[i], gi["invS"], qn_f, f"qn{i}") for i in range(3)]
        fa = F["bern_a"]
        delta_in = lambda fmt: g.mux(gi["cone"], g.zero(fmt), g.const(-1.0, fmt))  # noqa: E731
        a = [g.mul(l[i], g.square(qn[i], fa), fa, f"a{i}") for i in range(3)]
        f_q = g.sum(a + [delta_in(fa)], fa, "f_q")
        outside = g.not_(g.lt(f_q, g.zero(fa)), "outside")  # sigma = +1
        delta = delta_in(F["qn2"])  # the fill's, at its precision
        wf = F["w"]
        one_s, two_l = g.const(1.0, wf), [g.add(x, x, wf) for x in l]
        w = [g.mux(outside, g.sub(tl, one_s, wf), g.sub(g.sub(g.zero(wf), tl, wf), one_s, wf),
                   f"w{i}") for i, tl in enumerate(two_l)]
        uhi = g.mux(outside, gi["uhi_out"], gi["uhi_in"], "uhi")
        pk = g.mux(outside, gi["pk_out"], gi["pk_in"], "pk")
        rl = g.mux(outside, gi["rl_out"], gi["rl_in"], "rl")
        one_t = g.const(1.0, t_f)

        def factors(u):
            """T_j = 1 + u w_j and 1 - u."""
            T = [g.add(one_t, g.mul(u, w[j], t_f), t_f, f"T{j}") for j in range(3)]
            return T, g.sub(one_t, u, t_f, "one_minus_u")

        coef = _bernstein(g, a, w, uhi, gi["cone"])
        acc = F["u_acc"]
        sf = Fmt(steps + 2, steps)  # s = sum_k go_k 2**-k in [0, 1): the steps' choices
        s = g.zero(sf)
        for k in range(1, steps + 1):
            coef, go = bisect_step(g, coef, outside, k)
            s = g.mux(go, g.add(s, g.const(2.0**-k, sf), sf, f"mid{k}"), s, f"s{k}")
        lo = g.mul(uhi, s, acc, "lo")  # the bracket's left end uhi s (exact to 28 steps)
        u = g.cast(g.add(lo, g.shr(_chord(g, coef, uhi, acc), steps), acc), u_f, "u")
        T, om = factors(u)
        T_k = g.mux(g.eq(pk, 0), T[0], g.mux(g.eq(pk, 1), T[1], T[2]))
        fill = g.and_(g.not_(g.eq(pk, 3)), g.lt(T_k, g.const(FX.FILL_BELOW, t_f)), "fill")
        fill_i = [g.and_(fill, g.eq(pk, i)) for i in range(3)]
        pn = []
        for i in range(3):
            num = g.mul(qn[i], om, qn_f, f"num{i}")
            with g.guard(g.not_(fill_i[i])):
                pn.append(g.div(num, T[i], pn_f, f"pn{i}"))
        # the hard case: p'_k^2 = (-delta - sum_{i != k} l'_i p'_i^2) / l'_k
        b = []
        for i in range(3):
            with g.guard(g.not_(fill_i[i])):
                b.append(g.mul(l[i], g.square(pn[i], F["qn2"]), F["qn2"]))
        others = g.sum([g.mux(fill_i[i], g.zero(F["qn2"]), b[i]) for i in range(3)], F["qn2"])
        rhs = g.sub(g.sub(g.zero(F["qn2"]), delta, F["qn2"]), others, F["qn2"])
        with g.guard(fill):
            pk2 = g.max0(g.mul(rhs, rl, F["qn2"]))
            pk_mag = g.sqrt(pk2, pn_f, "pk_mag")
        q_k = g.mux(g.eq(pk, 0), qn[0], g.mux(g.eq(pk, 1), qn[1], qn[2]))
        pk_val = g.mux(g.lt(q_k, g.zero(qn_f)), g.sub(g.zero(pn_f), pk_mag, pn_f), pk_mag)
        pn = [g.mux(fill_i[i], pk_val, pn[i], f"p{i}") for i in range(3)]
        diff = [g.mul(g.sub(qn[i], pn[i], pn_f), gi["S"], pos, f"dq{i}") for i in range(3)]
        out["r2"] = g.dot(diff, diff, F["r2"], name="r2_gen")
        out["ne"] = [g.mul(l[i], pn[i], F["normal"], f"ne_gen{i}") for i in range(3)]
        out["outside"] = outside
    return out


BERNSTEIN_WEIGHTS = (60, 10, 4, 3, 4, 10, 60)  # 60 / C(6, m): c_m to P's Bernstein coefficients


def _bernstein(g, a, w, uhi, cone):
    """P(u) on [0, uhi] in Bernstein form, times a positive block scale (only the signs
    count): with s = u / uhi, each factor is x + t y (x = 1 - s, y = s; t = T_j(uhi) or
    1 - uhi), so P = sum_m c_m x^(6-m) y^m with c from the products below (about 45,
    once an evaluation), and b_m = c_m 60 / C(6, m) exactly. The c_m are shifted up
    together while all fit (a block exponent: 16, 8, 4, 2, 1 bits), then the weights."""
    bt, bh, bs, bk = F["bern_t"], F["bern_h"], F["bern_s"], F["bern_c"]
    one = g.const(1.0, bt)
    t = [g.add(one, g.mul(uhi, w[j], bt), bt, f"tb{j}") for j in range(3)]  # T_j(uhi)
    o = g.sub(g.const(1.0, F["bern_o"]), uhi, F["bern_o"], "ob")  # 1 - uhi, exact
    p = {}  # p[i] = t_j t_k over the two factors other than i
    K = [g.sum(a, bk, "K0")] + [[] for _ in range(4)]
    for i in range(3):
        j, k = [m for m in range(3) if m != i]
        s_, p[i] = g.add(t[j], t[k], bh), g.mul(t[j], t[k], bh)
        ps = g.mul(p[i], s_, bh)
        H = [g.add(s_, s_, bh), g.add(g.square(s_, bh), g.add(p[i], p[i], bh), bh),
             g.add(ps, ps, bh), g.square(p[i], bh)]  # (x^2 + s xy + p y^2)^2 after its leading 1
        for m in range(1, 5):
            K[m].append(g.mul(a[i], H[m - 1], bk))
    K = [K[0]] + [g.sum(x, bk, f"K{m}") for m, x in enumerate(K[1:], 1)]
    o2 = g.square(o, bt)
    oK = [g.mul(o, x, bk) for x in K]
    o2K = [g.mul(o2, x, bk) for x in K]
    c = []
    for m in range(7):
        terms = ([K[m]] if m <= 4 else []) + ([g.add(oK[m - 1], oK[m - 1], bk)] if 1 <= m <= 5 else []) \
            + ([o2K[m - 2]] if m >= 2 else [])
        c.append(g.sum(terms, bk))
    # delta's term: prod_j (x + t_j y)^2 = (x^3 + e1 x^2 y + e2 x y^2 + e3 y^3)^2
    e1 = g.sum(t, bh)
    e2 = g.sum(list(p.values()), bh)
    e3 = g.mul(p[2], t[2], bh)
    sq = lambda x, y: g.mul(x, y, bs)  # noqa: E731
    two = lambda x: g.add(x, x, bs)  # noqa: E731
    S = [g.const(1.0, bs), two(g.cast(e1, bs)), g.add(sq(e1, e1), two(g.cast(e2, bs)), bs),
         g.add(two(g.cast(e3, bs)), two(sq(e1, e2)), bs), g.add(sq(e2, e2), two(sq(e1, e3)), bs),
         two(sq(e2, e3)), sq(e3, e3)]
    c = [g.mux(cone, c[m], g.sub(c[m], S[m], bk), f"c{m}") for m in range(7)]
    top = 2.0**(bk.width - 1 - bk.frac)
    for shift in (16, 8, 4, 2, 1):  # the block exponent
        c = _scale_if_small(g, c, shift, top, bk)
    cn = [g.cast(x, F["bern_n"]) for x in c]
    bw = F["bern_w"]
    scaled = lambda x, k: g.scale(x, k, bw)  # noqa: E731
    by = {60: lambda x: g.sub(scaled(x, 6), scaled(x, 2), bw), 10: lambda x: g.add(scaled(x, 3), scaled(x, 1), bw),
          4: lambda x: scaled(x, 2), 3: lambda x: g.add(scaled(x, 1), g.cast(x, bw), bw)}
    rescale = FX.BERN_INT - (bw.width - 1 - bw.frac)  # read the weighted words as < 2**BERN_INT
    return [g.scale(by[wt](x), rescale, step_fmt(0), f"b{m}") for m, (wt, x) in enumerate(zip(BERNSTEIN_WEIGHTS, cn))]


def _chord(g, b, uhi, fmt):
    """The root's place in the last bracket, times its width at the first step (uhi):
    uhi s with s = b_0 / (b_0 - b_6), where the chord through P's end values (b_0, b_6)
    crosses zero (regula falsi), or s = 1/2 (the bisection's midpoint) where the ends do
    not straddle zero; s in [0, 1], so the quotient cannot clip."""
    e = F["bern_e"]
    e0, e6 = g.cast(b[0], e, "chord_b0"), g.cast(b[6], e, "chord_b6")
    zero = g.zero(e)
    down = g.and_(g.not_(g.lt(e0, zero)), g.not_(g.lt(zero, e6)))  # b_0 >= 0 >= b_6
    up = g.and_(g.not_(g.lt(zero, e0)), g.not_(g.lt(e6, zero)))    # b_0 <= 0 <= b_6
    den = g.sub(e0, e6, F["bern_d"], "chord_den")
    ok = g.and_(g.or_(down, up), g.not_(g.eq(den, 0)), "chord_ok")
    with g.guard(ok):
        s = g.div(e0, den, F["chord"], "chord_s")
    s = g.mux(ok, s, g.const(0.5, F["chord"]), "chord")
    return g.mul(uhi, s, fmt, "chord_du")


def _scale_if_small(g, xs, shift, top, fmt):
    """xs times 2**shift where all of them fit (|x| < top / 2**shift), else as they are."""
    lim = top * 2.0**-shift
    hi, lo = g.const(lim, fmt), g.const(-lim, fmt)
    small = g.all_([g.and_(g.lt(x, hi), g.not_(g.lt(x, lo))) for x in xs])
    with g.guard(small):  # where they are small, the doubling fits: no clamp
        up = [g.scale(x, shift, fmt, fits=True) for x in xs]
    return [g.mux(small, u, x) for u, x in zip(up, xs)]


def step_fmt(k):
    """The Bernstein coefficients' format after step k: the block-scaled values keep
    BERN_INT integer bits; the word narrows by BERN_SHRINK bits a step down to BERN_MIN
    (the bracket's relative precision needs fewer bits as it closes)."""
    width = max(FX.BERN_MIN, FX.BERN_WORD - FX.BERN_SHRINK * k)
    return Fmt(width, width - 1 - FX.BERN_INT)


def bisect_step(g, b, outside, k):
    """Step k of the bisection on P's Bernstein coefficients b (``step_fmt(k - 1)``):
    de Casteljau at 1/2 (exact averages, no multiplier), the sign of P at the midpoint,
    the half that holds the sign change rounded to ``step_fmt(k)`` and doubled (at most
    twice) while all of it fits half the range. Returns (coefficients, go right)."""
    f = b[0].fmt
    levels = [b]
    for r in range(1, 7):  # averages, exact: a level is one bit finer and one wider
        fs = Fmt(f.width + r, f.frac + r - 1)  # the sum, at the level above's fraction
        prev = levels[-1]
        levels.append([g.wire(g.add(prev[i], prev[i + 1], fs), Fmt(fs.width, fs.frac + 1), -1)
                       for i in range(len(prev) - 1)])
    mid = levels[6][0]
    zero = g.zero(mid.fmt)
    go = g.mux(outside, g.lt(zero, mid), g.lt(mid, zero), f"go{k}")
    nf = step_fmt(k)
    half = []
    for j in range(7):  # chosen at the deeper level's format (exact), then rounded once
        m = max(j, 6 - j)
        right, left = (g.wire(x, levels[m][0].fmt) for x in (levels[6 - j][j], levels[j][0]))
        half.append(g.cast(g.mux(go, right, left), nf))
    top = 2.0**FX.BERN_INT
    for _ in range(2):
        half = _scale_if_small(g, half, 1, top, nf)
    return half, go
