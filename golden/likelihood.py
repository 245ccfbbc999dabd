"""Measurement likelihoods of the contact hypotheses and of no contact (eqs. 4-6, 20-22).

Every term is a normalised log density over the same measurement (the distance r_t and
the 6-vector wrench), so a contact hypothesis and no contact compare on equal terms:

- contact with object j:  log N(r_t; 0, s_d^2) + log p(w | W, phi)
  with the wrench w = W phi + e, e ~ N(0, K^-1), K = diag(I/s_F^2, I/s_M^2), and phi,
  the contact force along the unit normal, uniform on [0, F_max] with Gaussian tails of
  width ``pull_force`` (the soft unilateral constraint). Integrating phi out (Laplace, exact up
  to the tails) gives  log p(phi_hat) - 1/2 e^T K e + 1/2 log(2 pi / W^T K W) + const.
  A pulling wrench (phi < 0) is penalised by the tail; a vanishing one earns no bonus,
  because a contact hypothesis pays the wide residue's normaliser and p(phi) = 1/F_max
  where no contact pays only the sharp sensor's one: below about 2 N no contact wins.
- no contact (eq. 21): w ~ N(0, K_0^-1) with the unloaded sensor's sigmas, and r_t
  uniform over ``free_distance``.
"""
import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from .contact import quadric_closest
from .frames import quat_to_R
from .kinds import PLANE
from .prior import Noise

LOG_2PI = math.log(2.0 * math.pi)
FLAG_DEGENERATE = 1  # undefined normal (cone apex) or a non-finite value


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

    @classmethod
    def from_noise(cls, noise: Noise):
        sf, sm, sd = noise.force, noise.torque, noise.distance
        s0f, s0m = noise.unloaded_force, noise.unloaded_torque
        # Normalisers: 6-D wrench Gaussian and 1-D distance Gaussian (contact), 6-D
        # unloaded Gaussian and uniform distance (no contact).
        log_norm_contact = -0.5 * (6 * LOG_2PI + 6 * math.log(sf) + 6 * math.log(sm)) \
            - 0.5 * LOG_2PI - math.log(sd)
        log_norm_none = -0.5 * (6 * LOG_2PI + 6 * math.log(s0f) + 6 * math.log(s0m)) \
            - math.log(noise.free_distance)
        width = noise.max_force + noise.pull_force * math.sqrt(2.0 * math.pi)  # uniform + tails
        return cls(1 / sf**2, 1 / sm**2, 1 / sd**2, 1 / s0f**2, 1 / s0m**2, noise.pull_force,
                   noise.max_force, log_norm_contact, log_norm_none, -math.log(width))

    def as_array(self):
        return np.array([self.k_f, self.k_m, self.k_d, self.s_phi, self.f_max,
                         self.log_norm_contact, self.log_p_phi])


def log_lik_none(meas: Measurement, const: Constants):
    """Eq. 21: the wrench is the unloaded sensor's noise (one value for every particle)."""
    wk0w = const.k0_f * meas.force @ meas.force + const.k0_m * meas.torque @ meas.torque
    return -0.5 * wk0w + const.log_norm_none


@njit(cache=True)
def _contact_log_lik(kind, R_e, p_e, l, delta, c, R_m, p_m, F, M, k, ll_none, out, flags):
    """Per particle: contact point, object frame, closest point, residue, log L.
    A particle of kind < 0 is a no-contact hypothesis and gets ``ll_none``."""
    k_f, k_m, k_d, s_phi, f_max, log_norm, log_p_phi = k[0], k[1], k[2], k[3], k[4], k[5], k[6]
    z0, z1, z2 = R_m[0, 2], R_m[1, 2], R_m[2, 2]
    wkw = k_f * (F[0] * F[0] + F[1] * F[1] + F[2] * F[2]) \
        + k_m * (M[0] * M[0] + M[1] * M[1] + M[2] * M[2])
    for i in range(kind.shape[0]):
        if kind[i] < 0:
            out[i] = ll_none
            flags[i] = 0
            continue
        ci = c[i]
        # 1-2: X = p_m + c R_m[:, 2];  q = R_e^T (X - p_e)
        d0 = p_m[0] + ci * z0 - p_e[i, 0]
        d1 = p_m[1] + ci * z1 - p_e[i, 1]
        d2 = p_m[2] + ci * z2 - p_e[i, 2]
        R = R_e[i]
        q0 = R[0, 0] * d0 + R[1, 0] * d1 + R[2, 0] * d2
        q1 = R[0, 1] * d0 + R[1, 1] * d1 + R[2, 1] * d2
        q2 = R[0, 2] * d0 + R[1, 2] * d1 + R[2, 2] * d2
        if kind[i] == PLANE:  # step 6: r_t = q_3, n_e = e_z
            r = q2
            ne0, ne1, ne2 = 0.0, 0.0, 1.0
        else:  # steps 4-5; n_e = Lambda p_cl
            p0, p1, p2, r = quadric_closest(q0, q1, q2, l[i, 0], l[i, 1], l[i, 2], delta[i])
            ne0, ne1, ne2 = l[i, 0] * p0, l[i, 1] * p1, l[i, 2] * p2
        n0 = R[0, 0] * ne0 + R[0, 1] * ne1 + R[0, 2] * ne2
        n1 = R[1, 0] * ne0 + R[1, 1] * ne1 + R[1, 2] * ne2
        n2 = R[2, 0] * ne0 + R[2, 1] * ne1 + R[2, 2] * ne2
        nn = math.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
        flag = 0
        if nn > 0.0 and math.isfinite(nn):
            n0, n1, n2 = n0 / nn, n1 / nn, n2 / nn
            # W = [n; a x n], a = c R_m[:, 2] the lever from the tool origin to the tip.
            a0, a1, a2 = ci * z0, ci * z1, ci * z2
            m0 = a1 * n2 - a2 * n1
            m1 = a2 * n0 - a0 * n2
            m2 = a0 * n1 - a1 * n0
            wk_w = k_f * (n0 * F[0] + n1 * F[1] + n2 * F[2]) \
                + k_m * (m0 * M[0] + m1 * M[1] + m2 * M[2])
            wk_ww = k_f + k_m * (m0 * m0 + m1 * m1 + m2 * m2)
            phi = wk_w / wk_ww  # eq. 6, weighted pseudo-inverse
            eke = max(0.0, wkw - wk_w * phi)  # e^T K e = w^T K w - (W^T K w)^2 / W^T K W
        else:  # undefined normal (cone apex): nothing of the wrench is explained
            flag = FLAG_DEGENERATE
            phi = 0.0
            wk_ww = k_f
            eke = wkw
        if phi < 0.0:
            lp = log_p_phi - 0.5 * (phi / s_phi) ** 2
        elif phi > f_max:
            lp = log_p_phi - 0.5 * ((phi - f_max) / s_phi) ** 2
        else:
            lp = log_p_phi
        ll = log_norm - 0.5 * (k_d * r * r + eke) + lp + 0.5 * math.log(2.0 * math.pi / wk_ww)
        if not math.isfinite(ll):
            flag = FLAG_DEGENERATE
            ll = -math.inf
        out[i] = ll
        flags[i] = flag


def log_lik(kind, R_e, p_e, l, delta, c, meas: Measurement, const: Constants):
    """Log-likelihood of each particle's hypothesis (eq. 22), and its flags (N,) uint8.

    kind (N,) int kind codes (-1: no contact), R_e (N, 3, 3), p_e (N, 3), l (N, 3),
    delta (N,), c (N,) probe lengths. A non-finite result is returned as -inf, flagged."""
    n = kind.shape[0]
    out = np.empty(n)
    flags = np.empty(n, dtype=np.uint8)
    _contact_log_lik(kind, R_e, p_e, l, delta, c, meas.R_m, meas.p_m, meas.force,
                     meas.torque, const.as_array(), log_lik_none(meas, const), out, flags)
    return out, flags
