"""Batch refinement of the environment model after a demonstration (beyond the paper).

Online, the filter sees each object only through its latest episode (a thinned history)
and a Gaussian memory. Afterwards every contact sample is at hand, so this maximises the
joint posterior of the probe length c and every touched object's active parameters over
the samples S_j the filter attributes to each object:

    log P(x) = sum_j sum_{h in S_j} w_h log L(z_h | theta_j, mu_j, c) + log prior,
    x = (theta_1_active, mu_1, ..., theta_J_active, mu_J, c),

with the filter's own likelihood (``log_lik_sum``) and the prior uniform on each object's
box, on c's box and on each friction coefficient mu_j in [0, friction_max] (so inside
the box only the likelihood moves). The friction is fitted because the filter's fixed
mu (the noise model's) biases the surface where the true one is smaller: the soft cone's
normaliser favours normals that put the force at the model cone's edge, so with the
paper's wide s_d a one-sheet hyperboloid tilts 0.1 rad (9.8 std) off; fitting mu takes
it to 0.1 std (``docs/model.md``, the batch refinement).

Method: Levenberg-Marquardt (damped Newton) with projected steps inside the box. Objects
are independent given c, so the Hessian is an arrow: each object's block over
(theta_j_active, c) comes from its own samples, by central finite differences whose
2 m^2 + 1 stencil points are the rows ("particles") of one ``log_lik_sum`` call. The
Laplace covariance at the optimum is Sigma = (H_+ + diag(12 / w^2))^-1: H_+ the Hessian's
PSD part, and the uniform prior's variance w^2 / 12 bounds every direction the data leave
undetermined.

The likelihood is not smooth everywhere (the friction cone's hinge, phi's bounds) and not
concave (inside the cone a normal tilted away from the force lowers phi and with it the
cone's normaliser, so log L rises towards the cone's edge): the step uses the Hessian's
eigenvalues clipped at a small positive floor. Samples that no contact of the fitted
object explains (mislabelled, or a pull at touch-down) are dropped and the fit redone;
so is the fit whose residues show other contact sigmas than the prior's
(``_measure_noise``).

The spread: the Laplace curvature sees a curved ridge (a one-sheet hyperboloid near its
throat, a patch that leaves a tilt and a semi-axis trading off) as a narrow ellipse. So
the posterior is then sampled by an adaptive random-walk Metropolis (``chains`` chains
from the optimum, proposals scaled by the chains' own covariance, Haario et al. 2001),
the reported covariance takes, direction by direction, the larger of the Laplace
variance and the samples' mean square distance from the optimum (``_spread``): the
honest spread about the estimate that is reported.
"""
import time
from dataclasses import dataclass, replace

import numpy as np

from .estimate import Estimate, ObjectEstimate, ProbeEstimate
from .kinds import COL, KINDS, PARAMS, geometry, params_row
from .likelihood import (
    Batch,
    Constants,
    log_lik,
    log_lik_sum,
    sliding_log_lik_each,
    sliding_log_lik_sum,
)
from .prior import Prior


@dataclass(frozen=True)
class RefineConfig:
    min_prob: float = 0.9  # a step belongs to object j when the filter's P(O=j) >= this
    max_samples: int = 1500  # per object, thinned evenly (weights = the stride) beyond this
    max_iter: int = 200  # Hessian evaluations per fit (a curved ridge takes a hundred or so)
    outlier_chi2: float = 25.0  # drop samples whose -2 log L exceeds an ideal contact's by more, refit
    outlier_rounds: int = 4  # at most this many drop-and-refit rounds (gross outliers first)
    fd_step: float = 0.2  # finite-difference step, in units of the current std
    rtol: float = 1e-9  # converged: relative decrease of -log P below this
    step_tol: float = 1e-3  # converged: a step below this many std (Mahalanobis, Laplace covariance)
    chains: int = 12  # random-walk Metropolis chains for the spread (0: the Laplace covariance alone)
    sample_steps: int = 300  # steps of each chain; the first half is burn-in
    seed: int = 0
    measure_noise: bool = True  # the contact's s_F and s_M per object from the fit's residues (``_measure_noise``)
    force_scales: tuple = (1.0, 1.25, 1.5, 2.0, 2.5, 3.0, 4.0, 6.0, 8.0)  # s_F's candidates, times the model's
    friction_max: float = 1.0  # the friction coefficient's box is [0, friction_max]
    fit_friction: bool = True  # False: mu held at the noise model's (the filter's online model)
    friction_model: str = "sliding"  # "sliding": f_t against the tip's velocity; "cone": the filter's
    velocity_half_window: int = 3  # steps each side of the central difference of the tip's velocity
    friction_std: float = 0.05  # its start scale


def velocities(measurements, t, half=RefineConfig.velocity_half_window):
    """(dp_m/dt, dz/dt) (T, 3) each at every step, z = R_m e_z, by central differences
    over ``half`` steps each side (one-sided at the ends): the tip's velocity is
    dp_m/dt + c dz/dt, for the sliding friction's direction."""
    t = np.asarray(t, dtype=float)
    if t.shape != (len(measurements),):
        raise ValueError(f"t has shape {t.shape}, not ({len(measurements)},)")
    P = np.array([m.p_m for m in measurements])
    Z = np.array([m.R_m[:, 2] for m in measurements])
    k = np.arange(t.size)
    a, b = np.maximum(k - half, 0), np.minimum(k + half, t.size - 1)
    dt = np.where(b > a, t[b] - t[a], 1.0)[:, None]
    return (P[b] - P[a]) / dt, (Z[b] - Z[a]) / dt


def _one_particle(kind, params):
    """The host geometry (less c) of one object of ``kind`` with named ``params``."""
    return geometry(np.array([KINDS[kind].code]), params_row(params)[None])


def samples_log_lik(prior, const, measurements, steps, name, params, c, mu=None, vel=None):
    """Summed log-likelihood of object ``name`` with ``params``, probe length c and
    friction mu (default the noise model's) over the measurements of ``steps`` (thinned
    to 1,500); with ``vel`` (``velocities``' pair over every step) under the sliding
    friction model, else the filter's cone."""
    j = prior.names.index(name)
    steps = steps[np.round(np.linspace(0, steps.size - 1, min(steps.size, 1500))).astype(int)]
    batch = Batch.stack([measurements[k] for k in steps], np.ones(steps.size), const)
    args = _one_particle(prior.objects[j - 1].kind, params) + (np.array([c]),)
    mu = const.mu if mu is None else mu
    if vel is not None:
        return float(sliding_log_lik_sum(*args, batch, vel[0][steps], vel[1][steps], const, np.array([mu]))[0])
    return float(log_lik_sum(*args, batch, const, mu=np.array([mu]))[0])


def attribute(prob, names, min_prob=RefineConfig.min_prob):
    """Object index j (1-based as in ``prior.names``) -> the step indices it owns, the
    steps where the filter's P(O_k = j) >= ``min_prob``."""
    prob = np.asarray(prob, dtype=float)
    return {j: np.flatnonzero(prob[:, j] >= min_prob) for j in range(1, len(names))}


def start_from_environment(prior: Prior, objects, probe_length):
    """``refine``'s (start_objects, start_c) from ``ParticleFilter.environment()``'s
    (``ObjectEstimate``s, ``ProbeEstimate``)."""
    index = {name: j for j, name in enumerate(prior.names)}
    start = {}
    for o in objects:
        theta, std = np.zeros(len(PARAMS)), np.zeros(len(PARAMS))
        for p, v in o.params.items():
            col = COL["a" if p == "r" else p]
            theta[col], std[col] = v, o.std[p]
        start[index[o.name]] = (theta, std)
    return start, (float(probe_length.mean), float(probe_length.std))


@dataclass
class _Object:
    """One object's share of the problem: its samples, its active columns and its
    friction coefficient; its rows are (theta_active, mu, c)."""
    j: int
    cols: np.ndarray  # active columns of PARAMS
    lo: np.ndarray  # the box of (theta_active, mu)
    hi: np.ndarray
    base: np.ndarray  # (9,) row: the active columns at the current estimate, the held at their value
    mu: float  # the friction coefficient at the current estimate
    code: int
    steps: np.ndarray  # the step indices used
    meas: list
    batch: Batch
    weight: float
    const: Constants  # the likelihood's, its contact sigmas this object's (``_measure_noise``)
    vel: tuple = None  # (dp_m/dt, dz/dt) (H, 3) each: the sliding model's; None: the cone's
    at: np.ndarray = None  # indices of (theta_active, mu, c) in the joint vector

    def geometry(self, Y):
        """Rows Y (P, d + 2) = (theta_active, mu, c) -> log_lik_sum's particle arguments."""
        theta = np.repeat(self.base[None], Y.shape[0], axis=0)
        theta[:, self.cols] = Y[:, :-2]
        return geometry(np.full(Y.shape[0], self.code, dtype=np.int64), theta) + (np.ascontiguousarray(Y[:, -1]),)

    def nll(self, Y, const=None):
        """-sum_h w_h log L(z_h | row) for every row of Y (under ``const``, default the object's)."""
        const = self.const if const is None else const
        if self.vel is not None:
            return -sliding_log_lik_sum(*self.geometry(Y), self.batch, *self.vel, const, Y[:, -2])
        return -log_lik_sum(*self.geometry(Y), self.batch, const, mu=Y[:, -2])

    def sample_ll(self, y):
        """log L(z_h | y) of each sample (H,), unweighted."""
        args = self.geometry(y[None])
        if self.vel is not None:
            return sliding_log_lik_each(*args, self.batch, *self.vel, self.const, float(y[-2]))
        const = replace(self.const, mu=float(y[-2]))
        return np.array([log_lik(*args, m, const)[0][0] for m in self.meas])

    def tip_moments_across(self, c):
        """The tip moments m - c (z x f) of the samples across the probe (H, 3): the
        sensor's noise and the force noise's share, or what a point contact does not
        explain (along the probe they carry nothing of c)."""
        z = self.batch.R_m[:, :, 2]
        t = self.batch.torque - c * np.cross(z, self.batch.force)
        return t - np.sum(t * z, axis=1)[:, None] * z

    def drop(self, bad):
        """Remove the samples ``bad`` (H,) bool."""
        keep = ~bad
        self.steps, self.meas = self.steps[keep], [m for m, k in zip(self.meas, keep) if k]
        self.batch = Batch.stack(self.meas, np.full(self.steps.size, self.weight), self.const)
        if self.vel is not None:
            self.vel = (self.vel[0][keep], self.vel[1][keep])


def _stencil(m):
    """Central-difference points (2 m^2 + 1, m) in step units: 0, +-e_i, and the four
    (+-e_i, +-e_k) corners of every pair i < k."""
    eye = np.eye(m)
    iu, ku = np.triu_indices(m, 1)
    a, b = eye[iu], eye[ku]
    return np.vstack([np.zeros((1, m)), eye, -eye, a + b, a - b, -a + b, -a - b]), iu, ku


def _derivatives(obj, y, h):
    """f, gradient and Hessian of obj's -log L at y (m,) by central differences with
    steps h (m,), all points in one log_lik_sum call."""
    m = y.size
    S, iu, ku = _stencil(m)
    for _ in range(4):  # a non-finite point (degenerate normal): smaller steps
        v = obj.nll(y + S * h)
        if np.all(np.isfinite(v)):
            break
        h = h / 8.0
    else:
        raise FloatingPointError(f"object {obj.j}: the likelihood is not finite around {y}")
    f0, fp, fm = v[0], v[1:1 + m], v[1 + m:1 + 2 * m]
    q = v[1 + 2 * m:].reshape(4, -1)
    g = (fp - fm) / (2.0 * h)
    H = np.diag((fp - 2.0 * f0 + fm) / h**2)
    H[iu, ku] = H[ku, iu] = (q[0] - q[1] - q[2] + q[3]) / (4.0 * h[iu] * h[ku])
    return f0, g, H


class _Problem:
    """The joint vector x = (theta_1_active, mu_1, ..., theta_J_active, mu_J, c) over ``objs``."""

    def __init__(self, objs, c_box):
        self.objs = objs
        off = 0
        for o in objs:
            d = o.cols.size + 1
            o.at = np.append(np.arange(off, off + d), -1)
            off += d
        self.n = off + 1
        for o in objs:
            o.at[-1] = self.n - 1
        self.lo = np.concatenate([o.lo for o in objs] + [[c_box[0]]])
        self.hi = np.concatenate([o.hi for o in objs] + [[c_box[1]]])
        self.w = self.hi - self.lo
        self.prior_prec = 12.0 / self.w**2  # the uniform prior's variance w^2 / 12

    def f(self, x):
        return float(self.f_rows(x[None])[0])

    def f_rows(self, X):
        """-log L at each row of X (K, n), one log_lik_sum call per object."""
        return sum(o.nll(X[:, o.at]) for o in self.objs)

    def derivatives(self, x, s, cfg):
        """Joint f, gradient and Hessian (the arrow: object blocks joined through c)."""
        f, g, H = 0.0, np.zeros(self.n), np.zeros((self.n, self.n))
        for o in self.objs:
            h = np.maximum(cfg.fd_step * s[o.at], 1e-7)
            fj, gj, Hj = _derivatives(o, x[o.at], h)
            f += fj
            g[o.at] += gj
            H[np.ix_(o.at, o.at)] += Hj
        return f, g, H

    def laplace(self, H):
        """Sigma = (H_+ + diag(12 / w^2))^-1, H_+ the Hessian's PSD part (scaled to the
        prior widths for conditioning)."""
        u = self.w
        e, V = np.linalg.eigh(H * np.outer(u, u))
        A = (V * np.maximum(e, 0.0)) @ V.T + 12.0 * np.eye(self.n)
        S = np.linalg.inv(A) * np.outer(u, u)
        return 0.5 * (S + S.T)


def _fit(prob: _Problem, x, s, cfg):
    """Projected Levenberg-Marquardt from x. s (n,): each coordinate's scale, first the
    start std, then its conditional std 1 / sqrt(H_ii + 12 / w_i^2) (the scale on which
    -log P varies along that axis: the finite-difference steps and the units of the
    step's system, where the damping lam compares with a unit curvature). The damping
    follows the gain ratio rho = actual / predicted decrease (Nielsen's rule). Returns x,
    -log L there, its Hessian, the iterations and whether it converged."""
    lam, converged, it = 1e-3, False, 0
    s0 = s  # finite-difference steps never exceed the start's: a flat axis would make them huge
    f, g, H = prob.derivatives(x, s, cfg)
    while it < cfg.max_iter:
        it += 1
        s = 1.0 / np.sqrt(np.maximum(np.diag(H), 0.0) + prob.prior_prec)
        # The step's system in units of s: the Hessian's eigenvalues clipped at a small
        # positive floor (kinks: the cone's hinge, phi's bounds) plus the prior's precision.
        e, V = np.linalg.eigh(H * np.outer(s, s))
        P = np.diag(prob.prior_prec * s**2)
        A = (V * np.maximum(e, 1e-9 * max(e.max(), 1.0))) @ V.T + P
        Sinv = (V * np.maximum(e, 0.0)) @ V.T + P  # the Laplace precision: steps in std
        gu = g * s
        # Projected Newton: a coordinate on its bound whose gradient pushes outward stays.
        free = ~(((x <= prob.lo) & (g > 0)) | ((x >= prob.hi) & (g < 0)))
        Af = A[np.ix_(free, free)]

        def step(lam):
            du = np.zeros(prob.n)
            du[free] = -np.linalg.solve(Af + lam * np.eye(Af.shape[0]), gu[free])
            x_new = np.clip(x + du * s, prob.lo, prob.hi)
            du = (x_new - x) / s
            return x_new, du, np.sqrt(du @ Sinv @ du)

        if step(0.0)[2] < cfg.step_tol:  # the undamped step is below step_tol std: at the optimum
            converged = True
            break
        lam, nu, moved = min(lam, 1.0), 2.0, False  # a new Hessian: at most unit damping
        while True:
            x_new, du, size = step(lam)
            if size < 1e-3 * cfg.step_tol:  # no step lowers -log P: stalled
                break
            f_new = prob.f(x_new)
            if f_new < f:  # accept; the damping follows how well the model predicted
                predicted = -(gu @ du + 0.5 * du @ A @ du)
                rho = (f - f_new) / predicted if predicted > 0 else 0.0
                lam = lam * max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3)
                converged = (f - f_new) / max(abs(f), 1.0) < cfg.rtol and lam <= 1.0
                x, moved = x_new, True
                break
            lam, nu = lam * nu, 2.0 * nu  # no decrease: more damping, faster each time
        f, g, H = prob.derivatives(x, np.minimum(s, s0), cfg)
        if converged or not moved:
            break
    return x, f, H, it, converged


def _sample(prob: _Problem, x, f, Sigma, cfg):
    """Adaptive random-walk Metropolis on exp(-f) inside the box, ``cfg.chains`` chains
    started from Laplace draws about the optimum x. The proposal is N(0, s^2 C): C the
    Laplace covariance, then (every 25 steps after 50) the pooled covariance of the
    chains' second halves so far; s^2 starts at 2.38^2 / n and follows the acceptance
    towards 0.25. Returns (the post-burn-in samples (M, n), the acceptance rate)."""
    rng = np.random.default_rng(cfg.seed)
    K, n = cfg.chains, prob.n

    def chol(C):
        C = 0.5 * (C + C.T) + 1e-12 * np.diag(np.diag(C) + 1e-30)
        e, V = np.linalg.eigh(C)
        return V * np.sqrt(np.maximum(e, 0.0))

    Lc, scale = chol(Sigma), 2.38**2 / n
    X = np.clip(x + rng.standard_normal((K, n)) @ Lc.T, prob.lo, prob.hi)
    F = prob.f_rows(X)
    F = np.where(np.isfinite(F), F, np.inf)
    X[~np.isfinite(F)], F[~np.isfinite(F)] = x, f
    keep, accepted, proposed = [], 0, 0
    for t in range(cfg.sample_steps):
        Y = X + np.sqrt(scale) * rng.standard_normal((K, n)) @ Lc.T
        inside = np.all((Y >= prob.lo) & (Y <= prob.hi), axis=1)
        G = np.full(K, np.inf)
        if inside.any():
            G[inside] = prob.f_rows(Y[inside])
        G = np.where(np.isfinite(G), G, np.inf)
        take = np.log(rng.random(K)) < F - G  # the uniform prior cancels inside the box
        X[take], F[take] = Y[take], G[take]
        accepted, proposed = accepted + int(take.sum()), proposed + K
        scale *= np.exp(0.5 * (take.mean() - 0.25))
        if t >= cfg.sample_steps // 2:
            keep.append(X.copy())
        if t >= 50 and t % 25 == 0:
            pool = np.concatenate(keep) if len(keep) > 10 else X
            if pool.shape[0] > 2 * n:
                Lc = chol(np.cov(pool, rowvar=False))
    return np.concatenate(keep), accepted / max(proposed, 1)


def _spread(Sigma, x, samples):
    """The reported covariance: in the frame that whitens the Laplace covariance, the
    samples' second moment about x with its eigenvalues floored at 1. So every direction
    keeps the larger of the two variances, and the Laplace structure (a contact point
    known to a tenth of a millimetre along an undetermined line) where they agree."""
    D = samples - x
    M = D.T @ D / D.shape[0]
    e, V = np.linalg.eigh(0.5 * (Sigma + Sigma.T))
    half = (V * np.sqrt(np.maximum(e, 1e-300))) @ V.T
    inv_half = (V / np.sqrt(np.maximum(e, 1e-300))) @ V.T
    w, U = np.linalg.eigh(inv_half @ M @ inv_half)
    W = (U * np.maximum(w, 1.0)) @ U.T
    out = half @ W @ half
    return 0.5 * (out + out.T)


def _edge(x, lo, hi):
    return np.minimum(x - lo, hi - x) <= 1e-9 * (hi - lo)


def refine(prior: Prior, const: Constants, measurements, prob, start_objects, start_c,
           config: RefineConfig = RefineConfig(), t=None):
    """Maximise the joint posterior of c and every touched object's active parameters.

    ``t`` (T,): the steps' times, for the sliding friction model's velocities; without
    them (or with ``friction_model="cone"``) the filter's cone model is used.

    ``measurements``: one Measurement per step; ``prob`` (T, 1 + n_obj): the filter's
    P(O_k = j); ``start_objects``: {j: (theta_row (9,), std_row (9,))}, the online estimate
    of object j (1-based as in ``prior.names``; ``start_from_environment`` builds it);
    ``start_c``: (mean, std) of the probe length. A std of 0 (or missing object) means
    unknown: the scale is then taken from the prior box.

    Returns a dict:
      ``objects``: {j: {name, kind, refined, columns (active PARAMS names), x, x_std,
        cov ((d+2, d+2) over (x, mu, c)), params, std (prior-file names, as ``environment()``),
        at_edge (names fitted to the box edge), friction {mean, std, at_edge, fitted: the
        object's fitted mu, or the noise model's when not refined}, contact_sigmas {force,
        torque} (refined objects: the s_F and s_M its fit used), n_samples, n_dropped,
        dropped_steps}};
        an object with fewer than d + 1 samples keeps its online estimate (refined False);
      ``probe_length``: {mean, std, at_edge, refined};
      ``labels``, ``cov``: the joint vector's (j, name) labels and its covariance (the
        Laplace's widened by the posterior samples, module docstring); ``spread``: how
        (method, chains, steps, acceptance, seconds);
      ``iterations``, ``fits``, ``converged``, ``log_posterior``, ``seconds``.
    """
    t0 = time.perf_counter()
    if len(measurements) != len(prob):
        raise ValueError(f"{len(measurements)} measurements but {len(prob)} rows of prob")
    owned = attribute(prob, prior.names, config.min_prob)
    if config.friction_model not in ("sliding", "cone"):
        raise ValueError(f"friction_model must be 'sliding' or 'cone', not {config.friction_model!r}")
    vel = (velocities(measurements, t, config.velocity_half_window)
           if config.friction_model == "sliding" and t is not None else None)
    c_box = np.array(prior.probe_length, dtype=float)
    c_start = (float(start_c[0]), float(start_c[1]))
    objs, info = [], {}
    for j, o in enumerate(prior.objects, start=1):
        steps = owned[j]
        if j not in start_objects and steps.size == 0:
            continue  # never touched
        kind = KINDS[o.kind]
        lo9, hi9 = o.box()
        cols = np.array([c for c in kind.columns if hi9[c] > lo9[c]], dtype=np.int64)
        theta, std = start_objects.get(j, ((lo9 + hi9) / 2, np.zeros(len(PARAMS))))
        theta = np.clip(np.asarray(theta, dtype=float), lo9, hi9)
        info[j] = dict(name=o.name, kind=kind, lo9=lo9, cols=cols, start=theta, std=np.asarray(std, dtype=float),
                       n_samples=int(steps.size), dropped=np.array([], dtype=np.int64))
        if steps.size < cols.size + 2:
            continue  # too few samples: the online estimate stays
        # Thinned evenly beyond max_samples, each kept sample standing for `stride` steps.
        stride = max(1.0, steps.size / config.max_samples)
        steps = steps[np.round(np.linspace(0, steps.size - 1, min(steps.size, config.max_samples))).astype(int)]
        meas = [measurements[k] for k in steps]
        mu0 = float(np.clip(const.mu, 0.0, config.friction_max))
        mu_box = (0.0, config.friction_max) if config.fit_friction else (mu0, mu0 + 1e-12)  # held: a null width
        objs.append(_Object(j, cols, np.append(lo9[cols], mu_box[0]), np.append(hi9[cols], mu_box[1]),
                            theta, mu0, kind.code, steps, meas,
                            Batch.stack(meas, np.full(steps.size, stride), const), stride, const,
                            None if vel is None else (vel[0][steps], vel[1][steps])))

    iterations, fits, converged, problem = 0, 0, False, None
    x = np.array([c_start[0]])
    for rnd in range(config.outlier_rounds + 1):
        if not objs:
            break
        problem = _Problem(objs, c_box)
        x0, s = np.empty(problem.n), np.empty(problem.n)
        for o in objs:  # the start, then the previous fit's optimum
            x0[o.at[:-2]], s[o.at[:-2]] = o.base[o.cols], info[o.j]["std"][o.cols]
            x0[o.at[-2]], s[o.at[-2]] = o.mu, config.friction_std if config.fit_friction else 1e-12
        x0[-1], s[-1] = x[-1], c_start[1]
        s = np.where(np.isfinite(s) & (s > 0), s, 5e-3 * problem.w)  # unknown: fd steps 1e-3 of the box
        x, f, H, it, converged = _fit(problem, np.clip(x0, problem.lo, problem.hi), s, config)
        iterations, fits = iterations + it, fits + 1
        for o in objs:
            o.base = o.base.copy()
            o.base[o.cols], o.mu = x[o.at[:-2]], float(x[o.at[-2]])
        # (re-measured only where a refit follows: the sigmas reported are the fit's)
        remeasured = config.measure_noise and rnd < config.outlier_rounds and _measure_noise(objs, x, const, config)
        if rnd == config.outlier_rounds or not (_drop_outliers(objs, x, info, config) or remeasured):
            break
        for o in objs:
            info[o.j]["n_samples"] = int(o.steps.size)
        objs = [o for o in objs if o.steps.size >= o.cols.size + 2]

    refined = {o.j: o for o in objs}
    if objs:
        Sigma, edge = problem.laplace(H), _edge(x, problem.lo, problem.hi)
        if config.chains > 0 and config.sample_steps > 0:
            t_s = time.perf_counter()
            samples, acceptance = _sample(problem, x, f, Sigma, config)
            Sigma = _spread(Sigma, x, samples)
            spread = dict(method="laplace+metropolis", chains=config.chains, steps=config.sample_steps,
                          acceptance=float(acceptance), seconds=time.perf_counter() - t_s)
        else:
            spread = dict(method="laplace")
        log_post = -f - float(np.sum(np.log(problem.w)))  # the uniform prior's density
        probe = dict(mean=float(x[-1]), std=float(np.sqrt(Sigma[-1, -1])), at_edge=bool(edge[-1]), refined=True)
    else:
        Sigma, log_post, spread = np.zeros((0, 0)), float("nan"), dict(method="none")
        probe = dict(mean=c_start[0], std=c_start[1], at_edge=False, refined=False)
    out, labels = {}, []
    for j, d in info.items():
        kind, cols = d["kind"], d["cols"]
        names = tuple(PARAMS[c] for c in cols)
        entry = dict(name=d["name"], kind=kind.name, refined=j in refined, columns=names,
                     n_samples=d["n_samples"], n_dropped=int(d["dropped"].size), dropped_steps=d["dropped"])
        if j in refined:
            o = refined[j]
            xj, cov = x[o.at[:-2]], Sigma[np.ix_(o.at, o.at)]
            std = np.sqrt(np.diag(cov))[:-2]
            entry.update(at_edge=tuple(n for n, e in zip(names, edge[o.at[:-2]]) if e), n_samples=int(o.steps.size),
                         friction=dict(mean=float(x[o.at[-2]]), std=float(np.sqrt(cov[-2, -2])),
                                       at_edge=bool(edge[o.at[-2]]), fitted=config.fit_friction),
                         contact_sigmas=dict(zip(("force", "torque"), o.const.contact_sigmas)))
            labels += [(j, n) for n in names] + [(j, "mu")]
        else:  # too few samples: the online estimate
            xj, std = d["start"][cols], d["std"][cols]
            cov = np.diag(np.append(std, [0.0, c_start[1]]) ** 2)
            entry.update(at_edge=(), friction=dict(mean=float(const.mu), std=0.0, at_edge=False, fitted=False))
        val = dict(zip(cols, zip(xj, std)))
        row = [val.get(c, (d["lo9"][c], 0.0)) for c in kind.columns]  # held ones at their value
        entry.update(x=xj, x_std=std, cov=cov, params={p: float(v) for p, (v, _) in zip(kind.params, row)},
                     std={p: float(sd) for p, (_, sd) in zip(kind.params, row)})
        out[j] = entry
    if objs:
        labels.append((0, "c"))
    return {"objects": out, "probe_length": probe, "labels": labels, "cov": Sigma, "spread": spread,
            "friction_model": "sliding" if vel is not None else "cone", "velocities": vel,
            "iterations": iterations, "fits": fits, "converged": bool(converged),
            "log_posterior": float(log_post), "seconds": time.perf_counter() - t0}


def _measure_noise(objs, x, const, cfg):
    """Give each object whose residues at x show contact sigmas more than 5% from its
    own those sigmas; True if any did. The tip moment's s_M is the sensor's torque noise and the force
    noise's lever c |z x n_f| together, which the prior's s_M need not match (twice
    the force noise makes it 0.09 Nm for a prior's 0.05): weighting by a smaller one
    than the residue's overstates what the moment says of c, and the probe length
    follows the moment's noise. So s_M is measured, robustly (the median of |t_perp|^2
    over 2 ln 2, a 2-D Gaussian's), from the moments across the probe (along it they
    carry no c), floored at the sensor's own torque sigma. A friction law the model
    does not hold (mu varying along a stroke, stick-slip) leaves a tangential residue
    the prior's s_F understates, through which it tilts the normals and moves c: s_F is
    the maximum-likelihood one among ``force_scales`` times the prior's (never less)."""
    s_f0, _ = const.contact_sigmas
    floor = 1.0 / np.sqrt(const.k0_m)
    changed = False
    for o in objs:
        y = x[o.at]
        tp = o.tip_moments_across(float(y[-1]))
        s_m = max(float(np.sqrt(np.median(np.sum(tp * tp, axis=1)) / (2.0 * np.log(2.0)))), floor)
        cands = [const.with_contact_sigmas(a * s_f0, s_m) for a in cfg.force_scales]
        nll = [float(o.nll(y[None], k)[0]) for k in cands]
        new = cands[int(np.argmin(nll))]
        if np.any(np.abs(np.array(new.contact_sigmas) / np.array(o.const.contact_sigmas) - 1.0) > 0.05):
            o.const, changed = new, True
    return changed


def _drop_outliers(objs, x, info, cfg):
    """Drop the samples whose -2 log L at x exceeds an ideal contact's by more than
    outlier_chi2; True if any went. A gross outlier drags the fit, so that good samples
    exceed the limit too: only the worst go first (above a tenth of the worst excess),
    the refit then shows which others remain."""
    excess = [2.0 * (o.const.log_ideal_contact - o.sample_ll(x[o.at])) for o in objs]
    worst = max(float(np.max(np.nan_to_num(e, nan=np.inf))) for e in excess)
    if not worst > cfg.outlier_chi2:
        return False
    limit = max(cfg.outlier_chi2, worst / 10.0)
    for o, e in zip(objs, excess):
        bad = ~(e <= limit)
        if bad.any():
            d = info[o.j]
            d["dropped"] = np.sort(np.append(d["dropped"], o.steps[bad]))
            o.drop(bad)
    return True


# -- the refinement of a run's environment model (filter.run's last step) ----------------
UNEXPLAINED_MAX = 0.5  # beyond this share of its samples unexplained, the online estimate is off, not they
EXPLAIN_SLACK = 10.0  # log-likelihood a refined object may lose to the online one on its own samples


def _unimodal_std(laplace, mode, mean):
    """The reported std of a refined parameter: the Laplace std, but at least |mean -
    mode| / sqrt(3), the least std a unimodal density with that mean and mode can have
    (Johnson and Rogers 1951). The refinement gives the mode; the particles' mean (the
    online estimate) the mean. Where they part, the posterior is skewed or a curved
    ridge (a cone's patch trades its apex height against its opening), which the
    curvature at the mode cannot see."""
    return float(max(laplace, abs(mean - mode) / np.sqrt(3.0)))


def _restarted_off_the_edge(prior, const, measurements, prob, start, ref, t):
    """``ref``, or the refinement restarted with the parameters it fitted to their prior
    box's edge started at the box's centre instead, whichever has the larger posterior:
    an edge is where a fit ends that a ridge of the posterior led there, or the box
    bounds the estimate (the result then says so)."""
    edge = {j: e for j, e in ref["objects"].items() if e["refined"] and e["at_edge"]}
    if not edge:
        return ref
    objects, c = start
    moved = dict(objects)
    for j, e in edge.items():
        lo, hi = prior.objects[j - 1].box()
        theta, std = moved.get(j, ((lo + hi) / 2, np.zeros(len(PARAMS))))
        theta = np.array(theta, dtype=float)
        for p in e["at_edge"]:
            col = COL["a" if p == "r" else p]
            theta[col] = 0.5 * (lo[col] + hi[col])
        moved[j] = (theta, std)
    again = refine(prior, const, measurements, prob, moved, c, t=t)
    return again if again["log_posterior"] > ref["log_posterior"] else ref


def _unreliable(e):
    """Why a refined object's estimate is not to be taken as one (empty: it is): the
    fit ended on its prior box's edge, where the box, not the data, holds it (the
    estimate is then the refined one, the best within the box, restarted off the edge
    once); or it could not explain most of the object's samples (more dropped than
    kept: the estimate is then the filter's own, its std covering the refined one)."""
    notes = []
    if e["at_edge"]:
        notes.append(f"the refinement ends at its prior box's edge in {', '.join(e['at_edge'])}: the box, not "
                     f"the data, bounds it (the best fit within the box is reported)")
    if e["n_dropped"] > e["n_samples"]:
        notes.append(f"{e['n_dropped']} of its {e['n_dropped'] + e['n_samples']} samples unexplained by the "
                     f"refined fit (the filter's own estimate is reported, its std covering the refined one)")
    return tuple(notes)


def _samples_excess(const, measurements, steps, obj, c):
    """-2 log L of each of ``steps`` for the object estimate ``obj`` with probe length
    c, beyond an ideal contact's (the reset's and the refinement's yardstick)."""
    args = _one_particle(obj.kind, obj.params)
    ll = np.array([log_lik(*args, np.array([c]), measurements[k], const)[0][0] for k in steps])
    return -2.0 * (ll - const.log_ideal_contact)


def _explains(prior, const, measurements, owned, objects, probe, ref):
    """Whether every refined object explains all its attributed samples about as well as
    the online estimate does (the refinement maximises their joint likelihood; one
    object may give a little, EXPLAIN_SLACK, to the shared probe length). Both under the
    refinement's likelihood, with the refined friction."""
    if not ref["probe_length"]["refined"]:
        return True
    vel = ref.get("velocities")
    c_ref = ref["probe_length"]["mean"]
    for e in ref["objects"].values():
        o = next((o for o in objects if o.name == e["name"]), None)
        if o is None or not e["refined"]:
            continue
        steps = owned[prior.names.index(e["name"])]
        if not steps.size:
            continue
        mu = e["friction"]["mean"]
        if (samples_log_lik(prior, const, measurements, steps, e["name"], e["params"], c_ref, mu, vel)
                < samples_log_lik(prior, const, measurements, steps, o.name, o.params, probe.mean, mu, vel)
                - EXPLAIN_SLACK):
            return False
    return True


def refine_environment(prior, const, measurements, prob, objects, probe, t=None):
    """The batch refinement of the filter's online environment model (``objects``, the
    ``ObjectEstimate``s, and ``probe``): ``(objects, probe, summary, seconds)``, the
    refined estimates, each with the filter's own under ``online``, and a summary of the
    fit (``widened``: the parameters whose std the online mean widened,
    ``_unimodal_std``)."""
    listed = {o.name for o in objects}
    prob = np.where([n in listed for n in prior.names], prob, 0.0)  # the objects the filter reports
    start = start_from_environment(prior, objects, probe)
    owned = attribute(prob, prior.names)
    for o in objects:  # the samples the online estimate cannot explain are not the object's ...
        j = prior.names.index(o.name)
        bad = owned[j][_samples_excess(const, measurements, owned[j], o, probe.mean) > RefineConfig.outlier_chi2]
        if bad.size <= UNEXPLAINED_MAX * owned[j].size:  # ... unless it is the estimate that is off
            prob[bad, j] = 0.0
    owned = attribute(prob, prior.names)
    ref = refine(prior, const, measurements, prob, *start, t=t)
    if not _explains(prior, const, measurements, owned, objects, probe, ref):
        # Dropping outliers can drop a stretch the online estimate explains, and the fit
        # then slides off: fit every attributed sample, and keep it only if it explains them.
        ref = refine(prior, const, measurements, prob, *start, RefineConfig(outlier_rounds=0), t=t)
        if not _explains(prior, const, measurements, owned, objects, probe, ref):
            ref = {**ref, "objects": {}, "probe_length": {**ref["probe_length"], "refined": False}}
    ref = _restarted_off_the_edge(prior, const, measurements, prob, start, ref, t)
    by_name = {e["name"]: e for e in ref["objects"].values()}
    out, widened = [], {}
    for o in objects:
        e = by_name.get(o.name)
        online = Estimate(o.params, o.std)
        if e is None or not e["refined"]:
            out.append(ObjectEstimate(o.name, o.kind, o.params, o.std, online=online))
            continue
        friction = {k: e["friction"][k] for k in ("mean", "std")}
        notes = _unreliable(e)
        if e["n_dropped"] > e["n_samples"]:  # the fit explains few of them: the filter's own estimate,
            std = {p: _unimodal_std(s, o.params[p], e["params"][p]) for p, s in o.std.items()}  # widened
            out.append(ObjectEstimate(o.name, o.kind, o.params, std, online=online, friction=friction,
                                      reliable=False, notes=notes))
            continue
        std = {p: _unimodal_std(s, e["params"][p], o.params[p]) for p, s in e["std"].items()}
        if any(std[p] > e["std"][p] for p in std):
            widened[o.name] = [p for p in std if std[p] > e["std"][p]]
        out.append(ObjectEstimate(o.name, o.kind, e["params"], std, online=online, friction=friction,
                                  reliable=not notes, notes=notes))
    pl = ref["probe_length"]
    online_c = ProbeEstimate(probe.mean, probe.std)
    if pl["refined"]:
        probe_out = ProbeEstimate(pl["mean"], _unimodal_std(pl["std"], pl["mean"], probe.mean), online_c)
        if probe_out.std > pl["std"]:
            widened["probe_length"] = ["c"]
    else:
        probe_out = ProbeEstimate(probe.mean, probe.std, online_c)
    summary = {"iterations": ref["iterations"], "converged": ref["converged"], "widened": widened,
               "samples": {e["name"]: e["n_samples"] for e in ref["objects"].values()},
               "dropped": {e["name"]: e["n_dropped"] for e in ref["objects"].values()},
               "at_edge": {e["name"]: list(e["at_edge"]) for e in ref["objects"].values() if e["at_edge"]},
               "friction": {e["name"]: {k: e["friction"][k] for k in ("mean", "std", "at_edge")}
                            for e in ref["objects"].values() if e["friction"]["fitted"]},
               "friction_model": ref.get("friction_model", "cone"),
               "contact_sigmas": {e["name"]: e["contact_sigmas"] for e in ref["objects"].values() if e["refined"]},
               "spread": {k: v for k, v in ref.get("spread", {"method": "none"}).items()
                          if k != "seconds"}}  # (the file stays reproducible)
    if pl["at_edge"]:
        summary["at_edge"]["probe_length"] = ["c"]
    return tuple(out), probe_out, summary, ref["seconds"]
