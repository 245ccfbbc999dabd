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
3. Correction (eq. 26) in log weights; P(O_k = j) = the weight of class j. On a contact
   step a class whose cloud misfits the measurement is tempered into it first
   (``_temper``, moves.Tempering).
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
from numba import njit

from .backend import FloatModel, Geometry, check_backend
from .births import RELOCATION, RESET_SEARCH, SEARCH, Births, Space
from .estimate import ObjectEstimate, ProbeEstimate, RunResult
from .kinds import KINDS, geometry
from .likelihood import EXTENT_NONE, EXTENT_SEEN, EXTENT_SHAPE, Batch, Constants, Measurement, extent_factor
from .memory import KEPT, THINNED, Episode, ObjectMemory
from .moves import LiuWest, RandomWalk, Tempering
from .moves import logsumexp as _logsumexp
from .noise import FREE_PROB, UNMEASURED, FreeSpaceNoise
from .prior import NO_CONTACT, Prior
from .refine import refine_environment
from .resample import RESAMPLERS

NEGLIGIBLE = 0.01  # a class below this probability holds no episode's particles
CHALLENGER = 0.02  # a class this probable, not the most probable, gets moves on its own episode too
EXPLAIN_PARTICLES = 200  # draws of each side in the commit's test (_explains_episode)
TOUCHED = 0.9  # an episode's class this probable updates its object's memory
TEMPER_CHI2 = 16.0  # a class whose mean fit of a measurement is this chi-square excess below ideal is tempered
MIN_CHUNK = 16  # rows a budgeted move step moves at least (so a move always ends)
ROW_EVALS = 8  # a moved row's host work per walk step (its P_init, proposal, geometry), in likelihood evaluations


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
    temper: bool = True  # carry a class the measurement finds badly placed into it (moves.Tempering)
    births: bool = True  # fresh particles from the measurement-driven proposal (births.py)
    relocation: float = RELOCATION  # a touched object's prior share anywhere in its box (births.py)
    extent_margin: float = 0.02  # m: a touched object extends this far beyond the contacts seen ...
    extent_scale: float = 0.03  # m: ... and then further with this exponential scale (``_extent``)
    jitter_floor: dict = field(default_factory=lambda: {"pos": 2e-5, "ang": 2e-4})
    # Live use: at most this many particle-measurement likelihood evaluations of
    # resample-move per step, the rest of a move carried to the next steps (``_spend``);
    # None moves every particle at its resampling.
    move_budget: int | None = None

    def __post_init__(self):
        if self.particles < 10:
            raise ConfigError(f"particles must be at least 10, got {self.particles}")
        if self.resampler not in RESAMPLERS:
            raise ConfigError(f"unknown resampler {self.resampler!r}; one of {sorted(RESAMPLERS)}")
        if not 0.5 < self.discount < 1.0:
            raise ConfigError(f"discount must lie in (0.5, 1), got {self.discount}")
        if not 0.0 < self.eps < 0.5:
            raise ConfigError(f"eps must lie in (0, 0.5), got {self.eps}")
        if not 0.0 < self.relocation < 1.0:
            raise ConfigError(f"relocation must lie in (0, 1), got {self.relocation}")
        if self.move_budget is not None and self.move_budget < 1:
            raise ConfigError(f"move_budget must be a positive number of evaluations, got {self.move_budget}")


class ParticleFilter:
    """The filter over one prior; ``step(meas)`` returns P(O_k = j) for ``prior.names``."""

    def __init__(self, prior: Prior, config: FilterConfig = FilterConfig(), seed: int = 0,
                 backend=None):
        """``backend``: the likelihood (a ``golden.model.backend.LikelihoodBackend``, e.g.
        ``golden.fixed.model.FixedModel``); None is the float model."""
        self.prior, self.config = prior, config
        self.backend = FloatModel() if backend is None else check_backend(backend)
        self.rng = np.random.default_rng(seed)
        self.const = Constants.from_noise(prior.noise, UNMEASURED)
        self.sensor = FreeSpaceNoise(prior.noise)  # the sensor's unloaded sigmas, measured in free space
        self.names = prior.names
        self.space = sp = Space(prior)
        self.n_obj, self.kind_of, self.cols = sp.n_obj, sp.kind_of, sp.cols
        self.lo, self.hi, self.c_box = sp.lo, sp.hi, sp.c_box
        self.births = Births(sp, prior.noise, self.rng, config.relocation)
        self.walk = RandomWalk(steps=config.mcmc_steps, max_steps=config.mcmc_steps + 1)
        self.shrink = LiuWest(config.discount)
        self.temper = Tempering()
        self.memory = [None] * (self.n_obj + 1)
        self.c_memory = None  # (mean, var) of the latest probe-length posterior
        self.episode = None
        self.challengers = {}  # class -> its episode, for the classes that compete with the current one
        self.pending = []  # (episode, successor): snapshots waiting for their successor's (_commit)
        self.queue = {}  # class -> [rows still to move, covariance] (a move spread over steps, _spend)
        self.prob = None  # the last step's P(O_k = j)
        self._unsettled = None  # (measurement, ll, weights) of the last update until settle() has run
        self.recent = deque(maxlen=64)  # the last measurements, for a starting episode
        # Per class: the last step before its particles were born (its probability
        # negligible, a reset, or a commit to memory).
        self.last_low = np.full(self.n_obj + 1, -1, dtype=np.int64)
        self.k = 0
        self.log_t2 = self.const.log_ideal_contact - 0.5 * config.reset_chi2
        self.stats = {"resets": 0, "resamples": 0, "moves": 0, "accepted": 0, "faults": 0,
                      "flagged": 0, "kept_memories": 0,
                      "tempered": 0, "temper_stages": 0}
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
        self.ext = np.zeros(n)  # how far beyond its object's seen contacts each particle reached (_extent)
        self._draw_init(np.arange(n))
        self.logw = np.full(n, -np.log(n))

    # -- births -----------------------------------------------------------------------
    def _draw_init(self, rows, obj=None, meas=None, search=SEARCH):
        """Redraw ``rows`` (an object class uniform unless given) from the births'
        proposal for ``meas`` (P_init without one); returns log P_init / proposal."""
        if obj is None:
            obj = self.rng.integers(0, self.n_obj + 1, rows.size)
        if meas is not None and not self.config.births:
            meas = None
        theta, c, log_ratio = self.births.draw(obj, self.memory, self.c_memory, meas, search)
        self.obj[rows], self.theta[rows], self.c[rows] = obj, theta, c
        self.ep_ok[rows] = False
        self.ext[rows] = 0.0
        self._geometry(rows)
        return log_ratio

    def _geometry(self, rows):
        """Per-particle rotation, position and shape terms, from theta (the host's part
        of the datapath: computed when parameters change, not per measurement)."""
        (self.kind[rows], self.R_e[rows], self.p_e[rows], self.l[rows],
         self.delta[rows]) = geometry(self.kind_of[self.obj[rows]], self.theta[rows])

    # -- one step -------------------------------------------------------------------
    def step(self, meas: Measurement):
        """Filter one measurement: ``update``, then ``settle``. Returns (P(O_k = j), the
        log predictive likelihood)."""
        out = self.update(meas)
        self.settle()
        return out

    def update(self, meas: Measurement):
        """The step up to its answer, P(O_k = j): prediction, consistency, correction.
        Its housekeeping (``settle``) may wait until the answer is out; the next
        ``update`` settles first, so the filter is the same either way."""
        self.settle()
        cfg, n = self.config, self.obj.size
        # 1. prediction: a particle jumps to another object with probability eps; the
        # fresh draws of class j carry the mass eps * (1 - p_j) / M that jumps into j,
        # times their importance weight P_init / proposal.
        w = np.exp(self.logw)
        p_prev = np.bincount(self.obj, weights=w, minlength=self.n_obj + 1)
        n_new = self.n_new
        rows = np.argpartition(self.logw, n_new)[:n_new]
        obj_new = self._birth_classes(n_new)
        count = np.bincount(obj_new, minlength=self.n_obj + 1)
        log_ratio = self._draw_init(rows, obj_new, meas)
        mass = cfg.eps * np.maximum(1.0 - p_prev, 0.0) / self.n_obj
        self.logw += np.log1p(-cfg.eps) - _logsumexp(np.delete(self.logw, rows))
        with np.errstate(divide="ignore"):
            self.logw[rows] = np.log(mass[obj_new] / count[obj_new]) + log_ratio
        # 2. consistency (eq. 25), the touched objects' extent included
        ll, flags = self._log_lik(meas)
        lx = self._extent(meas)
        log_pred = _logsumexp(self.logw + ll + lx)
        if not log_pred >= self.log_t2:
            self.stats["resets"] += 1
            self.logw = self._draw_init(np.arange(n), None, meas, RESET_SEARCH) - np.log(n)
            self.last_low[:] = self.k - 1
            self.recent.clear()
            self.episode = None  # an episode the evidence contradicts is not committed
            self.challengers = {}
            self.queue = {}
            ll, flags = self._log_lik(meas)
            lx = self._extent(meas)
        self.stats["flagged"] += int(np.count_nonzero(flags))
        # 3. correction (eq. 26)
        lw = self.logw + ll + lx
        if cfg.temper and self.prob is not None:
            ll = np.array(ll, dtype=float)
            for j in self._temper_classes(lw):
                self._temper(int(j), meas, ll, lx, lw)
        total = _logsumexp(lw)
        if not np.isfinite(total):  # every weight underflowed: count it, keep the prediction
            self.stats["faults"] += 1
            self.logw = np.full(n, -np.log(n))
        else:
            self.logw = lw - total
        w = np.exp(self.logw)
        prob = np.bincount(self.obj, weights=w, minlength=self.n_obj + 1)
        prob /= prob.sum()
        self.prob = prob
        self._unsettled = (meas, ll, w)
        return prob, log_pred

    def settle(self):
        """The last update's housekeeping, after its answer: the episode and the memory
        (``_track_episode``), the free-space sensor noise, then 4. resampling and the
        move step (or the move budget's share of it); nothing when settled."""
        if self._unsettled is None:
            return
        (meas, ll, w), self._unsettled = self._unsettled, None
        prob = self.prob
        self.recent.append(meas)
        self._track_episode(prob, ll)
        if prob[0] >= FREE_PROB and self.sensor.add(meas):
            self.const = Constants.from_noise(self.sensor.noise())
        if 1.0 / np.sum(w * w) < self.config.resample_threshold * w.size:
            self._resample(w, self.prob)
        if self.queue:
            self._spend(self.config.move_budget)
        self.k += 1

    def _birth_classes(self, n_new):
        """The classes of this step's n_new fresh particles: a share for no contact and
        for each touched object, two for each object not touched yet (its births are all
        it has to be found with; each birth's weight carries its class's mass over its
        count, so the share changes only how well a class is sampled)."""
        share = np.array([1.0] + [1.0 if m is not None else 2.0 for m in self.memory[1:]])
        count = np.maximum(1, np.floor(n_new * share / share.sum()).astype(np.int64))
        count[0] += n_new - count.sum()
        return np.repeat(np.arange(self.n_obj + 1), count)

    def _temper_classes(self, lw):
        """The object classes to temper this step: those holding at least
        ``CHALLENGER``, on a step the weights say is a contact (a class is not
        carried into a measurement of the probe leaving it)."""
        mass = np.bincount(self.obj, weights=np.exp(lw - np.max(lw)), minlength=self.n_obj + 1)
        if not mass[0] < 0.5 * mass.sum():
            return []
        return np.flatnonzero(self.prob[1:] >= CHALLENGER) + 1

    def _temper(self, j, meas, ll, lx, lw):
        """Class j's weights after ``meas`` (``lw``, its rows' ``ll`` and ``lx``, in place),
        tempered into it (``moves.Tempering``) when its cloud misfits the measurement as a
        whole (a chi-square excess of ``TEMPER_CHI2`` over an ideal contact) or leaves it
        a tenth of its effective size. An object's first particles are births placed by
        its first contacts (at 1 N the force's direction says little of the normal); one
        reweighting at the next firm contact would take the class's mass away on the
        evidence of those particles, not of the object. Live (``move_budget``), only the
        stages the step's budget pays for; none when that is one."""
        sel = np.flatnonzero(self.obj == j)
        b, inc = self.logw[sel], ll[sel] + lx[sel]
        if not self.temper.needed(b, inc, self.const.log_ideal_contact - 0.5 * TEMPER_CHI2):
            return
        ep = self.episode if self.episode is not None and self.episode.cls == j else self.challengers.get(j)
        hist = list(ep.meas) if ep is not None else []
        stride = float(ep.stride) if ep is not None else 1.0
        stages = None
        if self.config.move_budget is not None:  # live: the stages the step's budget pays for
            per_row = (len(hist) + 1 + ROW_EVALS) * (self.walk.max_steps + 1)
            stages = int(self.config.move_budget // (sel.size * per_row))
            if stages < 2:  # one stage is the plain reweighting
                return
        box, floor, lx_j = self.space.x_box(j), np.diag(self._floor(j) ** 2), lx[sel]
        scale = [ep.scale if ep is not None else None]
        now = Batch.stack([meas], [1.0], self.const)
        moved_ll = [ll[sel]]  # the measurement's log-likelihood of the rows as the last stage left them

        def at(phi, x, idx):
            batch = Batch.stack(hist + [meas], [stride] * len(hist) + [phi], self.const)

            def target(xs, ll=None):
                ll = self._batch_ll(j, xs, batch) if ll is None else ll
                return self.births.init_logpdf(j, xs, self.memory[j], self.c_memory) + ll, ll

            dx = x - x.mean(axis=0)
            cov = dx.T @ dx / x.shape[0] + floor
            x, _, scale[0] = self.walk.move(x, target(x), target, cov, box, self.rng, self.stats, scale[0])
            moved_ll[0] = self._batch_ll(j, x, now)
            return x, moved_ll[0] + lx_j[idx]

        log_mass = _logsumexp(b)
        x, b, log_z, idx = self.temper.move(self._class_x(sel, j), b, inc, at, self.rng, self.stats,
                                            self.const.log_ideal_contact, stages)
        self.stats["tempered"] += 1
        self._set_class_x(sel, j, x)
        self._geometry(sel)
        self.ext[sel], lx[sel] = self.ext[sel][idx], lx_j[idx]
        self.ep_ok[sel] = False
        ll[sel] = moved_ll[0]
        lw[sel] = log_mass + log_z + b

    def _extent(self, meas):
        """The objects' extent (beyond the paper): a real object ends somewhere, where
        its model's surface (a cylinder's, a plane's, a hyperboloid's) goes on. A touched
        object extends ``extent_margin`` beyond the box of the contacts seen on it (its
        memory's ``seen``, in its frame); one not touched yet, that far beyond its
        particle's largest semi-axis about its frame's origin (along a cylinder's axis
        and across a plane, anywhere); and further by an unknown length with an
        exponential prior of scale ``extent_scale``. A contact d beyond the margin needs
        the object to reach that far, which costs d / scale once: each particle pays what
        its contacts reach beyond what it paid already (``ext``), so a second visit
        further along a pipe costs once, and a neighbour on the pipe's axis line 10 cm
        beyond its end is not the pipe's at 3.3 nats a particle, nor a ball 30 cm from a
        hyperboloid's vertex on its far-flung sheet. Bounded kinds (sphere, ellipsoid)
        need none. Returns the log factor (N,)."""
        cfg = self.config
        mode = np.full(self.n_obj + 1, EXTENT_NONE)
        lo, hi = np.zeros((self.n_obj + 1, 3)), np.zeros((self.n_obj + 1, 3))
        for j in range(1, self.n_obj + 1):
            kind, mem = self.space.kinds[j], self.memory[j]
            touched = mem is not None and mem.seen is not None
            if not kind.unbounded or (kind.is_plane and not touched):
                continue
            mode[j] = EXTENT_SEEN if touched else EXTENT_SHAPE
            if touched:
                lo[j], hi[j] = mem.seen
        return extent_factor(self.obj, mode, lo, hi, self.R_e, self.p_e, self.l, self.c, meas,
                             cfg.extent_margin, cfg.extent_scale, self.ext)

    def _seen(self, j, ep, snapshot):
        """The box (lo, hi) of episode ``ep``'s contacts in object j's frame at the
        snapshot's mean, with the memory's earlier box."""
        mean = snapshot.mean
        th = self.lo[j].copy()
        th[self.cols[j]] = mean[:-1]
        _, R, p, _, _ = geometry(np.array([self.kind_of[j]]), th[None])
        X = np.array([m.p_m + mean[-1] * m.R_m[:, 2] for m in ep.meas])
        q = (X - p[0]) @ R[0]
        lo, hi = q.min(axis=0), q.max(axis=0)
        old = self.memory[j].seen if self.memory[j] is not None else None
        if old is not None:
            lo, hi = np.minimum(lo, old[0]), np.maximum(hi, old[1])
        return lo, hi

    def warm_up(self):
        """Compile the likelihood's kernels now (the first call of each loads them,
        hundreds of ms) on one particle, the state untouched: so a live run's first step
        is as quick as the rest."""
        meas = Measurement.from_sample(np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(6))
        one = slice(0, 1)
        geo = Geometry(self.kind[one], self.R_e[one], self.p_e[one], self.l[one], self.delta[one], self.c[one])
        self.backend.log_lik(geo, meas, self.const)
        self.backend.log_lik_sum(geo, Batch.stack([meas], np.ones(1), self.const), self.const)
        _class_moments(self.obj[one], self.logw[one], self.theta[one], self.c[one], 0)
        extent_factor(self.obj[one], np.zeros(self.n_obj + 1), np.zeros((self.n_obj + 1, 3)),
                      np.zeros((self.n_obj + 1, 3)), self.R_e[one], self.p_e[one], self.l[one], self.c[one], meas,
                      0.0, 1.0, self.ext[one].copy())

    def _log_lik(self, meas):
        return self.backend.log_lik(Geometry(self.kind, self.R_e, self.p_e, self.l, self.delta, self.c),
                                    meas, self.const)

    def _track_episode(self, prob, ll):
        """Start, extend or end the current object's episode and its challengers'
        (the other classes that hold probability: each gets moves on its own episode, so
        an object not touched yet is as well sampled as the one it competes with); keep
        each class's ep_ll current."""
        self.last_low[prob < NEGLIGIBLE] = self.k
        top = int(np.argmax(prob))
        current = top if top > 0 and prob[top] > 0.5 else 0
        for j in [j for j in self.challengers if j == current or prob[j] < NEGLIGIBLE]:
            ep = self.challengers.pop(j)
            if j == current and self.episode is None:
                self.episode = ep  # the challenger takes over: its episode is the current one
            else:
                self.ep_ok[self.obj == j] = False
        ep = self.episode
        if ep is not None and ep.cls != current:
            # the probe still in contact: the object most probable now takes over from it
            self._commit(int(np.argmax(prob[1:])) + 1 if prob[0] < 0.5 else 0)
            self.ep_ok[self.obj == ep.cls] = False
            ep = self.episode = self._challenger(current) if current else None
        elif ep is None and current:
            ep = self.episode = self._challenger(current)
        for e in ([ep] if ep is not None else []) + list(self.challengers.values()):
            self._extend(e, ll)
        if ep is not None and prob[current] >= TOUCHED and ep.count % self.config.touch_steps == 0:
            # Between moves the weighted class is the posterior too: keep a visit
            # without resampling from going unremembered.
            self._remember(current, np.exp(self.logw), ep)
        for j in np.flatnonzero(prob >= CHALLENGER):
            if j and j != current and j not in self.challengers:
                self.challengers[int(j)] = self._challenger(int(j))

    def _challenger(self, j):
        """A new episode of class j: the measurements since its particles were born (at
        most the recent ones), the last one not yet (``_extend`` adds it)."""
        ep = Episode(j, [])
        born = max(1, min(self.k - self.last_low[j], len(self.recent)))
        for m in list(self.recent)[-born:-1]:
            ep.add(m, self.config.history)
        self.ep_ok[self.obj == j] = False
        return ep

    def _extend(self, ep, ll):
        """Add the step's measurement to episode ``ep``; its particles' ep_ll follow."""
        sel = self.obj == ep.cls
        kept = ep.add(self.recent[-1], self.config.history)
        if kept == KEPT:
            self.ep_ll[sel] += ep.stride * ll[sel]
        elif kept == THINNED:
            self.ep_ok[sel] = False

    # -- memory ---------------------------------------------------------------------
    def _class_x(self, sel, j):
        cols = self.cols[j]
        x = np.empty((sel.size, cols.size + 1))  # C order, as the moves' products expect (np.ix_: 4 times slower)
        x[:, :-1] = self.theta[sel][:, cols]
        x[:, -1] = self.c[sel]
        return x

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

    def _commit(self, successor=0):
        """The episode's object is no longer the most probable: its snapshot becomes the
        object's memory and the probe length's. Until then P_init uses what earlier
        episodes committed, so a reset inside an episode can escape a wrong early
        estimate. When another object (``successor``) takes over while the probe is in
        contact, the episode's contacts may have been that object's all along (a ball's
        first contacts taken for the table's, a neighbour's for a cylinder's): the
        snapshot waits (``pending``) until the successor's own episode ends, and is
        committed only if the successor's snapshot does not explain its measurements as
        well as it does itself (``_explains``); otherwise the memory stays as it was."""
        ep, self.episode = self.episode, None
        if ep is None:
            return
        if ep.snapshot is not None:
            if successor and successor != ep.cls:
                self.pending.append((ep, successor))
            else:
                self._store(ep)
        for waiting, by in [p for p in self.pending if p[1] == ep.cls]:
            self.pending.remove((waiting, by))
            if ep.snapshot is not None and self._explains(ep.cls, ep.snapshot, waiting):
                self.stats["kept_memories"] += 1
            else:
                self._store(waiting)

    def _store(self, ep):
        """Episode ``ep``'s snapshot becomes its object's memory."""
        ep.snapshot.seen = self._seen(ep.cls, ep, ep.snapshot)
        self.memory[ep.cls] = ep.snapshot
        self.c_memory = ep.snapshot.c_moments()
        self.last_low[ep.cls] = self.k  # the memory holds the measurements so far
        self.ext[self.obj == ep.cls] = 0.0  # what it reaches is now within what was seen

    def _explains(self, k, snapshot, ep, n=EXPLAIN_PARTICLES):
        """Whether object k's ``snapshot`` explains episode ``ep``'s measurements at
        least as well as the episode's own snapshot does (the log mean likelihood of n
        draws of each over them)."""
        batch = Batch.stack(ep.meas, np.full(len(ep.meas), float(ep.stride)), self.const)
        ll_k = self._batch_ll(k, np.clip(snapshot.sample(n, self.rng), *self.space.x_box(k)), batch)
        ll_j = self._batch_ll(ep.cls, np.clip(ep.snapshot.sample(n, self.rng), *self.space.x_box(ep.cls)), batch)
        return _logsumexp(ll_k) >= _logsumexp(ll_j)

    # -- resampling and moves ---------------------------------------------------------
    def _resample(self, w, prob):
        self.stats["resamples"] += 1
        self.queue = {}  # rows of an unfinished move are renumbered by this resampling
        moments = {j: self._class_moments(j, w) for j in range(1, self.n_obj + 1)
                   if w[self.obj == j].sum() > 0}
        idx = RESAMPLERS[self.config.resampler](w, self.rng)
        self.obj, self.theta, self.c = self.obj[idx], self.theta[idx], self.c[idx]
        self.ep_ll, self.ep_ok, self.ext = self.ep_ll[idx], self.ep_ok[idx], self.ext[idx]
        # a copy's geometry is its ancestor's (a function of theta): gathered, and
        # computed again only where a move below changes theta
        self.kind, self.R_e, self.p_e = self.kind[idx], self.R_e[idx], self.p_e[idx]
        self.l, self.delta = self.l[idx], self.delta[idx]
        self.logw = np.full(self.obj.size, -np.log(self.obj.size))
        ep = self.episode
        for j, (mean, cov) in moments.items():
            sel = np.flatnonzero(self.obj == j)
            if not sel.size:
                continue
            cov = cov + np.diag(self._floor(j) ** 2)
            moved = (ep is not None and ep.cls == j) or (j in self.challengers and self.challengers[j].meas)
            if moved and self.config.move_budget is not None:
                # moved over the next steps (_spend), in a random order: the next resampling
                # drops what is left, which must not be always the same ancestors' copies
                self.queue[j] = [self.rng.permutation(sel), cov]
            elif ep is not None and ep.cls == j:
                self._move(j, sel, cov, ep)
                if prob[j] >= TOUCHED and ep.count >= self.config.touch_steps:
                    self._remember(j, np.exp(self.logw), ep)
            elif moved:
                self._move(j, sel, cov, self.challengers[j])
            else:
                self._set_class_x(sel, j, self.shrink.move(self._class_x(sel, j), mean, cov,
                                                           self.space.x_box(j), self.rng))
                self._geometry(sel)

    def _spend(self, budget):
        """Carry out the queued resample-moves (``move_budget``), the current episode's
        class first, in chunks of rows until ``budget`` likelihood evaluations (rows times
        the episode's measurements and ``ROW_EVALS`` times the walk's steps) are spent, the rest left for
        the next steps. A Metropolis kernel that leaves the episode posterior
        invariant keeps a weighted sample of it weighted right, so a row moved a few
        steps after its resampling, on the episode as it stands then, is as valid as one
        moved at once. A class's snapshot is taken when all its rows have moved."""
        ep = self.episode
        order = sorted(self.queue, key=lambda j: ep is None or j != ep.cls)
        for j in order:
            e = ep if ep is not None and ep.cls == j else self.challengers.get(j)
            rows, cov = self.queue[j]
            rows = rows[self.obj[rows] == j]  # births may have taken some since
            if e is None or not e.meas or not rows.size:
                del self.queue[j]
                continue
            per_row = (len(e.meas) + ROW_EVALS) * (self.walk.max_steps + 1)
            take = min(rows.size, max(MIN_CHUNK, budget // per_row))
            budget -= take * per_row
            self._move(j, rows[:take], cov, e)
            if take < rows.size:
                self.queue[j][0] = rows[take:]
            else:
                del self.queue[j]
                if e is ep and self.prob[j] >= TOUCHED and ep.count >= self.config.touch_steps:
                    self._remember(j, np.exp(self.logw), ep)
            if budget <= 0:
                break

    def _set_class_x(self, sel, j, x):
        for k, col in enumerate(self.cols[j]):  # (a column at a time: np.ix_ is 3 times slower)
            self.theta[sel, col] = x[:, k]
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

        x, cur_ll, ep.scale = self.walk.move(x, target(x, cur_ll), target, cov, self.space.x_box(j), self.rng,
                                             self.stats, ep.scale)
        self._set_class_x(sel, j, x)
        self._geometry(sel)
        self.ep_ll[sel], self.ep_ok[sel] = cur_ll, True

    # -- the environment model --------------------------------------------------------
    def environment(self):
        """Every touched object's estimate (``ObjectEstimate``, in the prior's order) and
        the probe length's (``ProbeEstimate``): the filter's online environment model."""
        self.settle()
        memory, c_memory = list(self.memory), self.c_memory
        ep = self.episode
        if ep is not None and ep.snapshot is not None:  # the object touched at the end
            memory[ep.cls] = ep.snapshot
            c_memory = (ep.snapshot.mean[-1], ep.snapshot.cov[-1, -1])
        for waiting, by in self.pending:  # snapshots whose successor's episode has not ended
            if memory[by] is None or not self._explains(by, memory[by], waiting):
                memory[waiting.cls] = waiting.snapshot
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


class Run:
    """A run fed one sample at a time, a file's rows or a live stream's:
    ``step(t, p, q, wrench)`` filters it (time strictly increasing) and returns
    P(O_k = j) for ``names``; ``result()`` is the ``RunResult`` of the steps so far. ``run``
    is this over a file, so a file and its stream give the same probabilities."""

    def __init__(self, prior, config=FilterConfig(), seed=0, backend=None):
        self.filter = ParticleFilter(prior, config, seed, backend)
        self.prior, self.config, self.seed = prior, config, seed
        self.names = tuple(self.filter.names)
        self.t, self.measurements, self.prob = [], [], []
        self.filter_s = 0.0

    def __len__(self):
        return len(self.t)

    def step(self, t, p, q, wrench, settle=True):
        """Filter one sample; with ``settle`` False its housekeeping waits for ``settle()``
        (or the next step): a live caller gives the answer out first."""
        t = float(t)
        if self.t and not t > self.t[-1]:
            raise ValueError(f"time {t!r} is not after the previous sample's {self.t[-1]!r}")
        t0 = time.perf_counter()
        meas = Measurement.from_sample(p, q, wrench)
        prob, _ = self.filter.update(meas)
        if settle:
            self.filter.settle()
        self.filter_s += time.perf_counter() - t0
        self.t.append(t)
        self.measurements.append(meas)
        self.prob.append(prob)
        return prob

    def settle(self):
        t0 = time.perf_counter()
        self.filter.settle()
        self.filter_s += time.perf_counter() - t0

    def estimate(self, j):
        """Class j's current estimate (its weighted particles' mean and std, by the prior
        file's parameter names, and the probe length's): cheap enough for every step."""
        pf = self.filter
        m = _class_moments(pf.obj, pf.logw, pf.theta, pf.c, j)
        if m is None:
            return None
        mean, std = m
        out = {"probe_length": {"mean": float(mean[-1]), "std": float(std[-1])}}
        if j:
            kind = KINDS[self.prior.objects[j - 1].kind]
            out["params"] = {p: float(mean[col]) for p, col in zip(kind.params, kind.columns)}
            out["std"] = {p: float(std[col]) for p, col in zip(kind.params, kind.columns)}
        return out

    def result(self, refine=True, timings=None):
        """The ``RunResult`` of the steps so far: with ``refine`` the environment model
        is the batch refinement of the online one (``refine.refine_environment``, over the
        float likelihood: a host computation). ``timings``, a dict, receives the wall
        seconds of the filter and of the refinement."""
        if not self.t:
            raise ValueError("no sample has been filtered")
        self.settle()
        pf = self.filter
        t, prob = np.array(self.t), np.array(self.prob)
        objects, probe = pf.environment()
        summary, refine_s = None, 0.0
        if refine and objects:
            objects, probe, summary, refine_s = refine_environment(self.prior, pf.const, self.measurements, prob,
                                                                   objects, probe, t)
        if timings is not None:
            timings.update(filter_s=self.filter_s, refine_s=refine_s)
        return RunResult(names=self.names, t=t, prob=prob, objects=tuple(objects), probe_length=probe,
                         backend=pf.backend.name, particles=self.config.particles, seed=self.seed,
                         stats=dict(pf.stats), sensor_noise=pf.sensor.to_json(), refinement=summary)


@njit(cache=True)
def _moments(obj, w, theta, c, j, out):
    """Class j's weighted sums: out[0] = sum w, out[1:11] the mean of (theta, c), out[11:]
    their variances (two passes)."""
    out[:] = 0.0
    total = 0.0
    for i in range(obj.shape[0]):
        if obj[i] == j:
            total += w[i]
            for k in range(9):
                out[1 + k] += w[i] * theta[i, k]
            out[10] += w[i] * c[i]
    out[0] = total
    if not total > 0.0:
        return
    for k in range(10):
        out[1 + k] /= total
    for i in range(obj.shape[0]):
        if obj[i] == j:
            wi = w[i] / total
            for k in range(9):
                d = theta[i, k] - out[1 + k]
                out[11 + k] += wi * d * d
            d = c[i] - out[10]
            out[20] += wi * d * d


def _class_moments(obj, logw, theta, c, j):
    """(mean, std) (10,) of class j's (theta, c) under the weights, or None if it has no
    mass: one pass over the particles, nothing gathered (a live step's estimate)."""
    out = np.empty(21)
    _moments(obj, np.exp(logw), theta, c, int(j), out)
    if not out[0] > 0.0:
        return None
    return out[1:11], np.sqrt(out[11:])


def run(prior, demo, config=FilterConfig(), seed=0, progress=None, backend=None, refine=True,
        timings=None):
    """Filter a whole ``Demonstration`` (its labels unread) under ``prior``; returns the
    ``RunResult``. ``progress(k, T)`` is called now and then on long runs; ``backend`` as
    for ``ParticleFilter``; ``refine`` and ``timings`` as for ``Run.result`` (the timings
    are not in the result, which the same seed reproduces exactly)."""
    r = Run(prior, config, seed, backend)
    T = len(demo)
    for k in range(T):
        r.step(demo.t[k], demo.p[k], demo.q[k], demo.wrench[k])
        if progress is not None and (k % 100 == 0 or k == T - 1):
            progress(k + 1, T)
    return r.result(refine, timings)


__all__ = ["ConfigError", "FilterConfig", "ParticleFilter", "Run", "run", "NO_CONTACT"]
