"""The likelihood datapath of one lane, described once as a dataflow graph (``build_lane``).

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
     + delta prod_j T_j^2 with T_j = 1 + u (2 sigma l'_j - 1) (the paper's degree-6
     polynomial times (1-u)^6 > 0, lam = sigma S^2 u / (1-u), l_max = 1 / S^2), a fixed number
     of steps, P in Bernstein form on the bracket (``bisection._bernstein``) and each
     step de Casteljau at 1/2 (``bisection.bisect_step``: additions only), then a chord step on the
     last bracket (``bisection._chord``: regula falsi); p'_i = q'_i (1-u) / T_i,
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
from functools import lru_cache

import numpy as np

from ..model.kinds import KINDS, PLANE
from ..model.prior import Noise
from . import formats as FX
from .bisection import closest_point_general
from .dataflow import Graph
from .formats import FORMATS as F

KIND_NONE = 15  # the datapath's code for "no contact"
SPHERE, CYLINDER = KINDS["sphere"].code, KINDS["cylinder"].code
GENERAL_CODES = tuple(k.code for k in KINDS.values() if k.code > CYLINDER)


def general_objects(prior):
    """The objects of ``prior`` only the bisection lane carries (the general quadrics:
    the closed forms are plane, sphere and cylinder)."""
    return [o for o in prior.objects if KINDS[o.kind].code in GENERAL_CODES]


_SHARED_INPUTS = ["pe0", "pe1", "pe2", "c", "rad"]
PARTICLE_INPUTS = ["kind"] + [f"R{i}{j}" for i in range(3) for j in range(3)] + _SHARED_INPUTS
FAST_PARTICLE_INPUTS = ["kind", "ax0", "ax1", "ax2"] + _SHARED_INPUTS  # (general=False)
GENERAL_INPUTS = (["invS", "S", "l0", "l1", "l2", "cone", "unsup"]
                  + [f"{n}_{s}" for s in ("out", "in") for n in ("uhi", "pk", "rl")])


CONE_TABLE = "cone_norm"  # the loadable table's name


def cone_table_reals(noise):
    """log pi((mu phi)^2 + sqrt(2 pi) mu phi s_F + 2 s_F^2) at phi = i * step."""
    phi = np.arange(FX.PHI_LUT_SIZE) * 2.0**FX.PHI_LUT_STEP_LOG2
    cone = noise.friction * phi
    s = noise.force
    return np.log(math.pi * (cone * cone + math.sqrt(2 * math.pi) * cone * s + 2 * s * s))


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
            gen = closest_point_general(g, gi, q, steps, is_gen)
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
        lut = g.lut(phi, cone_table_reals(Noise()), ll, 0.0, FX.PHI_LUT_STEP_LOG2, CONE_TABLE,
                    loadable=True)
        ll_c = g.sub(g.sub(m["log_norm"], g.cast(half_sq, ll), ll), lut, ll, "ll_contact")
        floor = g.const(FX.LL_FLOOR, ll)
        far = g.any_(fars + [g.lt(ll_c, floor)])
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
