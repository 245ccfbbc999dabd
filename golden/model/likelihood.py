"""Measurement likelihoods of the contact hypotheses and of no contact (eqs. 4-6, 20-22).

Every term is a normalised log density over the same measurement (the distance r_t and
the 6-vector wrench), so a contact hypothesis and no contact compare on equal terms:

- contact with object j:  log N(r_t; 0, s_d^2) + log p(w | n, phi).
  The wrench is taken about the contact point, where eq. 20 puts W = [n; 0]: phi = n.f
  is eq. 6's weighted pseudo-inverse, and w splits into the normal force phi, the
  tangential force f_t = f - phi n and the moment about the tip m - a x f (a = c R_m e_z,
  the lever from the tool origin to the tip). Each gets a normalised density:
  - phi: uniform on [0, F_max], Gaussian tails of width ``pull_force`` (the soft
    unilateral constraint): a pull is no contact, a vanishing force earns no bonus;
  - f_t: a soft Coulomb cone, uniform inside |f_t| <= mu phi, Gaussian of width s_F
    outside (mu = 0 gives a frictionless residue, N(0, s_F^2) in 2-D, about the tip);
  - m - a x f: N(0, s_M^2) in 3-D, with the force noise's share taken out. The tip
    moment t = m - c (z x f) holds the measured force as if it were exact: with f = f0 +
    n_f, t = n_m - c (z x n_f), whose covariance is s_M^2 I + c^2 s_n^2 (I - z z^T)
    (s_n the force sensor's own sigma, ``unloaded_force``). Weighting by it is not enough:
    as a proper density (its log-determinant included) it has the least-squares fit's
    errors-in-variables bias (c short by s_n^2 / |z x f0|^2 per unit, about 3% at 10 N
    and 10 degrees of tilt), and without the determinant (Deming) it is unbiased only if
    s_M is the sensor's own sigma, not a model sigma. So the residue is Nakamura's
    corrected score, |t|^2 / s_M^2 - 2 c^2 s_n^2 / s_M^2: its expectation over the
    noise is the noise-free residue's, and its optimum in c is unbiased for any s_M.
  So e^T K e of the paper becomes (|f_t| - mu phi)_+^2 / s_F^2 + (|m - a x f|^2 - 2 c^2
  s_n^2) / s_M^2.
  Both departures from a frictionless residue about the tool origin remove biases that
  sliding friction causes on the built-in demonstration: about the tool origin, the
  friction's moment c |f_t| pulls the probe length c short (about 3 mm); and a residue
  that wants f along n tilts the estimated normals into the friction (sphere radius 3-4
  mm short, probe length 5 mm long).
  Below about 1.7 N (default sigmas, a perfect contact geometry) no contact wins: a
  contact pays the wide residue's normaliser and p(phi) = 1/F_max, where no contact
  pays only the sharp sensor's one.
- no contact (eq. 21): w ~ N(0, K_0^-1) with the unloaded sensor's sigmas, and r_t
  uniform over ``free_distance``.
"""
import math
import os
from dataclasses import dataclass, replace

import numpy as np
from numba import njit, prange

from .contact import quadric_closest
from .frames import quat_to_R
from .kinds import KINDS, PLANE
from .prior import Noise

# The kernels run on every core (prange); their OpenMP threads sleep between calls
# rather than spin, which would take the core the filter's Python needs next (read when
# the first parallel kernel starts the threads).
os.environ.setdefault("OMP_WAIT_POLICY", "passive")

LOG_2PI = math.log(2.0 * math.pi)
SQRT_2PI = math.sqrt(2.0 * math.pi)
FLAG_DEGENERATE = 1  # undefined normal (cone apex) or a non-finite value
SPHERE, CYLINDER = KINDS["sphere"].code, KINDS["cylinder"].code


@dataclass(frozen=True)
class Measurement:
    """One sample, prepared once per step: the tool pose (R_m, p_m) and the wrench in
    the world about the tool origin, w = [R_m f; R_m m]."""
    R_m: np.ndarray
    p_m: np.ndarray
    force: np.ndarray
    torque: np.ndarray

    @classmethod
    def from_sample(cls, p, q, wrench):
        R = quat_to_R(np.asarray(q, dtype=float))
        wrench = np.asarray(wrench, dtype=float)
        return cls(R, np.asarray(p, dtype=float), R @ wrench[:3], R @ wrench[3:])


@dataclass(frozen=True)
class Constants:
    """The noise model as the kernel uses it (inverse variances and normalisers)."""
    k_f: float
    k_m: float
    k_d: float
    k0_f: float
    k0_m: float
    s_phi: float
    f_max: float
    log_norm_contact: float
    log_norm_none: float
    log_p_phi: float
    mu: float
    s_f: float
    k_c: float  # k_m s_n^2, s_n the force sensor's own sigma: the tip moment's correction
    # no contact's sensor noise: (log weight, scale of the unloaded sigmas) of a mixture, for a
    # sensor noisier than the prior says until its noise is measured (golden/model/noise.py)
    none_mix: tuple = ((0.0, 1.0),)

    @property
    def log_ideal_contact(self):
        """log density of an ideal contact measurement (r_t = 0, phi in range, f = phi n,
        m = a x f): the scale of the reset threshold T2."""
        return self.log_norm_contact + self.log_p_phi - math.log(2 * math.pi * self.s_f**2)

    @classmethod
    def from_noise(cls, noise: Noise, none_mix=((0.0, 1.0),)):
        sf, sm, sd = noise.force, noise.torque, noise.distance
        s0f, s0m = noise.unloaded_force, noise.unloaded_torque
        # Normalisers: 3-D tip moment and 1-D distance Gaussians (contact; phi's and
        # the cone's are per particle); 6-D unloaded Gaussian and uniform distance
        # (no contact).
        log_norm_contact = -1.5 * (LOG_2PI + 2 * math.log(sm)) - 0.5 * LOG_2PI - math.log(sd)
        log_norm_none = -0.5 * (6 * LOG_2PI + 6 * math.log(s0f) + 6 * math.log(s0m)) \
            - math.log(noise.free_distance)
        width = noise.max_force + noise.pull_force * math.sqrt(2.0 * math.pi)  # uniform + tails
        return cls(1 / sf**2, 1 / sm**2, 1 / sd**2, 1 / s0f**2, 1 / s0m**2, noise.pull_force,
                   noise.max_force, log_norm_contact, log_norm_none, -math.log(width),
                   noise.friction, sf, s0f**2 / sm**2, tuple(none_mix))

    @property
    def contact_sigmas(self):
        """(s_F, s_M): the contact's tangential-force and tip-moment sigmas."""
        return self.s_f, 1.0 / math.sqrt(self.k_m)

    def with_contact_sigmas(self, force, torque):
        """These constants with the contact's s_F and s_M replaced (their normalisers
        and the tip moment's correction with them): the refinement's noise measured
        from its residues."""
        s_m = self.contact_sigmas[1]
        return replace(self, k_f=1 / force**2, s_f=force, k_m=1 / torque**2, k_c=self.k_c * (s_m / torque) ** 2,
                       log_norm_contact=self.log_norm_contact - 3.0 * math.log(torque / s_m))

    def as_array(self):
        return np.array([self.k_f, self.k_m, self.k_d, self.s_phi, self.f_max,
                         self.log_norm_contact, self.log_p_phi, self.mu, self.s_f, self.k_c])


def log_lik_none(meas: Measurement, const: Constants):
    """Eq. 21: the wrench is the unloaded sensor's noise (one value for every particle);
    its sigmas scaled by the mixture ``none_mix`` (a noisier sensor than the prior's
    until its noise is measured)."""
    wk0w = const.k0_f * meas.force @ meas.force + const.k0_m * meas.torque @ meas.torque
    terms = [lw - 0.5 * wk0w / (g * g) - 6.0 * math.log(g) for lw, g in const.none_mix]
    top = max(terms)
    return top + math.log(sum(math.exp(x - top) for x in terms)) + const.log_norm_none


@njit(cache=True)
def _closest(kind, q0, q1, q2, l0, l1, l2, delta):
    """Closest point and signed distance: closed forms for the sphere and the circular
    cylinder (the quadric solver's special cases, checked against it), else the solver."""
    if kind == SPHERE:
        rho = math.sqrt(q0 * q0 + q1 * q1 + q2 * q2)
        rad = 1.0 / math.sqrt(l0)
        if rho == 0.0:
            return 0.0, 0.0, rad, -rad
        k = rad / rho
        return q0 * k, q1 * k, q2 * k, rho - rad
    if kind == CYLINDER:
        rho = math.sqrt(q0 * q0 + q2 * q2)
        rad = 1.0 / math.sqrt(l0)
        if rho == 0.0:
            return 0.0, q1, rad, -rad
        k = rad / rho
        return q0 * k, q1, q2 * k, rho - rad
    return quadric_closest(q0, q1, q2, l0, l1, l2, delta)


@njit(cache=True)
def _contact_geometry(kind, R, pe, l, delta, c, R_m, p_m):
    """Signed distance r and the world normal (n0, n1, n2) (unnormalised, |n| = nn) of
    the contact point X = p_m + c R_m e_z."""
    z0, z1, z2 = R_m[0, 2], R_m[1, 2], R_m[2, 2]
    # 1-2: X = p_m + c R_m[:, 2];  q = R_e^T (X - p_e)
    d0 = p_m[0] + c * z0 - pe[0]
    d1 = p_m[1] + c * z1 - pe[1]
    d2 = p_m[2] + c * z2 - pe[2]
    q0 = R[0, 0] * d0 + R[1, 0] * d1 + R[2, 0] * d2
    q1 = R[0, 1] * d0 + R[1, 1] * d1 + R[2, 1] * d2
    q2 = R[0, 2] * d0 + R[1, 2] * d1 + R[2, 2] * d2
    if kind == PLANE:  # step 6: r_t = q_3, n_e = e_z
        r = q2
        ne0, ne1, ne2 = 0.0, 0.0, 1.0
    else:  # steps 4-5; n_e = Lambda p_cl
        p0, p1, p2, r = _closest(kind, q0, q1, q2, l[0], l[1], l[2], delta)
        ne0, ne1, ne2 = l[0] * p0, l[1] * p1, l[2] * p2
    n0 = R[0, 0] * ne0 + R[0, 1] * ne1 + R[0, 2] * ne2
    n1 = R[1, 0] * ne0 + R[1, 1] * ne1 + R[1, 2] * ne2
    n2 = R[2, 0] * ne0 + R[2, 1] * ne1 + R[2, 2] * ne2
    return r, n0, n1, n2, math.sqrt(n0 * n0 + n1 * n1 + n2 * n2)


@njit(cache=True)
def _tip_moment_score(c, R_m, F, M, k_m, k_c):
    """The tip moment's corrected score |m - c (z x f)|^2 / s_M^2 - 2 c^2 s_n^2 / s_M^2."""
    z0, z1, z2 = R_m[0, 2], R_m[1, 2], R_m[2, 2]
    u0 = z1 * F[2] - z2 * F[1]
    u1 = z2 * F[0] - z0 * F[2]
    u2 = z0 * F[1] - z1 * F[0]
    t0, t1, t2 = M[0] - c * u0, M[1] - c * u1, M[2] - c * u2
    return k_m * (t0 * t0 + t1 * t1 + t2 * t2) - 2.0 * k_c * c * c


@njit(cache=True)
def _phi_log_prior(phi, s_phi, f_max, log_p_phi):
    """log p(phi): uniform on [0, F_max] with Gaussian tails of width s_phi."""
    if phi < 0.0:
        return log_p_phi - 0.5 * (phi / s_phi) ** 2
    if phi > f_max:
        return log_p_phi - 0.5 * ((phi - f_max) / s_phi) ** 2
    return log_p_phi


@njit(cache=True)
def _particle_log_lik(kind, R, pe, l, delta, c, R_m, p_m, F, M, k):
    """One particle, one measurement: contact point, object frame, closest point,
    residue, log L (and a flag)."""
    k_f, k_m, k_d, s_phi, f_max, log_norm, log_p_phi = k[0], k[1], k[2], k[3], k[4], k[5], k[6]
    mu, s_f, k_c = k[7], k[8], k[9]
    r, n0, n1, n2, nn = _contact_geometry(kind, R, pe, l, delta, c, R_m, p_m)
    # The wrench about the contact point: [f; m - a x f], a = c R_m[:, 2] (eq. 20's {c}).
    # Its tip moment is the same for every normal: |m - c (z x f)|^2, u = z x f, less
    # the force noise's expected share 2 c^2 s_n^2 (the corrected score, module doc).
    eke_m = _tip_moment_score(c, R_m, F, M, k_m, k_c)
    ff = F[0] * F[0] + F[1] * F[1] + F[2] * F[2]
    flag = 0
    if nn > 0.0 and math.isfinite(nn):
        phi = (n0 * F[0] + n1 * F[1] + n2 * F[2]) / nn  # eq. 6 about the contact point
        ft = math.sqrt(max(0.0, ff - phi * phi))
    else:  # undefined normal (cone apex): nothing of the force is explained
        flag = FLAG_DEGENERATE
        phi = 0.0
        ft = math.sqrt(ff)
    lp = _phi_log_prior(phi, s_phi, f_max, log_p_phi)
    # The soft friction cone and its normaliser over the tangential plane.
    cone = mu * max(phi, 0.0)
    out = max(0.0, ft - cone)
    lp -= 0.5 * k_f * out * out + math.log(math.pi * (cone * cone + SQRT_2PI * cone * s_f + 2.0 * s_f * s_f))
    ll = log_norm - 0.5 * (k_d * r * r + eke_m) + lp
    if not math.isfinite(ll):
        return -math.inf, FLAG_DEGENERATE
    return ll, flag


@njit(cache=True, parallel=True)
def _log_lik(kind, R_e, p_e, l, delta, c, R_m, p_m, F, M, k, ll_none, out, flags):
    """Every particle against one measurement; kind < 0 (no contact) gets ``ll_none``.
    The particles are independent: on every core (``prange``), bit for bit the same."""
    for i in prange(kind.shape[0]):
        if kind[i] < 0:
            out[i] = ll_none
            flags[i] = 0
        else:
            out[i], flags[i] = _particle_log_lik(kind[i], R_e[i], p_e[i], l[i], delta[i], c[i],
                                                 R_m, p_m, F, M, k)


CHUNK = 256  # particles a thread takes at a time in _log_lik_sum


@njit(cache=True, parallel=True)
def _log_lik_sum(kind, R_e, p_e, l, delta, c, R_m, p_m, F, M, weight, k, ll_none, mu, out):
    """Every particle against a batch of H measurements: sum_h weight_h log L_h; ``mu``
    (N,) each particle's friction coefficient (k[7] replaced), or empty: k's. In chunks
    of particles on every core, each with its own copy of k."""
    H, n = R_m.shape[0], kind.shape[0]
    chunks = (n + CHUNK - 1) // CHUNK
    for b in prange(chunks):
        kk = k.copy()
        for i in range(b * CHUNK, min(n, (b + 1) * CHUNK)):
            if mu.shape[0]:
                kk[7] = mu[i]
            s = 0.0
            for h in range(H):
                if kind[i] < 0:
                    s += weight[h] * ll_none[h]
                else:
                    ll, _ = _particle_log_lik(kind[i], R_e[i], p_e[i], l[i], delta[i], c[i],
                                              R_m[h], p_m[h], F[h], M[h], kk)
                    s += weight[h] * ll
            out[i] = s



V_SAT = 1e-3  # m/s: the sliding direction's smooth saturation at tiny speeds
MU_SPREAD = 0.5  # the friction's variation along a stroke, relative to the object's mu
STATIC = 1.5  # a stuck tip's friction: up to about this many times the sliding one, any direction


@njit(cache=True)
def _sliding_log_lik(kind, R, pe, l, delta, c, R_m, p_m, F, M, vp, vz, k, mu):
    """log L with sliding friction (the batch refinement's): f_t ~ N(-mu phi w, S), w =
    v_t / sqrt(|v_t|^2 + V_SAT^2), v_t the tip velocity's tangential part (v = dp_m/dt
    + c dz/dt): Coulomb against the sliding, mu the object's. The friction of a real
    surface varies along a stroke, and a tip that sticks holds any force of the static
    cone, so S = s_F^2 I_2 + (MU_SPREAD mu phi)^2 |w|^2 along the sliding direction +
    (STATIC mu phi)^2 (1 - |w|^2) I_2: a stroke's sliding samples say where the normal
    is, a stuck one little. The other terms as ``_particle_log_lik``'s."""
    k_m, k_d, s_phi, f_max, log_norm, log_p_phi = k[1], k[2], k[3], k[4], k[5], k[6]
    s_f, k_c = k[8], k[9]
    r, n0, n1, n2, nn = _contact_geometry(kind, R, pe, l, delta, c, R_m, p_m)
    if not (nn > 0.0 and math.isfinite(nn)):
        return -math.inf
    n0, n1, n2 = n0 / nn, n1 / nn, n2 / nn
    phi = n0 * F[0] + n1 * F[1] + n2 * F[2]
    v0, v1, v2 = vp[0] + c * vz[0], vp[1] + c * vz[1], vp[2] + c * vz[2]
    vn = v0 * n0 + v1 * n1 + v2 * n2
    v0, v1, v2 = v0 - vn * n0, v1 - vn * n1, v2 - vn * n2
    vv = v0 * v0 + v1 * v1 + v2 * v2
    g = mu * max(phi, 0.0) / math.sqrt(vv + V_SAT * V_SAT)
    e0, e1, e2 = F[0] - phi * n0 + g * v0, F[1] - phi * n1 + g * v1, F[2] - phi * n2 + g * v2
    ww = vv / (vv + V_SAT * V_SAT)  # |w|^2: 1 sliding, 0 stuck
    mp = mu * max(phi, 0.0)
    v_stuck = (STATIC * mp) ** 2 * (1.0 - ww)
    v_perp = s_f * s_f + v_stuck
    v_along = v_perp + (MU_SPREAD * mp) ** 2 * ww
    ee = e0 * e0 + e1 * e1 + e2 * e2
    ea2 = (e0 * v0 + e1 * v1 + e2 * v2) ** 2 / vv if vv > 0.0 else 0.0
    lp = _phi_log_prior(phi, s_phi, f_max, log_p_phi)
    lp -= 0.5 * (ea2 / v_along + (ee - ea2) / v_perp) + 0.5 * math.log(v_along * v_perp) + math.log(2.0 * math.pi)
    ll = log_norm - 0.5 * (k_d * r * r + _tip_moment_score(c, R_m, F, M, k_m, k_c)) + lp
    return ll if math.isfinite(ll) else -math.inf


@njit(cache=True)
def _sliding_log_lik_sum(kind, R_e, p_e, l, delta, c, R_m, p_m, F, M, vp, vz, weight, k, mu, out):
    H = R_m.shape[0]
    for i in range(kind.shape[0]):
        s = 0.0
        for h in range(H):
            s += weight[h] * _sliding_log_lik(kind[i], R_e[i], p_e[i], l[i], delta[i], c[i], R_m[h],
                                              p_m[h], F[h], M[h], vp[h], vz[h], k, mu[i])
        out[i] = s


@njit(cache=True)
def _sliding_log_lik_each(kind, R_e, p_e, l, delta, c, R_m, p_m, F, M, vp, vz, k, mu, out):
    for h in range(R_m.shape[0]):
        out[h] = _sliding_log_lik(kind, R_e, p_e, l, delta, c, R_m[h], p_m[h], F[h], M[h], vp[h],
                                  vz[h], k, mu)


def sliding_log_lik_each(kind, R_e, p_e, l, delta, c, batch, vp, vz, const, mu):
    """log L_h with sliding friction of each of the batch's steps (H,), for one particle
    (``kind`` etc. of length 1) and friction ``mu``."""
    out = np.empty(batch.R_m.shape[0])
    _sliding_log_lik_each(int(kind[0]), R_e[0], p_e[0], l[0], float(delta[0]), float(c[0]), batch.R_m,
                          batch.p_m, batch.force, batch.torque, np.ascontiguousarray(vp, dtype=float),
                          np.ascontiguousarray(vz, dtype=float), const.as_array(), float(mu), out)
    return out


def sliding_log_lik_sum(kind, R_e, p_e, l, delta, c, batch, vp, vz, const, mu):
    """sum_h weight_h log L_h with sliding friction (``_sliding_log_lik``) for every
    particle; ``vp``, ``vz`` (H, 3): d p_m / dt and d z / dt of the batch's steps; ``mu``
    (N,) each particle's friction coefficient. Contact kinds only."""
    out = np.empty(kind.shape[0])
    mu = np.ascontiguousarray(np.broadcast_to(mu, out.shape), dtype=float)
    _sliding_log_lik_sum(kind, R_e, p_e, l, delta, c, batch.R_m, batch.p_m, batch.force, batch.torque,
                         np.ascontiguousarray(vp, dtype=float), np.ascontiguousarray(vz, dtype=float),
                         batch.weight, const.as_array(), mu, out)
    return out


def log_lik(kind, R_e, p_e, l, delta, c, meas: Measurement, const: Constants):
    """Log-likelihood of each particle's hypothesis (eq. 22), and its flags (N,) uint8.

    kind (N,) int kind codes (-1: no contact), R_e (N, 3, 3), p_e (N, 3), l (N, 3),
    delta (N,), c (N,) probe lengths. A non-finite result is returned as -inf, flagged."""
    n = kind.shape[0]
    out = np.empty(n)
    flags = np.empty(n, dtype=np.uint8)
    _log_lik(kind, R_e, p_e, l, delta, c, meas.R_m, meas.p_m, meas.force,
                     meas.torque, const.as_array(), log_lik_none(meas, const), out, flags)
    return out, flags


@dataclass(frozen=True)
class Batch:
    """H measurements stacked for ``log_lik_sum``, each with a weight (a thinned history
    stands for the steps it skips)."""
    R_m: np.ndarray
    p_m: np.ndarray
    force: np.ndarray
    torque: np.ndarray
    weight: np.ndarray
    ll_none: np.ndarray

    @classmethod
    def stack(cls, meas, weight, const):
        return cls(np.array([m.R_m for m in meas]), np.array([m.p_m for m in meas]),
                   np.array([m.force for m in meas]), np.array([m.torque for m in meas]),
                   np.asarray(weight, dtype=float), np.array([log_lik_none(m, const) for m in meas]))


def log_lik_sum(kind, R_e, p_e, l, delta, c, batch: Batch, const: Constants, mu=None):
    """sum_h weight_h log L(z_h | particle) for every particle (N,): the batch likelihood
    of the resample-move step. ``mu`` (N,): a friction coefficient per particle in place
    of ``const.mu`` (the batch refinement fits it)."""
    out = np.empty(kind.shape[0])
    mu = np.zeros(0) if mu is None else np.ascontiguousarray(np.broadcast_to(mu, out.shape), dtype=float)
    _log_lik_sum(kind, R_e, p_e, l, delta, c, batch.R_m, batch.p_m, batch.force, batch.torque,
                 batch.weight, const.as_array(), batch.ll_none, mu, out)
    return out


EXTENT_NONE, EXTENT_SEEN, EXTENT_SHAPE = 0, 1, 2  # a class's extent: none, its seen box, its shape's


@njit(cache=True, parallel=True)
def _extent(obj, mode, lo, hi, R_e, p_e, l, c, p_m, z_m, margin, scale, ext, out):
    """Each particle's extent factor against one measurement: how far d the tip X = p_m
    + c z_m lies beyond its extent box [lo - margin, hi + margin] in its object's frame,
    out = -max(0, d - ext) / scale, and ext = max(ext, d). The box by its class's
    ``mode``: the class's seen box (lo, hi rows of the class), or the particle's
    largest semi-axis +-s on its shape's axes (none along an axis without a term);
    classes with ``EXTENT_NONE`` get 0 and keep their ext."""
    for i in prange(obj.shape[0]):
        j = obj[i]
        m = mode[j]
        if m == EXTENT_NONE:
            out[i] = 0.0
            continue
        v0 = p_m[0] + c[i] * z_m[0] - p_e[i, 0]
        v1 = p_m[1] + c[i] * z_m[1] - p_e[i, 1]
        v2 = p_m[2] + c[i] * z_m[2] - p_e[i, 2]
        semi = 0.0
        if m == EXTENT_SHAPE:
            for a in range(3):
                if l[i, a] != 0.0:
                    semi = max(semi, 1.0 / math.sqrt(abs(l[i, a])))
        s = 0.0
        for a in range(3):
            q = R_e[i, 0, a] * v0 + R_e[i, 1, a] * v1 + R_e[i, 2, a] * v2
            if m == EXTENT_SEEN:
                lo_a, hi_a = lo[j, a], hi[j, a]
            elif l[i, a] == 0.0:
                lo_a, hi_a = -math.inf, math.inf
            else:
                lo_a, hi_a = -semi, semi
            b = max(max(lo_a - margin - q, q - hi_a - margin), 0.0)
            s += b * b
        d = math.sqrt(s)
        out[i] = -max(0.0, d - ext[i]) / scale
        ext[i] = max(ext[i], d)


def extent_factor(obj, mode, lo, hi, R_e, p_e, l, c, meas, margin, scale, ext):
    """``_extent`` for every particle against ``meas``: the log factor (N,); ``ext``
    updated in place. ``mode`` (classes,) int, ``lo``/``hi`` (classes, 3)."""
    out = np.empty(obj.shape[0])
    _extent(obj, np.asarray(mode, np.int64), np.ascontiguousarray(lo, float), np.ascontiguousarray(hi, float),
            R_e, p_e, l, c, meas.p_m, np.ascontiguousarray(meas.R_m[:, 2]), margin, scale, ext, out)
    return out
