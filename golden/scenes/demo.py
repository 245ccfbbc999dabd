"""The built-in synthetic demonstration of the paper's experiment (Slaets et al. 2007, sec. V).

A pin of length c is slid over a plane table, a cylinder ("drum"), a sphere ("ball") and
the table again, with free-space gaps between the contacts. The true tool pose, the true
contact point (probe tip) and the true wrench are generated noise-free; the measurements
add the sensor noise of a camera and a force/torque sensor.

Contact model: the environment applies F = phi * n + F_fric at the tip (n the outward unit
normal, phi the normal force, F_fric Coulomb friction with mu = MU against the tangential
tip velocity), and the moment about the tool origin M = (c z_t) x F. Both are expressed in
{t}. The geometry and the prior are fixed; the seed only perturbs the trajectory slightly
and draws the noise.
"""
from dataclasses import dataclass

import numpy as np

from ..model.frames import R_to_quat, euler_to_R, rotvec_to_R
from ..model.prior import NO_CONTACT, Noise, ObjectPrior, Prior

RATE = 100.0  # Hz
C_TRUE = 0.1025  # m, the true probe length c
MU = 0.25  # Coulomb friction coefficient
V_SAT = 1e-3  # m/s, smooth saturation of the friction direction at tiny speeds
SIGMA_P, SIGMA_ROT = 90e-6, 0.5e-3  # camera: m per axis, rad per rotation-vector axis
SIGMA_F, SIGMA_M = 0.3, 0.02  # wrench sensor: N per force axis, Nm per moment axis

# True geometry, prior-file parameter names; parameters that do not matter are 0.
TRUTH = {
    "table": ("plane", {"pz": 0.010, "thx": 0.03, "thy": -0.02}),
    "drum": ("cylinder", {"px": 0.20, "pz": 0.075, "thx": 0.02, "thz": -0.05, "r": 0.05}),
    "ball": ("sphere", {"px": 0.17, "py": 0.16, "pz": 0.055, "r": 0.045}),
}
DRUM_Y = (-0.16, 0.04)  # physical extent of the drum along its axis (frame y), m

# Uniform prior: the widths of the paper's table 8, deliberately not centred on the truth.
PRIOR = Prior(
    probe_length=(0.07, 0.17),
    objects=(
        ObjectPrior("table", "plane", {"pz": (-0.10, 0.06), "thx": (-0.12, 0.08), "thy": (-0.08, 0.12)}),
        ObjectPrior("drum", "cylinder", {"px": (0.13, 0.33), "pz": (0.0, 0.2), "thx": (-0.13, 0.07),
                                         "thz": (-0.11, 0.09), "r": (0.02, 0.12)}),
        ObjectPrior("ball", "sphere", {"px": (0.07, 0.23), "py": (0.11, 0.27), "pz": (0.0, 0.16),
                                       "r": (0.01, 0.11)}),
    ),
    # The distance sigma sized to the synthetic camera, with a margin as the paper's
    # 2.5 mm had over its real camera, table and pin: the tip error here is about
    # 0.1 mm (90 um, 0.5 mrad at 0.1 m), so 0.5 mm. The wrench sigmas are the paper's.
    noise=Noise(distance=0.0005),
)

# The experiment: (label, duration in s).
SEGMENTS = ((NO_CONTACT, 0.5), ("table", 5.5), (NO_CONTACT, 1.2), ("drum", 5.5), (NO_CONTACT, 1.2),
            ("ball", 5.5), (NO_CONTACT, 1.2), ("table", 4.5), (NO_CONTACT, 0.5))
DIPS = {1: 3.2, 5: 2.6, 7: 1.8}  # segment index -> time into the contact of a low-force dip, s
PHI_LOW = 1.0  # N, the normal force during a dip


@dataclass(frozen=True)
class Demo:
    """A demonstration: measured pose and wrench of {t}, plus the ground truth."""
    t: np.ndarray  # (T,) s
    p: np.ndarray  # (T,3) measured position of {t} in the world
    q: np.ndarray  # (T,4) measured orientation of {t}, (qw,qx,qy,qz), qw >= 0
    wrench: np.ndarray  # (T,6) measured fx fy fz mx my mz on the probe, in {t}, about its origin
    labels: tuple  # (T,) the touched object's name or "no_contact"
    tip: np.ndarray  # (T,3) true probe tip in the world
    normal_force: np.ndarray  # (T,) true phi, N (0 out of contact)
    truth: dict  # {"probe_length", "objects": [{"name", "kind", "params"}]}
    prior: Prior
    p_true: np.ndarray = None  # (T,3) true position of {t}
    q_true: np.ndarray = None  # (T,4) true orientation of {t}
    wrench_true: np.ndarray = None  # (T,6) noise-free wrench, in {t}


def object_frame(name):
    """True pose (R_e, p_e) of an object's frame {e} in the world."""
    kind, g = TRUTH[name]
    R = euler_to_R(g.get("thx", 0.0), g.get("thy", 0.0), g.get("thz", 0.0))
    return R, np.array([g.get("px", 0.0), g.get("py", 0.0), g.get("pz", 0.0)])


def _smoothstep(x):
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def _ease(u, e=0.12):
    """Time warp of a contact, s(0)=0, s(1)=1: speed ramps up/down smoothly over e."""
    def S(x):  # integral of the smoothstep
        return x**3 - 0.5 * x**4

    F = e * S(np.clip(u / e, 0, 1)) + np.clip(u - e, 0, 1 - 2 * e) + e * (0.5 - S(np.clip((1 - u) / e, 0, 1)))
    return F / (1.0 - e)


def _sin(f, s, ph):
    return np.sin(2 * np.pi * f * s + ph)


def _table_path(s, j, visit):
    """Lissajous sweep over the table; tilt of rotating direction. -> X, n, u1, u2, tau."""
    R, p = object_frame("table")
    xc, yc, a, fx, fy, phy = ((-0.05, 0.0, 0.048, 1.0, 1.5, 0.0) if visit == 0
                              else (-0.07, -0.02, 0.038, 1.5, 1.0, np.pi / 2))
    u = xc + a * (1 + 0.04 * j[0]) * _sin(fx, s, np.pi / 2 + 0.15 * j[1])
    v = yc + a * (1 + 0.04 * j[2]) * _sin(fy, s, phy + 0.15 * j[3])
    X = p + np.stack([u, v, 0 * u], -1) @ R.T
    n, u1, u2 = (np.broadcast_to(R[:, k], X.shape) for k in (2, 0, 1))
    A = 0.36 + 0.30 * _sin(2.0, s, 0.3 * j[4])  # tilt magnitude, rad
    beta = np.pi * j[5] + 2 * np.pi * 1.25 * s  # tilt direction
    return X, n, u1, u2, A[:, None] * np.stack([np.cos(beta), np.sin(beta)], -1)


def _drum_path(s, j):
    """Along the axis (y in [-0.11, -0.01]) and round the top up to ~57 deg; tilt leans
    back toward the top when far round. -> X, n, u1, u2, tau."""
    R, p = object_frame("drum")
    r = TRUTH["drum"][1]["r"]
    th = 1.0 * (1 + 0.03 * j[0]) * _sin(1.5, s, 0.15 * j[1])  # angle from the top about the axis
    y = -0.06 + 0.05 * _sin(1.0, s, np.pi / 2 + 0.15 * j[2])
    c, sn, z = np.cos(th), np.sin(th), 0 * th
    X = p + np.stack([r * sn, y, r * c], -1) @ R.T
    n = np.stack([sn, z, c], -1) @ R.T
    u1 = np.stack([c, z, -sn], -1) @ R.T  # circumferential, away from the top for th > 0
    u2 = np.broadcast_to(R[:, 1], X.shape)  # along the axis
    tau = np.stack([-0.35 * th + 0.12 * _sin(2.5, s, 0.3 * j[3]), 0.45 * _sin(1.25, s, 0.3 * j[4])], -1)
    return X, n, u1, u2, tau


def _ball_path(s, j):
    """Three lobes from near the top out to ~57 deg at azimuths ~90, 210, 330 deg; tilt
    leans back toward the top when far out. -> X, n, u1, u2, tau."""
    _, p = object_frame("ball")
    r = TRUTH["ball"][1]["r"]
    rho = 0.55 - 0.45 * (1 + 0.03 * j[0]) * np.cos(2 * np.pi * 3 * s)  # colatitude
    lam = np.pi / 6 + 0.15 * j[1] + 2 * np.pi * s  # azimuth
    cr, sr, cl, sl = np.cos(rho), np.sin(rho), np.cos(lam), np.sin(lam)
    n = np.stack([sr * cl, sr * sl, cr], -1)
    u1 = np.stack([cr * cl, cr * sl, -sr], -1)  # down the meridian
    u2 = np.stack([-sl, cl, 0 * sl], -1)  # along the parallel
    tau = np.stack([-0.3 * rho + 0.15 * _sin(2.0, s, 0.3 * j[2]), 0.52 * _sin(1.5, s, 0.3 * j[3])], -1)
    return p + r * n, n, u1, u2, tau


def _tool_frame(z, psi):
    """Rotation with probe axis z (N,3); x_t is the horizontal direction psi made normal to z."""
    h = np.stack([np.cos(psi), np.sin(psi), 0 * psi], -1)
    x = h - (h * z).sum(-1, keepdims=True) * z
    x /= np.linalg.norm(x, axis=-1, keepdims=True)
    return np.stack([x, np.cross(z, x), z], -1)


def _contact(name, visit, s, j):
    """Tip X, normal n and tool rotation R along one contact; the probe -z_t is n tilted
    by |tau| (rad) toward tau1 u1 + tau2 u2, and rotated about its axis by psi."""
    if name == "table":
        X, n, u1, u2, tau = _table_path(s, j, visit)
    else:
        X, n, u1, u2, tau = (_drum_path if name == "drum" else _ball_path)(s, j)
    A = np.linalg.norm(tau, axis=-1, keepdims=True)
    d = np.cos(A) * n + np.sinc(A / np.pi) * (tau[:, :1] * u1 + tau[:, 1:] * u2)
    psi = 0.4 * j[6] + 0.35 * _sin(0.75, s, 0.3 * j[7])
    return X, n, _tool_frame(-d, psi)


def _log(R):
    """Rotation vector of a rotation matrix (3,3)."""
    q = R_to_quat(R)
    sv = np.linalg.norm(q[1:])
    return q[1:] * (2 * np.arctan2(sv, q[0]) / sv) if sv > 1e-12 else np.zeros(3)


def _phi(tau, Tc, j, dip):
    """Normal force phi along a contact (tau in s since touch-down, Tc its duration)."""
    base = (10.0 + 3.0 * np.sin(2 * np.pi * 0.4 * tau + np.pi * j[8])
            + 1.5 * np.sin(2 * np.pi * 1.1 * tau + np.pi * j[9]))
    ramp = _smoothstep(tau / 0.1) * _smoothstep((Tc - tau) / 0.1)
    if dip is not None:  # smooth dip: 0.05 s down, 0.08 s at PHI_LOW, 0.05 s up
        w = _smoothstep((tau - dip) / 0.05) * _smoothstep((dip + 0.18 - tau) / 0.05)
        base = base * (1 - w) + PHI_LOW * w
    return ramp * base


def make_demo(seed: int = 0) -> Demo:
    """The demonstration for ``seed`` (same seed, same arrays)."""
    rng = np.random.default_rng(seed)
    dt = 1.0 / RATE
    counts = [int(round(d * RATE)) for _, d in SEGMENTS]
    T = sum(counts)
    t = np.arange(T) * dt
    tip, n, R = np.zeros((T, 3)), np.zeros((T, 3)), np.zeros((T, 3, 3))
    phi = np.zeros(T)
    labels, ends, visits = [], {}, {}
    starts = np.cumsum([0] + counts)
    for k, ((name, _), N) in enumerate(zip(SEGMENTS, counts)):  # contacts first
        labels += [name] * N
        if name == NO_CONTACT:
            continue
        j = rng.uniform(-1, 1, 10)  # small seeded perturbations of this contact
        u = (np.arange(N) + 0.5) / N
        visit = visits[name] = visits.get(name, -1) + 1
        Xk, nk, Rk = _contact(name, visit, np.r_[0.0, _ease(u), 1.0], j)
        sl = slice(starts[k], starts[k + 1])
        tip[sl], n[sl], R[sl] = Xk[1:-1], nk[1:-1], Rk[1:-1]
        ends[k] = (Xk[0], nk[0], Rk[0]), (Xk[-1], nk[-1], Rk[-1])
        phi[sl] = _phi(u * N * dt, N * dt, j, DIPS.get(k))
    for k, N in enumerate(counts):  # free space: lift off along n, travel, set down along n
        if SEGMENTS[k][0] != NO_CONTACT:
            continue
        b = _smoothstep((np.arange(N) + 0.5) / N)[:, None]
        sl = slice(starts[k], starts[k + 1])
        a_end, b_start = ends.get(k - 1, (None, None))[1], ends.get(k + 1, (None, None))[0]
        if a_end is None:  # start: come straight down onto the first contact
            (Xb, nb, Rb), H = b_start, 0.04
            tip[sl], R[sl] = Xb + H * (1 - b) * nb, Rb
        elif b_start is None:  # end: lift straight up
            (Xa, na, Ra), H = a_end, 0.04
            tip[sl], R[sl] = Xa + H * b * na, Ra
        else:  # cubic Bezier of the tip, slerp of the orientation
            (Xa, na, Ra), (Xb, nb, Rb), L = a_end, b_start, 0.08
            tip[sl] = ((1 - b) ** 3 * Xa + 3 * (1 - b) ** 2 * b * (Xa + L * na)
                       + 3 * (1 - b) * b ** 2 * (Xb + L * nb) + b ** 3 * Xb)
            R[sl] = Ra @ rotvec_to_R(b * _log(Ra.T @ Rb))
    z_t = R[:, :, 2]
    p_true = tip - C_TRUE * z_t

    # Wrench: F = phi n + Coulomb friction against the tangential tip velocity.
    v = np.gradient(tip, dt, axis=0)
    v_t = v - (v * n).sum(-1, keepdims=True) * n
    F = phi[:, None] * (n - MU * v_t / np.sqrt((v_t ** 2).sum(-1, keepdims=True) + V_SAT ** 2))
    M = np.cross(C_TRUE * z_t, F)
    RT = np.swapaxes(R, 1, 2)
    wrench_true = np.concatenate([(RT @ F[..., None])[..., 0], (RT @ M[..., None])[..., 0]], -1)

    # Measurement noise.
    p_meas = p_true + rng.normal(0.0, SIGMA_P, (T, 3))
    R_meas = R @ rotvec_to_R(rng.normal(0.0, SIGMA_ROT, (T, 3)))
    wrench = wrench_true + rng.normal(0.0, 1.0, (T, 6)) * np.r_[[SIGMA_F] * 3, [SIGMA_M] * 3]

    truth = {"probe_length": C_TRUE,
             "objects": [{"name": nm, "kind": kd, "params": dict(g)} for nm, (kd, g) in TRUTH.items()]}
    return Demo(t=t, p=p_meas, q=R_to_quat(R_meas), wrench=wrench, labels=tuple(labels), tip=tip,
                normal_force=phi, truth=truth, prior=PRIOR, p_true=p_true, q_true=R_to_quat(R),
                wrench_true=wrench_true)
