"""The hybrid particle filter (eqs. 22-26) with an environment memory.

A particle is (O, theta, c): the object it hypothesises (0 = no contact), the object's 9
parameters (kinds.PARAMS; only the kind's own ones move) and the probe length c. One step:

1. Prediction (eq. 24). The objects are static and the discrete state jumps: with
   probability ``eps`` the probe moves to another object, whose parameters are drawn
   from P_init. The lightest ``eps * N`` particles are replaced by such draws, an equal
   number per class, carrying the mass that jumps into their class, eps (1 - p_j) / M.
   So no class dies out for good, and the current object is not diluted by its prior.
2. Consistency test (eq. 25) on the predictive likelihood, in the log domain:
   log p(z_k | z_1..k-1) = logsumexp(log w + log L). Below log T2 every particle is
   redrawn from P_init. T2 is the density of an ideal contact measurement (r_t = 0,
   e = 0) times exp(-reset_chi2 / 2): a chi-square excess of ``reset_chi2`` (default 40)
   over a perfect fit of the 7 measured dimensions means no hypothesis explains z_k.
3. Correction (eq. 26) in log weights; P(O_k = j) = the weight of class j.
4. Resampling when ESS < N / 2, then a move step against impoverishment (static
   parameters lose distinct values at every resampling):
   - the current object (the episode's class, see below) gets resample-move
     (Gilks-Berzuini): ``mcmc_steps`` random-walk Metropolis steps per particle on
     its exact posterior, P_init(theta, c) times the likelihood of the episode's
     measurements (thinned to at most ``history`` of them, each standing for the steps
     it skips). It leaves that posterior invariant, so the spread stays honest;
     Liu-West kernel shrinkage alone drifted several sigma off and over-concentrated
     on the demonstration's plane (probe length and tilt trade off along a ridge);
   - every other class gets Liu-West shrinkage (a = (3d - 1) / (2d), h^2 = 1 - a^2),
     cheap and enough for particles that only wait to be needed.

An episode starts when an object becomes the most probable with p > 1/2, and holds the
measurements since its particles were born (the last step its probability was
negligible, the last reset or the last commit to its memory; at most the last 64 steps
before the start). Its prior is P_init as the memories held at its start.

Environment memory (beyond the paper): after each resample-move of an episode at least
``touch_steps`` long whose object has p >= 0.9, the class's mean and covariance of
(theta_j, c) are the episode's snapshot; when the probe leaves the object the snapshot
becomes the object's memory (a reset, the evidence contradicting the episode, discards
it). P_init is built from the memories: c from the latest c posterior (the probe belongs
to the tool: its estimate carries over from object to object, which also stops an object
from explaining another one's contact with a wrong probe length), then theta_j from j's
memory conditioned on c (a touched object is where it was seen; an untouched one
anywhere in its prior box). So a reset does not forget a touched object, a second visit
starts from (and refines) the first, and the result lists every touched object.
"""
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from .frames import euler_to_R
from .kinds import KINDS, shape_terms
from .likelihood import Batch, Constants, Measurement, log_lik, log_lik_sum
from .prior import NO_CONTACT, Prior
from .resample import RESAMPLERS

NEGLIGIBLE = 0.01  # a class below this probability holds no episode's particles
TOUCHED = 0.9  # an episode's class this probable updates its object's memory
KEPT, THINNED = 1, 2  # what Episode.add did with a measurement


class ConfigError(ValueError):
    """A filter setting that cannot work (named in the message)."""


@dataclass(frozen=True)
class FilterConfig:
    particles: int = 20000
    resample_threshold: float = 0.5  # resample when ESS < threshold * N
    resampler: str = "systematic"
    discount: float = 0.95  # Liu-West d
    eps: float = 0.02  # probability per step that the probe moves to another object
    reset_chi2: float = 40.0  # T2 as a chi-square excess over an ideal contact
    touch_steps: int = 10  # episode steps before an object counts as touched
    mcmc_steps: int = 2  # Metropolis steps per resample-move
    history: int = 32  # at most this many episode measurements in the move's target
    jitter_floor: dict = field(default_factory=lambda: {"pos": 2e-5, "ang": 2e-4})

    def __post_init__(self):
        if self.particles < 10:
            raise ConfigError(f"particles must be at least 10, got {self.particles}")
        if self.resampler not in RESAMPLERS:
            raise ConfigError(f"unknown resampler {self.resampler!r}; one of {sorted(RESAMPLERS)}")
        if not 0.5 < self.discount < 1.0:
            raise ConfigError(f"discount must lie in (0.5, 1), got {self.discount}")
        if not 0.0 < self.eps < 0.5:
            raise ConfigError(f"eps must lie in (0, 0.5), got {self.eps}")


@dataclass
class ObjectMemory:
    """Gaussian summary of a touched object's posterior over (theta_active, c)."""
    mean: np.ndarray
    cov: np.ndarray


@dataclass
class Episode:
    """The current object's measurements since its particles were born, thinned by
    doubling the stride. Its prior is P_init as the memories held at its start: they
    change only when an episode ends."""
    cls: int
    meas: list
    stride: int = 1
    count: int = 0
    snapshot: ObjectMemory = None  # the latest moments, committed when the episode ends

    def add(self, meas, limit):
        """Append ``meas`` if the stride keeps it; returns KEPT, THINNED or None."""
        kept = None
        if self.count % self.stride == 0:
            self.meas.append(meas)
            kept = KEPT
            if len(self.meas) > limit:
                self.meas = self.meas[::2]
                self.stride *= 2
                kept = THINNED
        self.count += 1
        return kept


def _logsumexp(x):
    m = np.max(x)
    if not np.isfinite(m):
        return m
    return m + np.log(np.sum(np.exp(x - m)))


def _gauss_logpdf(x, mean, cov):
    """log N(x_i; mean_i, cov) for rows x (n, d), mean (n, d) or (d,)."""
    L = np.linalg.cholesky(cov)
    z = np.linalg.solve(L, (x - mean).T)
    return -0.5 * np.sum(z * z, axis=0) - np.sum(np.log(np.diag(L))) - 0.5 * x.shape[1] * np.log(2 * np.pi)


class ParticleFilter:
    """The filter over one prior; ``step(meas)`` returns P(O_k = j) for ``prior.names``."""

    def __init__(self, prior: Prior, config: FilterConfig = FilterConfig(), seed: int = 0,
                 backend=None):
        """``backend``: the likelihood (an object with ``log_lik`` and ``log_lik_sum``
        of ``golden.model.likelihood``'s signatures, e.g. ``golden.fixed.datapath.FixedModel``);
        None is the float model."""
        self.prior, self.config, self.backend = prior, config, backend
        self.rng = np.random.default_rng(seed)
        self.const = Constants.from_noise(prior.noise)
        self.names = prior.names
        self.n_obj = len(prior.objects)
        kinds = [KINDS[o.kind] for o in prior.objects]
        self.kind_of = np.array([-1] + [k.code for k in kinds], dtype=np.int64)
        boxes = [o.box() for o in prior.objects]
        self.lo = np.array([np.zeros(9)] + [b[0] for b in boxes])
        self.hi = np.array([np.zeros(9)] + [b[1] for b in boxes])
        # The columns that move: the kind's parameters whose prior box has a width (one
        # held at a value, [v, v] or left out, stays there).
        self.cols = [None] + [np.array([c for c in k.columns if self.hi[j, c] > self.lo[j, c]], dtype=np.int64)
                              for j, k in enumerate(kinds, start=1)]
        self.c_box = np.array(prior.probe_length, dtype=float)
        self.memory = [None] * (self.n_obj + 1)
        self.c_memory = None  # (mean, var) of the latest probe-length posterior
        self.episode = None
        self.recent = deque(maxlen=64)  # the last measurements, for a starting episode
        # Per class: the last step before its particles were born (its probability
        # negligible, a reset, or a commit to memory).
        self.last_low = np.full(self.n_obj + 1, -1, dtype=np.int64)
        self.k = 0
        d = config.discount
        self.lw_a = (3 * d - 1) / (2 * d)
        self.lw_h = np.sqrt(1 - self.lw_a**2)
        self.log_t2 = self.const.log_ideal_contact - 0.5 * config.reset_chi2
        self.stats = {"resets": 0, "resamples": 0, "moves": 0, "accepted": 0, "faults": 0,
                      "flagged": 0}
        n = config.particles
        self.n_new = (self.n_obj + 1) * max(1, int(round(config.eps * n / (self.n_obj + 1))))
        if 2 * self.n_new > n:
            raise ConfigError(f"{n} particles are too few for {self.n_obj} objects: each step "
                              f"redraws {self.n_new}; use at least {2 * self.n_new}")
        self.obj = np.empty(n, dtype=np.int64)
        self.theta = np.zeros((n, 9))
        self.c = np.empty(n)
        self.kind = np.empty(n, dtype=np.int64)
        self.R_e = np.empty((n, 3, 3))
        self.l = np.empty((n, 3))
        self.delta = np.empty(n)
        self.p_e = np.empty((n, 3))
        # Each particle's episode log-likelihood (the move's target without P_init),
        # kept up to date from the per-step values, and where it is valid.
        self.ep_ll = np.zeros(n)
        self.ep_ok = np.zeros(n, dtype=bool)
        self._draw_init(np.arange(n))
        self.logw = np.full(n, -np.log(n))

    # -- P_init ---------------------------------------------------------------------
    def _draw_init(self, rows, obj=None):
        """Redraw ``rows`` from P_init: an object class (uniform unless given), c, then
        theta | c."""
        rng, n = self.rng, rows.size
        if obj is None:
            obj = rng.integers(0, self.n_obj + 1, n)
        if self.c_memory is None:
            c = rng.uniform(self.c_box[0], self.c_box[1], n)
        else:  # the probe is the tool's, not an object's: its posterior carries over
            mu, var = self.c_memory
            c = np.clip(mu + np.sqrt(var) * rng.standard_normal(n),
                        self.c_box[0], self.c_box[1])
        theta = np.zeros((n, 9))
        for j in range(1, self.n_obj + 1):
            sel = np.flatnonzero(obj == j)
            if not sel.size:
                continue
            theta[sel] = rng.uniform(self.lo[j], self.hi[j], (sel.size, 9))
            mem = self.memory[j]
            if mem is not None:  # a touched object is where it was seen
                mean, cov = self._conditional(mem, c[sel])
                L = np.linalg.cholesky(cov)
                theta[np.ix_(sel, self.cols[j])] = mean + rng.standard_normal(mean.shape) @ L.T
            theta[sel] = np.clip(theta[sel], self.lo[j], self.hi[j])
        self.obj[rows], self.theta[rows], self.c[rows] = obj, theta, c
        self.ep_ok[rows] = False
        self._geometry(rows)

    def _conditional(self, mem, c):
        """Mean (n, d) and covariance (d, d) of theta_active | c under a memory."""
        mu, S = mem.mean, mem.cov
        s_tc, s_cc = S[:-1, -1], S[-1, -1]
        mean = mu[:-1] + np.outer(c - mu[-1], s_tc / s_cc)
        cov = S[:-1, :-1] - np.outer(s_tc, s_tc) / s_cc
        return mean, cov + 1e-18 * np.eye(cov.shape[0])

    def _init_logpdf(self, j, x):
        """log P_init of class j's (theta_active, c) rows x (n, d+1); -inf outside the
        prior box."""
        memory, c_memory = self.memory[j], self.c_memory
        lo = np.append(self.lo[j, self.cols[j]], self.c_box[0])
        hi = np.append(self.hi[j, self.cols[j]], self.c_box[1])
        inside = np.all((x >= lo) & (x <= hi), axis=1)
        c = x[:, -1]
        if c_memory is None:
            log_p = np.full(c.size, -np.log(self.c_box[1] - self.c_box[0]))
        else:
            log_p = _gauss_logpdf(c[:, None], np.array([c_memory[0]]), np.array([[c_memory[1]]]))
        if memory is None:
            width = hi[:-1] - lo[:-1]
            log_p = log_p - np.sum(np.log(np.where(width > 0, width, 1.0)))
        else:
            mean, cov = self._conditional(memory, c)
            log_p = log_p + _gauss_logpdf(x[:, :-1], mean, cov)
        return np.where(inside, log_p, -np.inf)

    def _geometry(self, rows):
        """Per-particle rotation, position and shape terms, from theta (the host's part
        of the datapath: computed when parameters change, not per measurement)."""
        th = self.theta[rows]
        self.kind[rows] = self.kind_of[self.obj[rows]]
        self.R_e[rows] = euler_to_R(th[:, 3], th[:, 4], th[:, 5])
        self.l[rows], self.delta[rows] = shape_terms(self.kind[rows], th)
        self.p_e[rows] = th[:, :3]

    # -- one step -------------------------------------------------------------------
    def step(self, meas: Measurement):
        cfg, n = self.config, self.obj.size
        # 1. prediction: a particle jumps to another object with probability eps; the
        # fresh draws of class j carry the mass eps * (1 - p_j) / M that jumps into j.
        w = np.exp(self.logw)
        p_prev = np.bincount(self.obj, weights=w, minlength=self.n_obj + 1)
        n_new = self.n_new
        rows = np.argpartition(self.logw, n_new)[:n_new]
        obj_new = np.arange(n_new) % (self.n_obj + 1)
        self._draw_init(rows, obj_new)
        mass = cfg.eps * np.maximum(1.0 - p_prev, 0.0) / self.n_obj
        self.logw += np.log1p(-cfg.eps) - _logsumexp(np.delete(self.logw, rows))
        with np.errstate(divide="ignore"):
            self.logw[rows] = np.log(mass[obj_new] * (self.n_obj + 1) / n_new)
        # 2. consistency (eq. 25)
        ll, flags = self._log_lik(meas)
        log_pred = _logsumexp(self.logw + ll)
        if not log_pred >= self.log_t2:
            self.stats["resets"] += 1
            self._draw_init(np.arange(n))
            self.logw[:] = -np.log(n)
            self.last_low[:] = self.k - 1
            self.recent.clear()
            self.episode = None  # an episode the evidence contradicts is not committed
            ll, flags = self._log_lik(meas)
        self.stats["flagged"] += int(np.count_nonzero(flags))
        # 3. correction (eq. 26)
        lw = self.logw + ll
        total = _logsumexp(lw)
        if not np.isfinite(total):  # every weight underflowed: count it, keep the prediction
            self.stats["faults"] += 1
        else:
            self.logw = lw - total
        w = np.exp(self.logw)
        prob = np.bincount(self.obj, weights=w, minlength=self.n_obj + 1)
        prob /= prob.sum()
        self.recent.append(meas)
        self._track_episode(prob, ll)
        # 4. resampling and the move step
        if 1.0 / np.sum(w * w) < cfg.resample_threshold * n:
            self._resample(w, prob)
        self.k += 1
        return prob, log_pred

    def _log_lik(self, meas):
        f = log_lik if self.backend is None else self.backend.log_lik
        return f(self.kind, self.R_e, self.p_e, self.l, self.delta, self.c, meas, self.const)

    def _track_episode(self, prob, ll):
        """Start, extend or end the current object's episode; keep ep_ll current."""
        self.last_low[prob < NEGLIGIBLE] = self.k
        top = int(np.argmax(prob))
        current = top if top > 0 and prob[top] > 0.5 else 0
        ep = self.episode
        if ep is not None and ep.cls == current:
            kept = ep.add(self.recent[-1], self.config.history)
            if kept == KEPT:
                self.ep_ll += ep.stride * ll
            elif kept == THINNED:
                self.ep_ok[:] = False
            if prob[current] >= TOUCHED and ep.count % self.config.touch_steps == 0:
                # Between moves the weighted class is the posterior too: keep a visit
                # without resampling from going unremembered.
                mean, cov = self._class_moments(current, np.exp(self.logw))
                ep.snapshot = ObjectMemory(mean, cov + np.diag(self._floor(current) ** 2))
            return
        self._commit()
        self.ep_ok[:] = False
        if current:  # from the step its particles were born, at most len(recent) back
            ep = Episode(current, [])
            born = max(1, min(self.k - self.last_low[current], len(self.recent)))
            for m in list(self.recent)[-born:]:
                ep.add(m, self.config.history)
            self.episode = ep

    # -- memory ---------------------------------------------------------------------
    def _class_x(self, sel, j):
        return np.column_stack([self.theta[np.ix_(sel, self.cols[j])], self.c[sel]])

    def _class_moments(self, j, w):
        sel = np.flatnonzero(self.obj == j)
        x = self._class_x(sel, j)
        wj = w[sel] / w[sel].sum()
        mean = wj @ x
        dx = x - mean
        return mean, (dx * wj[:, None]).T @ dx

    def _floor(self, j):
        f = self.config.jitter_floor
        return np.array([f["ang"] if 3 <= col <= 5 else f["pos"] for col in self.cols[j]] + [f["pos"]])

    def _remember(self, j, sel, ep):
        """After a resample-move the class is an equally weighted sample of its episode
        posterior: its moments are the episode's snapshot of the object (and c)."""
        x = self._class_x(sel, j)
        ep.snapshot = ObjectMemory(x.mean(axis=0), np.cov(x, rowvar=False) + np.diag(self._floor(j) ** 2))

    def _commit(self):
        """The probe left the episode's object: its snapshot becomes the object's memory
        and the probe length's. Until then P_init uses what earlier episodes committed,
        so a reset inside an episode can escape a wrong early estimate."""
        ep, self.episode = self.episode, None
        if ep is not None and ep.snapshot is not None:
            self.memory[ep.cls] = ep.snapshot
            self.c_memory = (ep.snapshot.mean[-1], ep.snapshot.cov[-1, -1])
            self.last_low[ep.cls] = self.k  # the memory holds the measurements so far

    # -- resampling and moves ---------------------------------------------------------
    def _resample(self, w, prob):
        self.stats["resamples"] += 1
        moments = {j: self._class_moments(j, w) for j in range(1, self.n_obj + 1)
                   if w[self.obj == j].sum() > 0}
        idx = RESAMPLERS[self.config.resampler](w, self.rng)
        self.obj, self.theta, self.c = self.obj[idx], self.theta[idx], self.c[idx]
        self.ep_ll, self.ep_ok = self.ep_ll[idx], self.ep_ok[idx]
        self.logw = np.full(self.obj.size, -np.log(self.obj.size))
        ep = self.episode
        for j, (mean, cov) in moments.items():
            sel = np.flatnonzero(self.obj == j)
            if not sel.size:
                continue
            cov = cov + np.diag(self._floor(j) ** 2)
            if ep is not None and ep.cls == j:
                self._move(j, sel, cov, ep)
                if prob[j] >= TOUCHED and ep.count >= self.config.touch_steps:
                    self._remember(j, sel, ep)
            else:
                self._liu_west(j, sel, mean, cov)
        everyone = np.arange(self.obj.size)
        self._geometry(everyone)

    def _set_class_x(self, sel, j, x):
        self.theta[np.ix_(sel, self.cols[j])] = x[:, :-1]
        self.c[sel] = x[:, -1]

    def _liu_west(self, j, sel, mean, cov):
        a, h = self.lw_a, self.lw_h
        x = self._class_x(sel, j)
        x = a * x + (1 - a) * mean + h * self.rng.standard_normal(x.shape) @ np.linalg.cholesky(cov).T
        lo = np.append(self.lo[j, self.cols[j]], self.c_box[0])
        hi = np.append(self.hi[j, self.cols[j]], self.c_box[1])
        self._set_class_x(sel, j, np.clip(x, lo, hi))

    def _episode_ll(self, j, rows, x, batch):
        """Set class j's ``rows`` to x and return their episode log-likelihood."""
        self._set_class_x(rows, j, x)
        self._geometry(rows)
        f = log_lik_sum if self.backend is None else self.backend.log_lik_sum
        return f(self.kind[rows], self.R_e[rows], self.p_e[rows], self.l[rows],
                 self.delta[rows], self.c[rows], batch, self.const)

    def _move(self, j, sel, cov, ep):
        """Random-walk Metropolis on the episode posterior (resample-move)."""
        batch = Batch.stack(ep.meas, np.full(len(ep.meas), float(ep.stride)), self.const)
        L = np.linalg.cholesky(cov) * (2.38 / np.sqrt(cov.shape[0]))
        x = self._class_x(sel, j)
        cur_ll = self.ep_ll[sel]
        stale = ~self.ep_ok[sel]
        if stale.any():
            cur_ll[stale] = self._episode_ll(j, sel[stale], x[stale], batch)
        cur = self._init_logpdf(j, x) + cur_ll
        for _ in range(self.config.mcmc_steps):
            prop = x + self.rng.standard_normal(x.shape) @ L.T
            new = self._init_logpdf(j, prop)
            new_ll = np.full(sel.size, -np.inf)
            inside = np.isfinite(new)
            new_ll[inside] = self._episode_ll(j, sel[inside], prop[inside], batch)
            new += new_ll
            with np.errstate(invalid="ignore"):
                accept = np.log(self.rng.random(sel.size)) < new - cur
            x = np.where(accept[:, None], prop, x)
            cur = np.where(accept, new, cur)
            cur_ll = np.where(accept, new_ll, cur_ll)
            self.stats["moves"] += sel.size
            self.stats["accepted"] += int(accept.sum())
        self._set_class_x(sel, j, x)
        self.ep_ll[sel], self.ep_ok[sel] = cur_ll, True

    # -- the environment model --------------------------------------------------------
    def environment(self):
        """Every touched object with its estimate and standard deviations, and the probe
        length: the ``objects`` and ``probe_length`` of the result file."""
        memory, c_memory = list(self.memory), self.c_memory
        ep = self.episode
        if ep is not None and ep.snapshot is not None:  # the object touched at the end
            memory[ep.cls] = ep.snapshot
            c_memory = (ep.snapshot.mean[-1], ep.snapshot.cov[-1, -1])
        objects = []
        for j, o in enumerate(self.prior.objects, start=1):
            mem = memory[j]
            if mem is None:
                continue
            est = dict(zip(self.cols[j], zip(mem.mean[:-1], np.sqrt(np.diag(mem.cov))[:-1])))
            kind = KINDS[o.kind]
            vals = [est.get(col, (self.lo[j, col], 0.0)) for col in kind.columns]  # held ones
            objects.append({"name": o.name, "kind": o.kind,
                            "params": {p: float(v) for p, (v, _) in zip(kind.params, vals)},
                            "std": {p: float(s) for p, (_, s) in zip(kind.params, vals)}})
        if c_memory is not None:
            c_mean, c_std = c_memory[0], np.sqrt(c_memory[1])
        else:  # no object touched: the probe length's prior, as the particles hold it
            w = np.exp(self.logw)
            c_mean = float(w @ self.c)
            c_std = float(np.sqrt(w @ (self.c - c_mean) ** 2))
        return objects, {"mean": float(c_mean), "std": float(c_std)}


def run(prior, t, p, q, wrench, config=FilterConfig(), seed=0, progress=None, backend=None):
    """Filter a whole demonstration; returns the result dict of INTERFACES.md (plus a
    ``stats`` entry). ``progress(k, T)`` is called now and then on long runs;
    ``backend`` as for ``ParticleFilter``."""
    pf = ParticleFilter(prior, config, seed, backend)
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
        "backend": "float" if backend is None else backend.name,
        "particles": config.particles,
        "seed": seed,
        "stats": dict(pf.stats),
    }


__all__ = ["ConfigError", "FilterConfig", "ParticleFilter", "run", "NO_CONTACT"]
