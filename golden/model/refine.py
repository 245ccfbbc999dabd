"""Batch refinement of the environment model after a demonstration (beyond the paper).

Online, the filter sees each object only through its latest episode (a thinned history)
and a Gaussian memory. Afterwards every contact sample is at hand, so this maximises the
joint posterior of the probe length c and every touched object's active parameters over
the samples S_j the filter attributes to each object:

    log P(x) = sum_j sum_{h in S_j} w_h log L(z_h | theta_j, c) + log prior,
    x = (theta_1_active, ..., theta_J_active, c),

with the filter's own likelihood (``log_lik_sum``) and the prior uniform on each object's
box and on c's box (so inside the box only the likelihood moves).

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
object explains (mislabelled, or a pull at touch-down) are dropped and the fit redone.
"""
import time
from dataclasses import dataclass

import numpy as np

from .kinds import COL, KINDS, PARAMS, geometry
from .likelihood import Batch, Constants, log_lik, log_lik_sum
from .prior import Prior


@dataclass(frozen=True)
class RefineConfig:
    min_prob: float = 0.9  # a step belongs to object j when the filter's P(O=j) >= this
    max_samples: int = 1500  # per object, thinned evenly (weights = the stride) beyond this
    max_iter: int = 50  # Hessian evaluations per fit
    outlier_chi2: float = 25.0  # drop samples whose -2 log L exceeds an ideal contact's by more, refit
    outlier_rounds: int = 4  # at most this many drop-and-refit rounds (gross outliers first)
    fd_step: float = 0.2  # finite-difference step, in units of the current std
    rtol: float = 1e-9  # converged: relative decrease of -log P below this
    step_tol: float = 1e-3  # converged: a step below this many std (Mahalanobis, Laplace covariance)


def attribute(prob, names, min_prob=RefineConfig.min_prob):
    """Object index j (1-based as in ``prior.names``) -> the step indices it owns, the
    steps where the filter's P(O_k = j) >= ``min_prob``."""
    prob = np.asarray(prob, dtype=float)
    return {j: np.flatnonzero(prob[:, j] >= min_prob) for j in range(1, len(names))}


def start_from_environment(prior: Prior, objects, probe_length):
    """``refine``'s (start_objects, start_c) from ``ParticleFilter.environment()``'s
    (objects, probe_length), or from a result file's entries of those names."""
    index = {name: j for j, name in enumerate(prior.names)}
    start = {}
    for o in objects:
        theta, std = np.zeros(len(PARAMS)), np.zeros(len(PARAMS))
        for p, v in o["params"].items():
            col = COL["a" if p == "r" else p]
            theta[col], std[col] = v, o["std"][p]
        start[index[o["name"]]] = (theta, std)
    return start, (float(probe_length["mean"]), float(probe_length["std"]))


@dataclass
class _Object:
    """One object's share of the problem: its samples and its active columns."""
    j: int
    cols: np.ndarray  # active columns of PARAMS
    lo: np.ndarray  # their box
    hi: np.ndarray
    base: np.ndarray  # (9,) row: the active columns at the current estimate, the held at their value
    code: int
    steps: np.ndarray  # the step indices used
    meas: list
    batch: Batch
    weight: float
    at: np.ndarray = None  # indices of (theta_active, c) in the joint vector

    def geometry(self, Y):
        """Rows Y (P, d + 1) = (theta_active, c) -> log_lik_sum's particle arguments."""
        theta = np.repeat(self.base[None], Y.shape[0], axis=0)
        theta[:, self.cols] = Y[:, :-1]
        return geometry(np.full(Y.shape[0], self.code, dtype=np.int64), theta) + (np.ascontiguousarray(Y[:, -1]),)

    def nll(self, Y, const):
        """-sum_h w_h log L(z_h | row) for every row of Y."""
        return -log_lik_sum(*self.geometry(Y), self.batch, const)

    def sample_ll(self, y, const):
        """log L(z_h | y) of each sample (H,), unweighted."""
        args = self.geometry(y[None])
        return np.array([log_lik(*args, m, const)[0][0] for m in self.meas])


def _stencil(m):
    """Central-difference points (2 m^2 + 1, m) in step units: 0, +-e_i, and the four
    (+-e_i, +-e_k) corners of every pair i < k."""
    eye = np.eye(m)
    iu, ku = np.triu_indices(m, 1)
    a, b = eye[iu], eye[ku]
    return np.vstack([np.zeros((1, m)), eye, -eye, a + b, a - b, -a + b, -a - b]), iu, ku


def _derivatives(obj, y, h, const):
    """f, gradient and Hessian of obj's -log L at y (m,) by central differences with
    steps h (m,), all points in one log_lik_sum call."""
    m = y.size
    S, iu, ku = _stencil(m)
    for _ in range(4):  # a non-finite point (degenerate normal): smaller steps
        v = obj.nll(y + S * h, const)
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
    """The joint vector x = (theta_1_active, ..., theta_J_active, c) over ``objs``."""

    def __init__(self, objs, c_box, const):
        self.objs, self.const = objs, const
        off = 0
        for o in objs:
            d = o.cols.size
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
        return sum(float(o.nll(x[o.at][None], self.const)[0]) for o in self.objs)

    def derivatives(self, x, s, cfg):
        """Joint f, gradient and Hessian (the arrow: object blocks joined through c)."""
        f, g, H = 0.0, np.zeros(self.n), np.zeros((self.n, self.n))
        for o in self.objs:
            h = np.maximum(cfg.fd_step * s[o.at], 1e-7)
            fj, gj, Hj = _derivatives(o, x[o.at], h, self.const)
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


def _edge(x, lo, hi):
    return np.minimum(x - lo, hi - x) <= 1e-9 * (hi - lo)


def refine(prior: Prior, const: Constants, measurements, prob, start_objects, start_c,
           config: RefineConfig = RefineConfig()):
    """Maximise the joint posterior of c and every touched object's active parameters.

    ``measurements``: one Measurement per step; ``prob`` (T, 1 + n_obj): the filter's
    P(O_k = j); ``start_objects``: {j: (theta_row (9,), std_row (9,))}, the online estimate
    of object j (1-based as in ``prior.names``; ``start_from_environment`` builds it);
    ``start_c``: (mean, std) of the probe length. A std of 0 (or missing object) means
    unknown: the scale is then taken from the prior box.

    Returns a dict:
      ``objects``: {j: {name, kind, refined, columns (active PARAMS names), x, x_std,
        cov ((d+1, d+1) over (x, c)), params, std (prior-file names, as ``environment()``),
        at_edge (names fitted to the box edge), n_samples, n_dropped, dropped_steps}};
        an object with fewer than d + 1 samples keeps its online estimate (refined False);
      ``probe_length``: {mean, std, at_edge, refined};
      ``labels``, ``cov``: the joint vector's (j, name) labels and its Laplace covariance;
      ``iterations``, ``fits``, ``converged``, ``log_posterior``, ``seconds``.
    """
    t0 = time.perf_counter()
    if len(measurements) != len(prob):
        raise ValueError(f"{len(measurements)} measurements but {len(prob)} rows of prob")
    owned = attribute(prob, prior.names, config.min_prob)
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
        if steps.size < cols.size + 1:
            continue  # too few samples: the online estimate stays
        # Thinned evenly beyond max_samples, each kept sample standing for `stride` steps.
        stride = max(1.0, steps.size / config.max_samples)
        steps = steps[np.round(np.linspace(0, steps.size - 1, min(steps.size, config.max_samples))).astype(int)]
        meas = [measurements[k] for k in steps]
        objs.append(_Object(j, cols, lo9[cols], hi9[cols], theta, kind.code, steps, meas,
                            Batch.stack(meas, np.full(steps.size, stride), const), stride))

    iterations, fits, converged, problem = 0, 0, False, None
    x = np.array([c_start[0]])
    for rnd in range(config.outlier_rounds + 1):
        if not objs:
            break
        problem = _Problem(objs, c_box, const)
        x0, s = np.empty(problem.n), np.empty(problem.n)
        for o in objs:  # the start, then the previous fit's optimum
            x0[o.at[:-1]], s[o.at[:-1]] = o.base[o.cols], info[o.j]["std"][o.cols]
        x0[-1], s[-1] = x[-1], c_start[1]
        s = np.where(np.isfinite(s) & (s > 0), s, 5e-3 * problem.w)  # unknown: fd steps 1e-3 of the box
        x, f, H, it, converged = _fit(problem, np.clip(x0, problem.lo, problem.hi), s, config)
        iterations, fits = iterations + it, fits + 1
        for o in objs:
            o.base = o.base.copy()
            o.base[o.cols] = x[o.at[:-1]]
        if rnd == config.outlier_rounds or not _drop_outliers(objs, x, info, const, config):
            break
        for o in objs:
            info[o.j]["n_samples"] = int(o.steps.size)
        objs = [o for o in objs if o.steps.size >= o.cols.size + 1]

    refined = {o.j: o for o in objs}
    if objs:
        Sigma, edge = problem.laplace(H), _edge(x, problem.lo, problem.hi)
        log_post = -f - float(np.sum(np.log(problem.w)))  # the uniform prior's density
        probe = dict(mean=float(x[-1]), std=float(np.sqrt(Sigma[-1, -1])), at_edge=bool(edge[-1]), refined=True)
    else:
        Sigma, log_post = np.zeros((0, 0)), float("nan")
        probe = dict(mean=c_start[0], std=c_start[1], at_edge=False, refined=False)
    out, labels = {}, []
    for j, d in info.items():
        kind, cols = d["kind"], d["cols"]
        names = tuple(PARAMS[c] for c in cols)
        entry = dict(name=d["name"], kind=kind.name, refined=j in refined, columns=names,
                     n_samples=d["n_samples"], n_dropped=int(d["dropped"].size), dropped_steps=d["dropped"])
        if j in refined:
            o = refined[j]
            xj, cov = x[o.at[:-1]], Sigma[np.ix_(o.at, o.at)]
            std = np.sqrt(np.diag(cov))[:-1]
            entry.update(at_edge=tuple(n for n, e in zip(names, edge[o.at[:-1]]) if e), n_samples=int(o.steps.size))
            labels += [(j, n) for n in names]
        else:  # too few samples: the online estimate
            xj, std = d["start"][cols], d["std"][cols]
            cov = np.diag(np.append(std, c_start[1]) ** 2)
            entry.update(at_edge=())
        val = dict(zip(cols, zip(xj, std)))
        row = [val.get(c, (d["lo9"][c], 0.0)) for c in kind.columns]  # held ones at their value
        entry.update(x=xj, x_std=std, cov=cov, params={p: float(v) for p, (v, _) in zip(kind.params, row)},
                     std={p: float(sd) for p, (_, sd) in zip(kind.params, row)})
        out[j] = entry
    if objs:
        labels.append((0, "c"))
    return {"objects": out, "probe_length": probe, "labels": labels, "cov": Sigma,
            "iterations": iterations, "fits": fits, "converged": bool(converged),
            "log_posterior": float(log_post), "seconds": time.perf_counter() - t0}


def _drop_outliers(objs, x, info, const, cfg):
    """Drop the samples whose -2 log L at x exceeds an ideal contact's by more than
    outlier_chi2; True if any went. A gross outlier drags the fit, so that good samples
    exceed the limit too: only the worst go first (above a tenth of the worst excess),
    the refit then shows which others remain."""
    excess = [2.0 * (const.log_ideal_contact - o.sample_ll(x[o.at], const)) for o in objs]
    worst = max(float(np.max(np.nan_to_num(e, nan=np.inf))) for e in excess)
    if not worst > cfg.outlier_chi2:
        return False
    limit = max(cfg.outlier_chi2, worst / 10.0)
    for o, e in zip(objs, excess):
        bad = ~(e <= limit)
        if bad.any():
            d = info[o.j]
            d["dropped"] = np.sort(np.append(d["dropped"], o.steps[bad]))
            o.steps, o.meas = o.steps[~bad], [m for m, b in zip(o.meas, bad) if not b]
            o.batch = Batch.stack(o.meas, np.full(o.steps.size, o.weight), const)
    return True
