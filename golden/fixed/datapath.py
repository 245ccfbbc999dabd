"""The likelihood datapath, described once (``build_lane``), and the host's side of it.

Split of the work (the golden filter's ``_particle_log_lik``, stage by stage):

- once per particle, on the host (when its parameters change): R_e, p_e, the probe
  length c, the kind, a sphere's or cylinder's radius, and for a general quadric its
  shape normalised by the smallest semi-axis S (1/S, S, l' = l S^2, whether delta = 0)
  and, for each side of the surface, the bisection's bracket end (the nearest pole) and
  that pole's axis (``prepare_particles``);
- once per measurement, on the host: p_m, the probe axis z = R_m[:, 2], the world
  wrench f, m, u = z x f, |f|^2, the no-contact log-likelihood and the noise constants
  (``prepare_measurement``), so the noise model is run-time data, as is the cone
  normaliser's table (``cone_table``, a loadable lut); ``check_noise`` names a sigma
  outside the formats' ranges;
- per particle and measurement, in the datapath (``build_lane``):
  1. d = (p_m - p_e) + c z, clamped to the local range (p_e re-anchored by the host
     along the surface's invariant axes, ``reanchor``); the closed forms' axis
     component q_a = a.d, with a = R_e e_y for a cylinder (its axis), else R_e e_z
     (a plane's normal, a sphere's normal at its centre): the one column of R_e the
     fast lane stores; the general quadrics' q = R_e^T d;
  2. plane: r = q_a, n_e = e_z;
     sphere / cylinder: w = d - q_a a (a sphere's w = d), rho = |w|, r = rho - radius,
     n = w;
     general quadric: q' = q / S, a_i = l'_i q'_i^2, the side sigma = sign f(q'),
     division-free bisection on the sign of P(u) = (1-u)^2 sum_i a_i prod_{j!=i} T_j^2
     + delta prod_j T_j^2 with T_j = 1 + u (2 sigma l'_j - 1) (MODEL_NOTES' degree-6
     polynomial times (1-u)^6 > 0, lam = sigma u / (1-u) / (2 l_max)), a fixed number
     of steps, P in Bernstein form on the bracket (``_bernstein``) and each step de
     Casteljau at 1/2 (``_bisect_step``: additions only), then a chord step on the
     last bracket (``_chord``: regula falsi); p'_i = q'_i (1-u) / T_i,
     or from the surface where T_k ~ 0 (the hard case); r = sigma S |q' - p'|,
     n_e = l' p';
  3. n = R_e n_e (the closed forms: d less the cylinder's axis part, or R_e e_z),
     phi = n.f / |n| (eq. 6 about the contact point), |f_t| =
     sqrt(|f|^2 - phi^2), the moment about the tip t = m - c u;
  4. log L = log_norm - (r/s_d)^2/2 - (|t/s_M|^2 - 2 (c s_n/s_M)^2)/2 - ((|f_t| - mu phi)_+/s_F)^2/2
     - (pull tails of phi)^2/2 - log pi((mu phi)^2 + sqrt(2 pi) mu phi s_F + 2 s_F^2)
     (the last from a table over phi), floored at LL_FLOOR.
  The no-contact kind returns the measurement's no-contact value.
"""
import math
from dataclasses import dataclass
from functools import lru_cache, reduce

import numpy as np

from ..model.kinds import KINDS, PLANE
from ..model.likelihood import Constants, Measurement, log_lik_none
from ..model.prior import Noise
from . import formats as FX
from .dataflow import Fmt, Graph, evaluate
from .formats import FORMATS as F

KIND_NONE = 15  # the datapath's code for "no contact"
SPHERE, CYLINDER = KINDS["sphere"].code, KINDS["cylinder"].code
GENERAL_CODES = tuple(k.code for k in KINDS.values() if k.code > CYLINDER)
_SHARED_INPUTS = ["pe0", "pe1", "pe2", "c", "rad"]
PARTICLE_INPUTS = ["kind"] + [f"R{i}{j}" for i in range(3) for j in range(3)] + _SHARED_INPUTS
FAST_PARTICLE_INPUTS = ["kind", "ax0", "ax1", "ax2"] + _SHARED_INPUTS  # (general=False)
GENERAL_INPUTS = (["invS", "S", "l0", "l1", "l2", "cone", "unsup"]
                  + [f"{n}_{s}" for s in ("out", "in") for n in ("uhi", "pk", "rl")])


CONE_TABLE = "cone_norm"  # the loadable table's name


def _cone_table_reals(noise):
    """log pi((mu phi)^2 + sqrt(2 pi) mu phi s_F + 2 s_F^2) at phi = i * step."""
    phi = np.arange(FX.PHI_LUT_SIZE) * 2.0**FX.PHI_LUT_STEP_LOG2
    cone = noise.friction * phi
    s = noise.force
    return np.log(math.pi * (cone * cone + math.sqrt(2 * math.pi) * cone * s + 2 * s * s))


def cone_table(noise):
    """The cone normaliser's table for ``noise`` (int64, ll's format): the contents of the
    loadable lut ``CONE_TABLE`` (``evaluate``'s tables, the board's SET_TABLE)."""
    check_noise(noise)
    return F["ll"].quantise(_cone_table_reals(noise), "cone table")


def check_noise(noise):
    """A DatapathInputError naming every sigma of ``noise`` outside the formats' ranges
    (formats.NOISE_RANGES), the tip moment's correction beyond its format, or a cone the
    table's step cannot serve; else None."""
    bad = [f"{k} = {getattr(noise, k)} is outside [{lo}, {hi}]" for k, (lo, hi) in FX.NOISE_RANGES.items()
           if not lo <= getattr(noise, k) <= hi]
    if not bad:
        corr_max = FX.NOISE_FORMATS["corr_c"].hi * 2.0**-FX.NOISE_FORMATS["corr_c"].frac / math.sqrt(2.0)
        if noise.unloaded_force / noise.torque > corr_max:
            bad.append(f"unloaded_force / torque = {noise.unloaded_force / noise.torque:.4g} per m is "
                       f"above {corr_max:.4g}")
        if noise.friction / noise.force > FX.CONE_SLOPE_MAX:
            bad.append(f"friction / force = {noise.friction / noise.force:.4g} per N is above "
                       f"{FX.CONE_SLOPE_MAX} (the cone table's step)")
        top = FX.PHI_LUT_SIZE * 2.0**FX.PHI_LUT_STEP_LOG2
        if noise.max_force + 10 * noise.pull_force > top:
            bad.append(f"max_force + 10 pull_force = {noise.max_force + 10 * noise.pull_force:.4g} N "
                       f"is beyond the cone table's {top:g} N")
    if bad:
        raise DatapathInputError("the noise model is outside the fixed-point datapath's ranges: "
                                 + "; ".join(bad))


def build_lane(steps: int = FX.BISECTION_STEPS, general: bool = True):
    """The datapath of one lane as a graph (inputs: PARTICLE_INPUTS and GENERAL_INPUTS
    if ``general``, else FAST_PARTICLE_INPUTS; and the measurement's; outputs ``ll``,
    ``r``, ``flags``). The noise model is not the graph's: its constants are measurement
    registers and its cone table the loadable lut ``CONE_TABLE`` (default: ``Noise()``'s)."""
    if isinstance(steps, Noise):
        raise TypeError("build_lane takes no noise model (run-time data: FixedModel, the driver)")
    if not isinstance(steps, int) or isinstance(steps, bool) or not 4 <= steps <= 40:
        raise ValueError(f"bisection steps must be an integer in [4, 40], not {steps!r}")
    return _build_lane(steps, bool(general))


@lru_cache(maxsize=16)
def _build_lane(steps, general):
    g = Graph()
    g.bisection_steps = steps if general else 0  # (the closed forms have no bisection)
    pos, loc, rot, force, ll = F["pos"], F["local"], F["rot"], F["force"], F["ll"]
    inp = g.input
    kind = inp("kind", F["kind"])
    if general:
        R = [[inp(f"R{i}{j}", rot) for j in range(3)] for i in range(3)]
    else:  # the closed forms need one column of R_e: a plane's e_z, a cylinder's e_y
        ax = [inp(f"ax{i}", rot) for i in range(3)]
    pe = [inp(f"pe{i}", pos) for i in range(3)]
    c, rad = inp("c", loc), inp("rad", loc)
    if general:
        gi = {n: inp(n, fmt) for n, fmt in [
            ("invS", F["inv_scale"]), ("S", pos), ("l0", F["shape"]), ("l1", F["shape"]),
            ("l2", F["shape"]), ("cone", F["bool"]), ("unsup", F["bool"])]}
        for side in ("out", "in"):
            gi[f"uhi_{side}"] = inp(f"uhi_{side}", F["u"])
            gi[f"pk_{side}"] = inp(f"pk_{side}", F["axis"])
            gi[f"rl_{side}"] = inp(f"rl_{side}", F["recip_shape"])
    m = {n: inp(n, fmt, "meas") for n, fmt in [
        ("pm0", pos), ("pm1", pos), ("pm2", pos), ("z0", rot), ("z1", rot), ("z2", rot),
        ("f0", force), ("f1", force), ("f2", force), ("m0", F["moment"]), ("m1", F["moment"]),
        ("m2", F["moment"]), ("u0", force), ("u1", force), ("u2", force), ("ff", F["force2"]),
        ("ll_none", ll), ("log_norm", ll), ("fmax", force), ("mu", F["coef"])]
        + list(FX.NOISE_FORMATS.items())}

    is_plane, is_sph, is_cyl = g.eq(kind, PLANE), g.eq(kind, SPHERE), g.eq(kind, CYLINDER)
    is_round = g.or_(is_sph, is_cyl)
    is_none = g.eq(kind, KIND_NONE)
    is_contact = g.not_(is_none)
    is_gen = g.not_(g.or_(g.or_(is_plane, is_round), is_none))
    if general:  # the closed forms' axis, as the fast lane's host prepares it
        ax = [g.mux(is_cyl, R[i][1], R[i][2], f"ax{i}") for i in range(3)]

    with g.guard(is_contact):
        # 1. contact point, object frame: d = (p_m - p_e) + c z in world width, then
        # local (the host re-anchors p_e along the surface's invariant axes)
        d, far_d = [], []
        for i in range(3):
            dw = g.add(g.sub(m[f"pm{i}"], pe[i], pos), g.mul(c, m[f"z{i}"], loc), pos, f"dw{i}")
            di, fi = _clamp(g, dw, FX.LOCAL_MAX, loc, f"d{i}")
            d.append(di)
            far_d.append(fi)
        if general:  # q = R_e^T d; the axis component q_a is q's e_y or e_z one
            q = [g.dot([R[0][j], R[1][j], R[2][j]], d, loc, name=f"q{j}") for j in range(3)]
            q_a = g.mux(is_cyl, q[1], q[2], "q_a")
        else:
            q_a = g.dot(ax, d, loc, name="q_a")

        # 2a. sphere / cylinder: w = d less a cylinder's axis part q_a a, rho^2 = |w|^2
        # (exact squares; q_a's rounding and |a| != 1 enter only squared, where
        # |d|^2 - q_a^2 would cancel to tens of um); w is also their world normal
        r2, nl = F["r2"], F["normal_local"]
        q_ax = g.mux(is_cyl, q_a, g.zero(loc), "q_axis")
        w = [g.sub(d[i], g.mul(q_ax, ax[i], loc), nl, f"w{i}") for i in range(3)]
        with g.guard(is_round):
            rho2 = g.sum([g.square(w[i], r2, f"wsq{i}") for i in range(3)], r2, "rho2")

        # 2b. general quadrics
        nrm = F["normal"]
        if general:
            gen = _general(g, gi, q, steps, is_gen)
            root_in = g.mux(is_round, rho2, gen["r2"])
        else:
            root_in = rho2
        with g.guard(g.not_(is_plane)):
            root = g.sqrt(root_in, pos, "root")
        with g.guard(is_round):
            r_round = g.sub(root, rad, pos, "r_round")
        if general:
            with g.guard(is_gen):
                r_gen = g.mux(gen["outside"], root, g.sub(g.zero(pos), root, pos))
            r = g.mux(is_plane, g.cast(q_a, pos), g.mux(is_round, r_round, r_gen), "r")
        else:
            r = g.mux(is_plane, g.cast(q_a, pos), r_round, "r")

        # 3. the world normal: the closed forms' R_e n_e without the rotation's nine
        # products, as R_e R_e^T d = d: a sphere's d, a cylinder's d - q_a a (the axis
        # dropped), a plane's a = R_e e_z (and a sphere's at its centre, as the float
        # model's closed form; a cylinder's axis has no normal: degenerate); |n| = 1 or
        # rho, so the closed forms need no second root; a general quadric's R_e l' p'
        # and its norm from a root
        at_centre = g.eq(rho2, 0)
        flat = g.or_(is_plane, g.and_(is_sph, at_centre))
        n = [g.mux(flat, g.cast(ax[i], nl), w[i], f"n{i}") for i in range(3)]
        nn = g.mux(flat, g.const(1.0, nl), g.cast(root, nl), "nn_closed")
        if general:
            with g.guard(is_gen):
                n_gen = [g.dot(R[i], gen["ne"], nrm, name=f"n_gen{i}") for i in range(3)]
                nn_gen = g.sqrt(g.dot(n_gen, n_gen, F["normal2"], name="nn2"), nrm, "nn_gen")
            n = [g.mux(is_gen, n_gen[i], g.cast(n[i], nrm), f"n{i}") for i in range(3)]
            nn = g.mux(is_gen, nn_gen, g.cast(nn, nrm), "nn")
        dot = g.dot(n, [m["f0"], m["f1"], m["f2"]], F["dot"], name="nf")
        degenerate = g.eq(nn, 0)
        with g.guard(g.not_(degenerate)):
            phi_q = g.div(dot, nn, force, "phi_q")
        phi = g.mux(degenerate, g.zero(force), phi_q, "phi")
        f2 = F["force2"]
        ft2 = g.max0(g.sub(m["ff"], g.square(phi, f2), f2), "ft2")
        ft = g.sqrt(ft2, force, "ft")
        t = [g.sub(m[f"m{i}"], g.mul(c, m[f"u{i}"], F["moment"]), F["moment"], f"t{i}")
             for i in range(3)]

        # 4. normalised residues (clamped: beyond Z_CLAMP the particle is FAR)
        zs = []
        z_r, far_r = _zscore(g, r, m, "sd", "r")
        zs.append(z_r)
        fars = far_d + [far_r]
        for i in range(3):
            z, far = _zscore(g, t[i], m, "sm", f"t{i}")
            zs.append(z)
            fars.append(far)
        cone = g.mul(m["mu"], g.max0(phi), force, "cone")
        z_f, far_f = _zscore(g, g.max0(g.sub(ft, cone, force)), m, "sf", "ft")
        zs.append(z_f)
        fars.append(far_f)
        pull = g.mux(g.lt(phi, g.zero(force)), phi,
                     g.mux(g.lt(m["fmax"], phi), g.sub(phi, m["fmax"], force), g.zero(force)))
        z_p, far_p = _zscore(g, pull, m, "sphi", "pull")
        zs.append(z_p)
        fars.append(far_p)
        z2 = F["zscore2"]
        chi2 = g.sum([g.mul(z, z, z2, f"zz{k}") for k, z in enumerate(zs)], z2, "chi2_sum")
        # the tip moment's corrected score: less (c sqrt(2) s_n / s_M)^2, the force noise's share
        z_c = g.mul(c, m["corr_c"], F["zscore"], "z_c")
        half_sq = g.sub(chi2, g.mul(z_c, z_c, z2, "zz_c"), z2, "chi2")
        half_sq = g.shr(half_sq, 1, "half_chi2")
        lut = g.lut(phi, _cone_table_reals(Noise()), ll, 0.0, FX.PHI_LUT_STEP_LOG2, CONE_TABLE,
                    loadable=True)
        ll_c = g.sub(g.sub(m["log_norm"], g.cast(half_sq, ll), ll), lut, ll, "ll_contact")
        floor = g.const(FX.LL_FLOOR, ll)
        far = _any(g, fars + [g.lt(ll_c, floor)])
        if general:
            unsup = g.and_(is_gen, gi["unsup"])
            far = g.or_(far, unsup)
        ll_c = g.mux(far, floor, ll_c)

    ll_out = g.mux(is_none, m["ll_none"], ll_c, "ll")
    g.output("ll", ll_out, on_overflow=FX.LL_FLOOR)
    g.output("r", g.mux(is_none, g.zero(pos), r))
    flags = [(FX.FLAG_DEGENERATE, g.and_(is_contact, degenerate)),
             (FX.FLAG_FAR, g.and_(is_contact, far))]
    if general:
        flags.append((FX.FLAG_UNSUPPORTED, unsup))
    for bit, node in flags:
        g.output(f"flag_{bit}", node)
    return g


def _any(g, xs):
    return reduce(g.or_, xs)


def _all(g, xs):
    return reduce(g.and_, xs)


def _clamp(g, x, bound, fmt, name):
    """x clamped to +-bound by a compare and select (not a saturation: whether it was
    clamped is the FAR flag's), then cast to fmt."""
    top, bot = g.const(bound, x.fmt), g.const(-bound, x.fmt)
    hi, lo = g.lt(top, x), g.lt(x, bot)
    x = g.mux(hi, top, g.mux(lo, bot, x))
    return g.cast(x, fmt, name), g.or_(hi, lo)


def _zscore(g, x, meas, scale, name):
    """x / sigma clamped to +-Z_CLAMP (and whether it was clamped): with 1/sigma =
    m 2**(k + e0) (NOISE_SCALES), y = x 2**(k + e0) clamped (|y| > Z_CLAMP means
    |z| > Z_CLAMP, as m >= 1), then y m."""
    y, far_y = _clamp(g, g.shl(x, meas[f"k_{scale}"], FX.NOISE_SCALES[scale][1]), FX.Z_CLAMP,
                      F["zscore_y"], f"y_{name}")
    z = g.mul(y, meas[f"m_{scale}"], F["zscore_wide"], f"z_{name}")
    z, far_z = _clamp(g, z, FX.Z_CLAMP, F["zscore"], f"zc_{name}")
    return z, g.or_(far_y, far_z)


def _general(g, gi, q, steps, is_gen):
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
            coef, go = _bisect_step(g, coef, outside, k)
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
    return [g.scale(by[wt](x), rescale, _step_fmt(0), f"b{m}") for m, (wt, x) in enumerate(zip(BERNSTEIN_WEIGHTS, cn))]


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
    small = _all(g, [g.and_(g.lt(x, hi), g.not_(g.lt(x, lo))) for x in xs])
    with g.guard(small):  # where they are small, the doubling fits: no clamp
        up = [g.scale(x, shift, fmt, fits=True) for x in xs]
    return [g.mux(small, u, x) for u, x in zip(up, xs)]


def _step_fmt(k):
    """The Bernstein coefficients' format after step k: the block-scaled values keep
    BERN_INT integer bits; the word narrows by BERN_SHRINK bits a step down to BERN_MIN
    (the bracket's relative precision needs fewer bits as it closes)."""
    width = max(FX.BERN_MIN, FX.BERN_WORD - FX.BERN_SHRINK * k)
    return Fmt(width, width - 1 - FX.BERN_INT)


def _bisect_step(g, b, outside, k):
    """Step k of the bisection on P's Bernstein coefficients b (``_step_fmt(k - 1)``):
    de Casteljau at 1/2 (exact averages, no multiplier), the sign of P at the midpoint,
    the half that holds the sign change rounded to ``_step_fmt(k)`` and doubled (at most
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
    nf = _step_fmt(k)
    half = []
    for j in range(7):  # chosen at the deeper level's format (exact), then rounded once
        m = max(j, 6 - j)
        right, left = (g.wire(x, levels[m][0].fmt) for x in (levels[6 - j][j], levels[j][0]))
        half.append(g.cast(g.mux(go, right, left), nf))
    top = 2.0**FX.BERN_INT
    for _ in range(2):
        half = _scale_if_small(g, half, 1, top, nf)
    return half, go


# -- the host's side ------------------------------------------------------------
class DatapathInputError(ValueError):
    """Input the datapath cannot take (names the argument and what is wrong)."""


def _check(name, x, shape, dtype_kind="f"):
    x = np.asarray(x)
    if dtype_kind == "f" and not (np.issubdtype(x.dtype, np.floating) or np.issubdtype(x.dtype, np.integer)):
        raise DatapathInputError(f"{name} must be numeric, not dtype {x.dtype}")
    if dtype_kind == "i" and not np.issubdtype(x.dtype, np.integer):
        raise DatapathInputError(f"{name} must be an integer array, not dtype {x.dtype}")
    if x.shape != shape:
        raise DatapathInputError(f"{name} must have shape {shape}, not {x.shape}")
    if dtype_kind == "f" and not np.all(np.isfinite(x)):
        raise DatapathInputError(f"{name} has non-finite values")
    return x


def _q(fmt_name, x, name):
    """Quantise host floats to a format; an out-of-range value is bad input."""
    try:
        return F[fmt_name].quantise(x, name)
    except ValueError as e:
        raise DatapathInputError(str(e)) from None


def invariant_axes(kind, l):
    """(N, 3) bool: the object-frame axes along which each surface is invariant (a
    plane's e_x and e_y, a cylinder's axis: l_i = 0), so p_e may slide along them."""
    ax = np.asarray(l) == 0
    ax[np.asarray(kind) == PLANE, 2] = False
    ax[np.asarray(kind) < 0] = False
    return ax


ANCHOR_GRID = 0.125  # m: the backends anchor at p_m rounded to this grid, so a board's
# stored particles change only when the tool crosses a cell (and X - p_e stays within
# LOCAL_MAX for probes up to LOCAL_MAX - sqrt(3) ANCHOR_GRID / 2 = 0.39 m long)


def anchor_point(p_m):
    """The re-anchoring point of a measurement at p_m (``ANCHOR_GRID``)."""
    return np.round(np.asarray(p_m, dtype=float) / ANCHOR_GRID) * ANCHOR_GRID


def reanchor(kind, R_e, p_e, l, anchor):
    """p_e slid along each surface's invariant axes to the point nearest ``anchor``
    (``anchor_point`` of the measurement's p_m): the same surface, and X - p_e stays
    within the datapath's local range (formats.LOCAL_MAX) wherever the probe touches a
    plane or a cylinder."""
    ax = invariant_axes(kind, l)
    off = np.einsum("nji,nj->ni", R_e, np.asarray(anchor, dtype=float) - p_e) * ax  # R_e^T (a - p_e)
    return p_e + np.einsum("nij,nj->ni", R_e, off)


def _pe_registers(kind, R_e, p_e, l, anchor):
    """The pe0..pe2 registers (validated inputs), re-anchored when ``anchor`` is given:
    the only particle registers that depend on the measurement."""
    if anchor is not None:
        p_e = reanchor(kind, R_e, p_e, l, _check("anchor", anchor, (3,)))
    none = kind < 0
    return {f"pe{i}": _q("pos", np.where(none, 0.0, p_e[:, i]), f"p_e[:, {i}]") for i in range(3)}


def prepare(kind, R_e, p_e, l, delta, c, meas, const, general=True):
    """(particle, measurement) registers of one measurement, p_e anchored at it: what
    every backend evaluates (``FixedModel``, the board's driver)."""
    return (prepare_particles(kind, R_e, p_e, l, delta, c, general, anchor=anchor_point(meas.p_m)),
            prepare_measurement(meas, const))


def prepare_particles(kind, R_e, p_e, l, delta, c, general=True, anchor=None):
    """Particle registers (dict of int64 arrays) from the golden filter's per-particle
    geometry. ``kind`` (N,) int codes (-1: no contact). ``anchor`` (3,), near the
    measurement's p_m (``anchor_point``): p_e is re-anchored to it (``reanchor``);
    without one, every contact must lie within LOCAL_MAX of p_e per axis (else the
    particle is FAR)."""
    kind = _check("kind", kind, np.shape(kind), "i")
    if kind.ndim != 1:
        raise DatapathInputError(f"kind must be 1-D, not shape {kind.shape}")
    n = kind.shape[0]
    R_e = _check("R_e", R_e, (n, 3, 3))
    p_e = _check("p_e", p_e, (n, 3))
    l = _check("l", l, (n, 3))
    delta = _check("delta", delta, (n,))
    c = _check("c", c, (n,))
    valid = (kind == -1) | ((kind >= 0) & (kind <= max(GENERAL_CODES)))
    if not valid.all():
        i = int(np.flatnonzero(~valid)[0])
        raise DatapathInputError(f"kind[{i}] = {int(kind[i])} is not a kind code")
    gen_rows = np.isin(kind, GENERAL_CODES)
    if not general and gen_rows.any():
        i = int(np.flatnonzero(gen_rows)[0])
        raise DatapathInputError(f"kind[{i}] = {int(kind[i])} is a general quadric, which this "
                                 f"datapath (general=False) does not support")
    none = kind < 0
    regs = {"kind": np.where(none, KIND_NONE, kind).astype(np.int64)}
    if general:
        for i in range(3):
            for j in range(3):
                regs[f"R{i}{j}"] = _q("rot", np.where(none, 0.0, R_e[:, i, j]), f"R_e[:, {i}, {j}]")
    else:  # the axis a: a cylinder's R_e e_y, else R_e e_z (the graph's a = mux)
        ax = np.where((kind == CYLINDER)[:, None], R_e[:, :, 1], R_e[:, :, 2])
        for i in range(3):
            regs[f"ax{i}"] = _q("rot", np.where(none, 0.0, ax[:, i]), f"R_e[:, {i}, axis]")
    regs.update(_pe_registers(kind, R_e, p_e, l, anchor))
    regs["c"] = _q("local", np.where(none, 0.0, c), "c")
    round_ = (kind == SPHERE) | (kind == CYLINDER)
    rad = np.where(round_, 1.0 / np.sqrt(np.where(round_, l[:, 0], 1.0)), 0.0)
    regs["rad"] = _q("local", rad, "radius")
    if general:
        regs.update(_prepare_general(l, delta, gen_rows))
    return regs


def _prepare_general(l, delta, rows):
    n = l.shape[0]
    lg = np.where(rows[:, None], l, 0.0)
    lmax = np.max(np.abs(lg), axis=1)
    lmax = np.where(rows & (lmax > 0), lmax, 1.0)
    S = 1.0 / np.sqrt(lmax)  # the smallest semi-axis
    lp = lg / lmax[:, None]  # |l'| <= 1, one of them +-1
    nz = lp != 0
    smax = np.max(np.where(nz, 1.0 / np.sqrt(np.where(nz, np.abs(lp), 1.0)), 1.0), axis=1) * S
    unsup = rows & ((S < FX.MIN_SCALE) | (smax / S > FX.ASPECT_MAX * (1 + 1e-9)))
    regs = {"invS": F["inv_scale"].quantise(np.where(unsup | ~rows, 0.0, 1.0 / S)),
            "S": F["pos"].quantise(np.where(unsup | ~rows, 0.0, S)),
            "cone": (rows & (delta == 0)).astype(np.int64), "unsup": unsup.astype(np.int64)}
    lq = F["shape"].quantise(np.where(unsup[:, None], 0.0, lp))
    for i in range(3):
        regs[f"l{i}"] = lq[:, i]
    lpq = F["shape"].real(lq)
    for side, sign in (("out", -1.0), ("in", 1.0)):
        # poles: 1 + 2 mu sigma l'_j = 0 on this side, at u = 1 / (1 + 2 |l'_j|)
        cand = np.where(sign * lpq > 0, np.abs(lpq), 0.0)
        k = np.argmax(cand, axis=1)
        best = cand[np.arange(n), k]
        has = best > 0
        uhi = np.where(has, 1.0 / (1.0 + 2.0 * np.where(has, best, 1.0)), 1.0 - 2.0**-F["u"].frac)
        regs[f"uhi_{side}"] = F["u"].quantise(np.where(rows, uhi, 0.0))
        regs[f"pk_{side}"] = np.where(has & rows, k, 3).astype(np.int64)
        rl = np.where(has & rows, 1.0 / np.where(has, lpq[np.arange(n), k], 1.0), 0.0)
        regs[f"rl_{side}"] = F["recip_shape"].quantise(rl)
    return regs


def prepare_measurement(meas, const: Constants):
    """Measurement registers (dict of Python ints) from a golden ``Measurement``."""
    regs = {}
    z = meas.R_m[:, 2]
    Fw, Mw = np.asarray(meas.force, dtype=float), np.asarray(meas.torque, dtype=float)
    for name, x in (("p_m", meas.p_m), ("force", Fw), ("torque", Mw)):
        _check(name, x, (3,))
    lim = F["force"].hi * 2.0**-F["force"].frac
    Fw = np.clip(Fw, -lim, lim)  # a sensor beyond +-128 N saturates (its own flag is the host's)
    u = np.cross(z, Fw)
    for i in range(3):
        regs[f"pm{i}"] = int(_q("pos", meas.p_m[i], f"p_m[{i}]"))
        regs[f"z{i}"] = int(_q("rot", z[i], f"z[{i}]"))
        regs[f"f{i}"] = int(_q("force", Fw[i], f"force[{i}]"))
        regs[f"m{i}"] = int(_q("moment", np.clip(Mw[i], -lim, lim), f"torque[{i}]"))
        regs[f"u{i}"] = int(_q("force", np.clip(u[i], -lim, lim), f"u[{i}]"))
    fq = F["force"].real([regs[f"f{i}"] for i in range(3)])
    regs["ff"] = int(_q("force2", float(fq @ fq), "|f|^2"))
    ll_none = max(log_lik_none(meas, const), FX.LL_FLOOR)
    regs["ll_none"] = int(_q("ll", ll_none, "no-contact log-likelihood"))
    regs["log_norm"] = int(_q("ll", const.log_norm_contact + const.log_p_phi, "log_norm"))
    inv = inv_sigmas(const)
    for s, (sigma, e0) in FX.NOISE_SCALES.items():
        mant, k = _mantissa_exponent(inv[f"inv_{s}"], e0)
        regs[f"m_{s}"], regs[f"k_{s}"] = int(_q_noise(f"m_{s}", mant)), int(_q_noise(f"k_{s}", k))
    regs["corr_c"] = int(_q_noise("corr_c", inv["corr_c"]))
    regs["fmax"] = int(_q("force", const.f_max, "F_max"))
    regs["mu"] = int(_q("coef", const.mu, "friction"))
    return regs


def _q_noise(name, v):
    try:
        return FX.NOISE_FORMATS[name].quantise(v, name)
    except ValueError as e:
        raise DatapathInputError(f"{e} (a noise constant: formats.NOISE_RANGES)") from None


def _mantissa_exponent(v, e0):
    """(m, k): v = m 2**(k + e0), m in [1, 2) on NOISE_FORMATS' mantissa grid."""
    frac = FX.NOISE_FORMATS["m_sd"].frac
    e = math.floor(math.log2(v))
    mi = round(v * 2.0**(frac - e))
    if mi >= 2 << frac:  # rounded up to 2: the next exponent
        e, mi = e + 1, 1 << frac
    return mi * 2.0**-frac, e - e0


def inv_sigmas(const):
    """The noise constants the datapath scales its residues by: 1/sigma, and sqrt(2) s_n/s_M
    for the tip moment's correction (golden.model.likelihood)."""
    return {"inv_sd": math.sqrt(const.k_d), "inv_sm": math.sqrt(const.k_m),
            "inv_sf": math.sqrt(const.k_f), "inv_sphi": 1.0 / const.s_phi,
            "corr_c": math.sqrt(2.0 * const.k_c)}


def flags_of(outputs, overflow):
    """The flag word of each evaluation from the graph's flag outputs."""
    flags = np.where(overflow, FX.FLAG_OVERFLOW, 0).astype(np.uint8)
    for name, v in outputs.items():
        if name.startswith("flag_"):
            flags |= np.where(v != 0, int(name[5:]), 0).astype(np.uint8)
    return flags


@dataclass
class FixedModel:
    """The bit-accurate model as a likelihood backend of the golden filter: the same
    call as ``golden.model.likelihood.log_lik`` (floats in, floats and flags out)."""
    noise: Noise = Noise()
    steps: int = FX.BISECTION_STEPS
    general: bool = True
    name = "fixed"

    def __post_init__(self):
        self.graph = build_lane(self.steps, self.general)
        self.tables = {CONE_TABLE: cone_table(self.noise)}  # (checks the noise model)

    def evaluate_regs(self, particle, meas_regs):
        """Integer registers in, integer outputs (ll, r) and flags out."""
        out, ovf = evaluate(self.graph, particle, meas_regs, tables=self.tables)
        return out["ll"], out["r"], flags_of(out, ovf)

    def log_lik(self, kind, R_e, p_e, l, delta, c, meas, const):
        """``golden.model.likelihood.log_lik`` through the datapath: (log L, flags)."""
        ll, _, flags = self.evaluate_regs(*prepare(kind, R_e, p_e, l, delta, c, meas, const,
                                                   self.general))
        return F["ll"].real(ll), flags

    def log_lik_sum(self, kind, R_e, p_e, l, delta, c, batch, const):
        """``golden.model.likelihood.log_lik_sum`` (the resample-move's batch) with this model's
        numbers. Always the NumPy model: in the ``rtl`` backend too, the move's history
        re-evaluations are the host's (bit-equal to the datapath, by test), so the
        simulated RTL computes every measurement update and the run fits its time."""
        n, H = kind.shape[0], batch.weight.shape[0]
        regs = prepare_particles(kind, R_e, p_e, l, delta, c, self.general)
        metas = [prepare_measurement(Measurement(batch.R_m[h], batch.p_m[h], batch.force[h],
                                                 batch.torque[h]), const) for h in range(H)]
        # one evaluation over the n x H (particle, measurement) pairs; only p_e depends
        # on the measurement (its anchor), once per anchor cell
        pes = {}
        for h in range(H):
            a = anchor_point(batch.p_m[h])
            if tuple(a) not in pes:
                pes[tuple(a)] = _pe_registers(kind, R_e, np.asarray(p_e, dtype=float), l, a)
        per_h = [pes[tuple(anchor_point(batch.p_m[h]))] for h in range(H)]
        tiled = {k: (np.concatenate([pe[k] for pe in per_h]) if k in per_h[0] else np.tile(v, H))
                 for k, v in regs.items()}
        meas = {k: np.repeat(np.array([m[k] for m in metas], dtype=np.int64), n) for k in metas[0]}
        out, _ = evaluate(self.graph, tiled, meas, tables=self.tables)
        return F["ll"].real(out["ll"]).reshape(H, n).T @ batch.weight
