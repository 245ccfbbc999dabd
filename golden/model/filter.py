"""The hybrid particle filter (eqs. 22-26): the loop. Births (P_init and the
measurement-driven proposal) are births.py, the moves moves.py, the environment memory
memory.py.

A particle is (O, theta, c): the object it hypothesises (0 = no contact), the object's 9
parameters (kinds.PARAMS; only the kind's own ones move) and the probe length c. One step:

1. Prediction (eq. 24). The objects are static and the discrete state jumps: with
   probability ``eps`` the probe moves to another object. The lightest ``eps * N``
   particles are replaced by fresh ones, an equal number per class, carrying the mass
   that jumps into their class, eps (1 - p_j) / M, times their importance weight
   P_init / proposal (births.py: drawn where the current measurement puts the surface).
   So no class dies out for good, and the current object is not diluted by its prior.
2. Consistency test (eq. 25) on the predictive likelihood, in the log domain:
   log p(z_k | z_1..k-1) = logsumexp(log w + log L). Below log T2 every particle is
   redrawn (from the births' proposal). T2 is the density of an ideal contact
   measurement (r_t = 0, e = 0) times exp(-reset_chi2 / 2): a chi-square excess of
   ``reset_chi2`` (default 40) over a perfect fit of the 7 measured dimensions means no
   hypothesis explains z_k.
3. Correction (eq. 26) in log weights; P(O_k = j) = the weight of class j.
4. Resampling when ESS < N / 2, then a move step against impoverishment: the current
   object (the episode's class, see below) gets resample-move on its exact posterior,
   P_init(theta, c) times the likelihood of the episode's measurements (thinned to at
   most ``history`` of them, each standing for the steps it skips), by a random walk
   scaled by the class's covariance; every other class gets Liu-West shrinkage.

An episode starts when an object becomes the most probable with p > 1/2, and holds the
measurements since its particles were born (the last step its probability was
negligible, the last reset or the last commit to its memory; at most the last 64 steps
before the start). Its prior is P_init as the memories held at its start.

Environment memory (beyond the paper): every ``touch_steps`` steps of an episode whose
object has p >= 0.9, and after its resample-moves, a Gaussian mixture fitted to the
class's particles is the episode's snapshot of (theta_j, c); when the probe leaves the
object the snapshot becomes the object's memory (a reset, the evidence contradicting the
episode, discards it). P_init is built from the memories: c from the latest c posterior
(the probe belongs to the tool: its estimate carries over from object to object), then
theta_j from j's memory conditioned on c (a touched object is where it was seen; an
untouched one anywhere in its prior box). So a reset does not forget a touched object, a
second visit starts from (and refines) the first, and the result lists every touched
object.
"""
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from .backend import FloatModel, Geometry, check_backend
from .births import Births, Space
from .estimate import ObjectEstimate, ProbeEstimate, RunResult
from .kinds import KINDS, geometry
from .likelihood import Batch, Constants, Measurement
from .memory import KEPT, THINNED, Episode, ObjectMemory
from .moves import LiuWest, RandomWalk
from .prior import NO_CONTACT, Prior
from .refine import refine_environment
from .resample import RESAMPLERS

NEGLIGIBLE = 0.01  # a class below this probability holds no episode's particles
TOUCHED = 0.9  # an episode's class this probable updates its object's memory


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
    mcmc_steps: int = 2  # Metropolis steps per resample-move (at least)
    history: int = 32  # at most this many episode measurements in the move's target
    births: bool = True  # fresh particles from the measurement-driven proposal (births.py)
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


def _logsumexp(x):
    m = np.max(x)
    if not np.isfinite(m):
        return m
    return m + np.log(np.sum(np.exp(x - m)))


class ParticleFilter:
    """The filter over one prior; ``step(meas)`` returns P(O_k = j) for ``prior.names``."""

    def __init__(self, prior: Prior, config: FilterConfig = FilterConfig(), seed: int = 0,
                 backend=None):
        """``backend``: the likelihood (a ``golden.model.backend.LikelihoodBackend``, e.g.
        ``golden.fixed.model.FixedModel``); None is the float model."""
        self.prior, self.config = prior, config
        self.backend = FloatModel() if backend is None else check_backend(backend)
        self.rng = np.random.default_rng(seed)
        self.const = Constants.from_noise(prior.noise)
        self.names = prior.names
        self.space = sp = Space(prior)
        self.n_obj, self.kind_of, self.cols = sp.n_obj, sp.kind_of, sp.cols
        self.lo, self.hi, self.c_box = sp.lo, sp.hi, sp.c_box
        self.births = Births(sp, prior.noise, self.rng)
        self.walk = RandomWalk(steps=config.mcmc_steps, max_steps=config.mcmc_steps + 1)
        self.shrink = LiuWest(config.discount)
        self.memory = [None] * (self.n_obj + 1)
        self.c_memory = None  # (mean, var) of the latest probe-length posterior
        self.episode = None
        self.recent = deque(maxlen=64)  # the last measurements, for a starting episode
        # Per class: the last step before its particles were born (its probability
        # negligible, a reset, or a commit to memory).
        self.last_low = np.full(self.n_obj + 1, -1, dtype=np.int64)
        self.k = 0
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

    # -- births -----------------------------------------------------------------------
    def _draw_init(self, rows, obj=None, meas=None):
        """Redraw ``rows`` (an object class uniform unless given) from the births'
        proposal for ``meas`` (P_init without one); returns log P_init / proposal."""
        if obj is None:
            obj = self.rng.integers(0, self.n_obj + 1, rows.size)
        if meas is not None and not self.config.births:
            meas = None
        theta, c, log_ratio = self.births.draw(obj, self.memory, self.c_memory, meas)
        self.obj[rows], self.theta[rows], self.c[rows] = obj, theta, c
        self.ep_ok[rows] = False
        self._geometry(rows)
        return log_ratio

    def _geometry(self, rows):
        """Per-particle rotation, position and shape terms, from theta (the host's part
        of the datapath: computed when parameters change, not per measurement)."""
        (self.kind[rows], self.R_e[rows], self.p_e[rows], self.l[rows],
         self.delta[rows]) = geometry(self.kind_of[self.obj[rows]], self.theta[rows])

    # -- one step -------------------------------------------------------------------
    def step(self, meas: Measurement):
        cfg, n = self.config, self.obj.size
        # 1. prediction: a particle jumps to another object with probability eps; the
        # fresh draws of class j carry the mass eps * (1 - p_j) / M that jumps into j,
        # times their importance weight P_init / proposal.
        w = np.exp(self.logw)
        p_prev = np.bincount(self.obj, weights=w, minlength=self.n_obj + 1)
        n_new = self.n_new
        rows = np.argpartition(self.logw, n_new)[:n_new]
        obj_new = np.arange(n_new) % (self.n_obj + 1)
        log_ratio = self._draw_init(rows, obj_new, meas)
        mass = cfg.eps * np.maximum(1.0 - p_prev, 0.0) / self.n_obj
        self.logw += np.log1p(-cfg.eps) - _logsumexp(np.delete(self.logw, rows))
        with np.errstate(divide="ignore"):
            self.logw[rows] = np.log(mass[obj_new] * (self.n_obj + 1) / n_new) + log_ratio
        # 2. consistency (eq. 25)
        ll, flags = self._log_lik(meas)
        log_pred = _logsumexp(self.logw + ll)
        if not log_pred >= self.log_t2:
            self.stats["resets"] += 1
            self.logw = self._draw_init(np.arange(n), None, meas) - np.log(n)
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
            self.logw = np.full(n, -np.log(n))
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
        return self.backend.log_lik(Geometry(self.kind, self.R_e, self.p_e, self.l, self.delta, self.c),
                                    meas, self.const)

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
                self._remember(current, np.exp(self.logw), ep)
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

    def _remember(self, j, w, ep):
        """The class's weighted particles are a sample of its episode posterior: a
        Gaussian mixture fitted to them (resampled to equal weights) is the episode's
        snapshot of the object and the probe length."""
        sel = np.flatnonzero(self.obj == j)
        wj = w[sel] / w[sel].sum()
        take = sel[RESAMPLERS["systematic"](wj, self.rng)] if sel.size else sel
        take = take[:: max(1, take.size // 2000)]  # the fit needs no more than a few thousand
        ep.snapshot = ObjectMemory.fit(self._class_x(take, j), self._floor(j))

    def _commit(self):
        """The probe left the episode's object: its snapshot becomes the object's memory
        and the probe length's. Until then P_init uses what earlier episodes committed,
        so a reset inside an episode can escape a wrong early estimate."""
        ep, self.episode = self.episode, None
        if ep is not None and ep.snapshot is not None:
            self.memory[ep.cls] = ep.snapshot
            self.c_memory = ep.snapshot.c_moments()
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
                    self._remember(j, np.exp(self.logw), ep)
            else:
                self._set_class_x(sel, j, self.shrink.move(self._class_x(sel, j), mean, cov,
                                                           self.space.x_box(j), self.rng))
        self._geometry(np.arange(self.obj.size))

    def _set_class_x(self, sel, j, x):
        self.theta[np.ix_(sel, self.cols[j])] = x[:, :-1]
        self.c[sel] = x[:, -1]

    def _batch_ll(self, j, x, batch):
        """The episode log-likelihood of class j at rows x = (theta_active, c), on
        scratch geometry (the particles are set once the move is done)."""
        th = np.tile(self.lo[j], (x.shape[0], 1))  # the held columns (lo = hi)
        th[:, self.cols[j]] = x[:, :-1]
        geo = Geometry(*geometry(np.full(x.shape[0], self.kind_of[j]), th), np.ascontiguousarray(x[:, -1]))
        return self.backend.log_lik_sum(geo, batch, self.const)

    def _move(self, j, sel, cov, ep):
        """Resample-move on the episode posterior P_init(x) prod_h L(z_h | x)."""
        batch = Batch.stack(ep.meas, np.full(len(ep.meas), float(ep.stride)), self.const)
        x = self._class_x(sel, j)
        cur_ll = self.ep_ll[sel]
        stale = ~self.ep_ok[sel]
        if stale.any():
            cur_ll[stale] = self._batch_ll(j, x[stale], batch)

        def target(xs, ll=None):
            ll = self._batch_ll(j, xs, batch) if ll is None else ll
            return self.births.init_logpdf(j, xs, self.memory[j], self.c_memory) + ll, ll

        x, cur_ll = self.walk.move(x, target(x, cur_ll), target, cov, self.space.x_box(j), self.rng,
                                   self.stats)
        self._set_class_x(sel, j, x)
        self._geometry(sel)
        self.ep_ll[sel], self.ep_ok[sel] = cur_ll, True

    # -- the environment model --------------------------------------------------------
    def environment(self):
        """Every touched object's estimate (``ObjectEstimate``, in the prior's order) and
        the probe length's (``ProbeEstimate``): the filter's online environment model."""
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
            objects.append(ObjectEstimate(o.name, o.kind, {p: float(v) for p, (v, _) in zip(kind.params, vals)},
                                          {p: float(s) for p, (_, s) in zip(kind.params, vals)}))
        if c_memory is not None:
            c_mean, c_std = c_memory[0], np.sqrt(c_memory[1])
        else:  # no object touched: the probe length's prior, as the particles hold it
            w = np.exp(self.logw)
            c_mean = float(w @ self.c)
            c_std = float(np.sqrt(w @ (self.c - c_mean) ** 2))
        return tuple(objects), ProbeEstimate(float(c_mean), float(c_std))


def run(prior, demo, config=FilterConfig(), seed=0, progress=None, backend=None, refine=True,
        timings=None):
    """Filter a whole ``Demonstration`` (its labels unread) under ``prior``; returns the
    ``RunResult``. ``progress(k, T)`` is called now and then on long runs; ``backend`` as
    for ``ParticleFilter``. With ``refine`` the environment model is the batch
    refinement of the online one (``refine.refine_environment``, over the float
    likelihood: a host computation). ``timings``, a dict, receives the wall seconds of
    the filter and of the refinement (not in the result, which the same seed
    reproduces exactly)."""
    t0 = time.perf_counter()
    pf = ParticleFilter(prior, config, seed, backend)
    T = len(demo)
    prob = np.empty((T, len(pf.names)))
    measurements = []
    for k in range(T):
        measurements.append(demo.measurement(k))
        prob[k], _ = pf.step(measurements[-1])
        if progress is not None and (k % 100 == 0 or k == T - 1):
            progress(k + 1, T)
    objects, probe = pf.environment()
    summary, refine_s = None, 0.0
    filter_s = time.perf_counter() - t0
    if refine and objects:
        objects, probe, summary, refine_s = refine_environment(prior, pf.const, measurements, prob, objects,
                                                               probe, demo.t)
    if timings is not None:
        timings.update(filter_s=filter_s, refine_s=refine_s)
    return RunResult(names=tuple(pf.names), t=demo.t, prob=prob, objects=tuple(objects), probe_length=probe,
                     backend=pf.backend.name, particles=config.particles, seed=seed, stats=dict(pf.stats),
                     refinement=summary)


__all__ = ["ConfigError", "FilterConfig", "ParticleFilter", "run", "NO_CONTACT"]
