"""The host's side of the datapath: the particle and measurement registers the lane
takes (``prepare_particles``, ``prepare_measurement``), the surfaces' re-anchoring, the
noise model's constants and table, and the flags read back.

Once per particle, when its parameters change: R_e (the closed forms only its axis
column), p_e, the probe length c, the kind, a sphere's or cylinder's radius, and for a
general quadric its shape normalised by the smallest semi-axis S (1/S, S, l' = l S^2,
whether delta = 0) and, for each side of the surface, the bisection's bracket end (the
nearest pole) and that pole's axis. Once per measurement: p_m, the probe axis
z = R_m[:, 2], the world wrench f, m, u = z x f, |f|^2, the no-contact
log-likelihood and the noise constants, so the noise model is run-time data, as is
the cone normaliser's table; ``check_noise`` names a sigma outside the formats' ranges.
"""
import math

import numpy as np

from ..model.kinds import PLANE
from ..model.likelihood import Constants, log_lik_none
from . import formats as FX
from .formats import FORMATS as F
from .lane import CONE_TABLE, CYLINDER, GENERAL_CODES, KIND_NONE, SPHERE, cone_table_reals

__all__ = ["CONE_TABLE", "DatapathInputError", "check_noise", "cone_table", "invariant_axes", "ANCHOR_GRID",
           "anchor_point", "reanchor", "prepare", "prepare_particles", "prepare_measurement", "inv_sigmas",
           "flags_of", "pe_registers"]


class DatapathInputError(ValueError):
    """Input the datapath cannot take (names the argument and what is wrong)."""


def cone_table(noise):
    """The cone normaliser's table for ``noise`` (int64, ll's format): the contents of the
    loadable lut ``CONE_TABLE`` (``evaluate``'s tables, the board's SET_TABLE)."""
    check_noise(noise)
    return F["ll"].quantise(cone_table_reals(noise), "cone table")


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


def pe_registers(kind, R_e, p_e, l, anchor):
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
    regs.update(pe_registers(kind, R_e, p_e, l, anchor))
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
