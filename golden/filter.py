"""The hybrid particle filter (eqs. 22-26) with an environment memory.

A particle is (O, theta, c): the object it hypothesises (0 = no contact), the object's 9
parameters (kinds.PARAMS; only the kind's own ones move) and the probe length c. One step:

1. Prediction (eq. 24). The objects are static and the discrete state jumps: a fixed
   fraction ``eps`` of the predictive mass comes from P_init, the lightest ``eps * N``
   particles being replaced by fresh draws (a defensive mixture, the principled form of
   the paper's reset), so no object class dies out for good.
2. Consistency test (eq. 25) on the predictive likelihood, in the log domain:
   log p(z_k | z_1..k-1) = logsumexp(log w + log L). Below log T2 every particle is
   redrawn from P_init. T2 is the density of an ideal contact measurement (r_t = 0,
   e = 0) times exp(-reset_chi2 / 2): a chi-square excess of ``reset_chi2`` (default 40)
   over a perfect fit of the 7 measured dimensions means no hypothesis explains z_k.
3. Correction (eq. 26) in log weights; P(O_k = j) = the weight of class j.
4. Resampling when ESS < N / 2, then Liu-West kernel shrinkage per class (the move step):
   theta <- a theta + (1 - a) mean + N(0, h^2 cov), a = (3d - 1) / (2d), h^2 = 1 - a^2.
   It keeps the class's mean and covariance, so the reported spread stays honest, while
   the jitter restores the distinct values that resampling of static parameters removes.

Environment memory (beyond the paper): while object j is the most probable one (p > 1/2
for ``touch_steps`` steps) its class's weighted mean and covariance of (theta_j, c) are
kept. P_init is built from it: c from the latest c posterior, theta_j from j's memory
conditioned on c (with a share of the uniform prior, for robustness), so a reset does not
forget a touched object, a second visit starts from (and refines) the first, and the
result lists every touched object.
"""
from dataclasses import dataclass, field

import numpy as np

from .frames import euler_to_R
from .kinds import COL, KINDS, shape_terms
from .likelihood import Constants, Measurement, log_lik
from .prior import NO_CONTACT, Prior
from .resample import RESAMPLERS


@dataclass(frozen=True)
class FilterConfig:
    particles: int = 20000
    resample_threshold: float = 0.5  # resample when ESS < threshold * N
    resampler: str = "systematic"
    discount: float = 0.95  # Liu-West d
    eps: float = 0.02  # predictive share of P_init per step (class switching)
    reset_chi2: float = 40.0  # T2 as a chi-square excess over an ideal contact
    memory_share: float = 0.8  # share of a touched object's P_init from its memory
    memory_inflation: float = 1.5  # std factor on the memory when it is drawn from
    touch_steps: int = 10  # steps as the most probable object before it counts as touched
    jitter_floor: dict = field(default_factory=lambda: {"pos": 2e-5, "ang": 2e-4})

    def __post_init__(self):
        if self.particles < 10:
            raise ValueError(f"particles must be at least 10, got {self.particles}")
        if self.resampler not in RESAMPLERS:
            raise ValueError(f"unknown resampler {self.resampler!r}; one of {sorted(RESAMPLERS)}")
        if not 0.5 < self.discount < 1.0:
            raise ValueError(f"discount must lie in (0.5, 1), got {self.discount}")
        if not 0.0 < self.eps < 0.5:
            raise ValueError(f"eps must lie in (0, 0.5), got {self.eps}")


@dataclass
class Memory:
    """Gaussian summary of a touched object's posterior over (theta_active, c)."""
    mean: np.ndarray
    cov: np.ndarray


def _logsumexp(x):
    m = np.max(x)
    if not np.isfinite(m):
        return m
    return m + np.log(np.sum(np.exp(x - m)))


class ParticleFilter:
    """The filter over one prior; ``step(meas)`` returns P(O_k = j) for ``prior.names``."""

    def __init__(self, prior: Prior, config: FilterConfig = FilterConfig(), seed: int = 0):
        self.prior, self.config = prior, config
        self.rng = np.random.default_rng(seed)
        self.const = Constants.from_noise(prior.noise)
        self.names = prior.names
        self.n_obj = len(prior.objects)
        kinds = [KINDS[o.kind] for o in prior.objects]
        self.kind_of = np.array([-1] + [k.code for k in kinds], dtype=np.int64)
        self.cols = [None] + [np.array(k.columns) for k in kinds]
        boxes = [o.box() for o in prior.objects]
        self.lo = np.array([np.zeros(9)] + [b[0] for b in boxes])
        self.hi = np.array([np.zeros(9)] + [b[1] for b in boxes])
        self.c_box = np.array(prior.probe_length, dtype=float)
        # Shape columns that mirror column a (sphere: a=b=c; cylinder: c=a).
        self.mirror = [None] + [[COL[s] for s in k.semi if COL[s] != COL["a"]] if k.semi[0] == "a"
                                and not k.is_plane else [] for k in kinds]
        self.memory = [None] * (self.n_obj + 1)
        self.c_memory = None  # (mean, var) of the latest probe-length posterior
        self.streak = np.zeros(self.n_obj + 1, dtype=np.int64)
        d = config.discount
        self.lw_a = (3 * d - 1) / (2 * d)
        self.lw_h = np.sqrt(1 - self.lw_a**2)
        self.log_t2 = self.const.log_norm_contact + self.const.log_p_phi \
            + 0.5 * np.log(2 * np.pi / self.const.k_f) - 0.5 * config.reset_chi2
        self.stats = {"resets": 0, "resamples": 0, "faults": 0, "flagged": 0}
        n = config.particles
        self.obj = np.empty(n, dtype=np.int64)
        self.theta = np.zeros((n, 9))
        self.c = np.empty(n)
        self._draw_init(np.arange(n))
        self.logw = np.full(n, -np.log(n))

    # -- P_init ---------------------------------------------------------------------
    def _draw_init(self, rows):
        """Redraw ``rows`` from P_init: a uniform object class, c, then theta | c."""
        rng, n = self.rng, rows.size
        obj = rng.integers(0, self.n_obj + 1, n)
        c = rng.uniform(self.c_box[0], self.c_box[1], n)
        if self.c_memory is not None:
            use = rng.random(n) < self.config.memory_share
            mu, var = self.c_memory
            c[use] = mu + self.config.memory_inflation * np.sqrt(var) * rng.standard_normal(use.sum())
        c = np.clip(c, self.c_box[0], self.c_box[1])
        theta = np.zeros((n, 9))
        for j in range(1, self.n_obj + 1):
            sel = np.flatnonzero(obj == j)
            if not sel.size:
                continue
            theta[sel] = rng.uniform(self.lo[j], self.hi[j], (sel.size, 9))
            mem = self.memory[j]
            if mem is not None:
                use = sel[rng.random(sel.size) < self.config.memory_share]
                theta[np.ix_(use, self.cols[j])] = self._conditional(mem, c[use])
            theta[sel] = np.clip(theta[sel], self.lo[j], self.hi[j])
        self.obj[rows], self.theta[rows], self.c[rows] = obj, theta, c
        self._mirror(rows)
        self._geometry(rows)

    def _conditional(self, mem, c):
        """Draw theta_active | c from a memory's Gaussian, inflated."""
        mu, S = mem.mean, mem.cov * self.config.memory_inflation**2
        s_tc, s_cc = S[:-1, -1], S[-1, -1]
        mean = mu[:-1] + np.outer(c - mu[-1], s_tc / s_cc)
        cov = S[:-1, :-1] - np.outer(s_tc, s_tc) / s_cc
        L = np.linalg.cholesky(cov + 1e-18 * np.eye(cov.shape[0]))
        return mean + self.rng.standard_normal((c.size, cov.shape[0])) @ L.T

    def _mirror(self, rows):
        for j in range(1, self.n_obj + 1):
            if self.mirror[j]:
                sel = rows[self.obj[rows] == j]
                self.theta[np.ix_(sel, self.mirror[j])] = self.theta[sel, COL["a"], None]

    def _geometry(self, rows=None):
        """Per-particle rotation, position and shape terms, from theta (the host's part
        of the datapath: computed when parameters change, not per measurement)."""
        if rows is None or not hasattr(self, "R_e"):
            n = self.obj.size
            self.kind = np.empty(n, dtype=np.int64)
            self.R_e = np.empty((n, 3, 3))
            self.l = np.empty((n, 3))
            self.delta = np.empty(n)
            rows = np.arange(n)
        th = self.theta[rows]
        self.kind[rows] = self.kind_of[self.obj[rows]]
        self.R_e[rows] = euler_to_R(th[:, 3], th[:, 4], th[:, 5])
        self.l[rows], self.delta[rows] = shape_terms(self.kind[rows], th)
        self.p_e = self.theta[:, :3]

    # -- one step -------------------------------------------------------------------
    def step(self, meas: Measurement):
        cfg, n = self.config, self.obj.size
        # 1. prediction: the lightest eps*N particles become P_init draws of mass eps.
        n_new = max(1, int(round(cfg.eps * n)))
        rows = np.argpartition(self.logw, n_new)[:n_new]
        self._draw_init(rows)
        self.logw += np.log1p(-cfg.eps) - _logsumexp(np.delete(self.logw, rows))
        self.logw[rows] = np.log(cfg.eps / n_new)
        # 2. consistency (eq. 25)
        ll, flags = log_lik(self.kind, self.R_e, self.p_e, self.l, self.delta, self.c,
                            meas, self.const)
        log_pred = _logsumexp(self.logw + ll)
        if not log_pred >= self.log_t2:
            self.stats["resets"] += 1
            self._draw_init(np.arange(n))
            self.logw[:] = -np.log(n)
            ll, flags = log_lik(self.kind, self.R_e, self.p_e, self.l, self.delta, self.c,
                                meas, self.const)
        self.stats["flagged"] += int(np.count_nonzero(flags))
        # 3. correction (eq. 26)
        lw = self.logw + ll
        total = _logsumexp(lw)
        if not np.isfinite(total):  # every weight underflowed: count it, keep the prior
            self.stats["faults"] += 1
            self.logw[:] = -np.log(n)
        else:
            self.logw = lw - total
        w = np.exp(self.logw)
        prob = np.bincount(self.obj, weights=w, minlength=self.n_obj + 1)
        prob /= prob.sum()
        self._remember(prob, w)
        # 4. resampling and the move step
        if 1.0 / np.sum(w * w) < cfg.resample_threshold * n:
            self._resample(w)
        return prob, log_pred

    # -- memory ---------------------------------------------------------------------
    def _class_moments(self, j, w):
        sel = np.flatnonzero(self.obj == j)
        x = np.column_stack([self.theta[np.ix_(sel, self.cols[j])], self.c[sel]])
        wj = w[sel]
        wj = wj / wj.sum()
        mean = wj @ x
        dx = x - mean
        return sel, x, mean, (dx * wj[:, None]).T @ dx

    def _remember(self, prob, w):
        top = int(np.argmax(prob))
        self.streak[np.arange(self.n_obj + 1) != top] = 0
        if top == 0 or prob[top] <= 0.5:
            self.streak[top] = 0
            return
        self.streak[top] += 1
        if self.streak[top] < self.config.touch_steps:
            return
        _, _, mean, cov = self._class_moments(top, w)
        floor = np.array([self._floor(col) for col in self.cols[top]] + [self._floor(-1)])
        cov = cov + np.diag(floor**2)
        self.memory[top] = Memory(mean, cov)
        self.c_memory = (mean[-1], cov[-1, -1])

    def _floor(self, col):
        return self.config.jitter_floor["ang" if 3 <= col <= 5 else "pos"]

    # -- resampling -----------------------------------------------------------------
    def _resample(self, w):
        self.stats["resamples"] += 1
        moments = {}
        for j in range(1, self.n_obj + 1):
            if np.any(self.obj == j) and w[self.obj == j].sum() > 0:
                moments[j] = self._class_moments(j, w)[2:]
        idx = RESAMPLERS[self.config.resampler](w, self.rng)
        self.obj, self.theta, self.c = self.obj[idx], self.theta[idx], self.c[idx]
        self.logw = np.full(self.obj.size, -np.log(self.obj.size))
        a, h = self.lw_a, self.lw_h
        for j, (mean, cov) in moments.items():
            sel = np.flatnonzero(self.obj == j)
            if not sel.size:
                continue
            floor = np.array([self._floor(col) for col in self.cols[j]] + [self._floor(-1)])
            L = np.linalg.cholesky(cov + np.diag(floor**2))
            x = np.column_stack([self.theta[np.ix_(sel, self.cols[j])], self.c[sel]])
            x = a * x + (1 - a) * mean + h * self.rng.standard_normal(x.shape) @ L.T
            lo = np.append(self.lo[j, self.cols[j]], self.c_box[0])
            hi = np.append(self.hi[j, self.cols[j]], self.c_box[1])
            x = np.clip(x, lo, hi)
            self.theta[np.ix_(sel, self.cols[j])] = x[:, :-1]
            self.c[sel] = x[:, -1]
        self._mirror(np.arange(self.obj.size))
        self._geometry()

    # -- the environment model --------------------------------------------------------
    def environment(self):
        """Every touched object with its estimate and standard deviations, and the probe
        length: the ``objects`` and ``probe_length`` of the result file."""
        objects = []
        for j, o in enumerate(self.prior.objects, start=1):
            mem = self.memory[j]
            if mem is None:
                continue
            std = np.sqrt(np.diag(mem.cov))
            names = KINDS[o.kind].params
            objects.append({"name": o.name, "kind": o.kind,
                            "params": {p: float(v) for p, v in zip(names, mem.mean[:-1])},
                            "std": {p: float(v) for p, v in zip(names, std[:-1])}})
        if self.c_memory is not None:
            c_mean, c_std = self.c_memory[0], np.sqrt(self.c_memory[1])
        else:
            c_mean, c_std = float(np.mean(self.c)), float(np.std(self.c))
        return objects, {"mean": float(c_mean), "std": float(c_std)}


def run(prior, t, p, q, wrench, config=FilterConfig(), seed=0, progress=None):
    """Filter a whole demonstration; returns the result dict of INTERFACES.md (plus a
    ``stats`` entry). ``progress(k, T)`` is called now and then on long runs."""
    pf = ParticleFilter(prior, config, seed)
    T = len(t)
    prob = np.empty((T, len(pf.names)))
    for k in range(T):
        prob[k], _ = pf.step(Measurement.from_sample(p[k], q[k], wrench[k]))
        if progress is not None and (k % 100 == 0 or k == T - 1):
            progress(k + 1, T)
    objects, probe = pf.environment()
    names = pf.names
    return {
        "names": names,
        "t": [float(x) for x in t],
        "prob": [[float(x) for x in row] for row in prob],
        "map": [names[i] for i in np.argmax(prob, axis=1)],
        "objects": objects,
        "probe_length": probe,
        "particles": config.particles,
        "seed": seed,
        "stats": dict(pf.stats),
    }


__all__ = ["FilterConfig", "ParticleFilter", "run", "NO_CONTACT"]
