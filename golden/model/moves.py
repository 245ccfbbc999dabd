"""Moves against impoverishment after a resampling (static parameters lose distinct
values at every one), as small classes in the manner of Chopin's ``particles``.

- ``RandomWalk``: resample-move (Gilks-Berzuini 2001), random-walk Metropolis on the
  episode's exact posterior. The proposal is scaled by the class's own weighted
  covariance (2.38 / sqrt(d), Roberts-Gelman-Gilks), so it follows the posterior's
  ridges (a probe length traded against a plane's height and tilt); the scale adapts to
  the population's acceptance between steps and carries over to the episode's next move,
  and steps go on while few particles moved (an adaptive SMC kernel: each step leaves
  the target invariant). A cloud that collapsed onto few ancestors has a covariance far
  narrower than its posterior; its high acceptance then grows the scale move after
  move until the cloud spreads over the posterior again.
- ``Tempering``: a class whose cloud fits a new measurement badly (its weights'
  effective size collapses) is carried into it by adaptive tempering (Del Moral,
  Doucet, Jasra 2006): L(z_k)^phi with phi raised from 0 to 1 in steps that halve the
  effective size, each followed by resampling within the class and ``RandomWalk`` on
  the episode posterior times L(z_k)^phi. The product of the steps' mean incremental
  weights estimates the class's predictive likelihood from a cloud that fits z_k, where
  one reweighting estimates it from the few particles that happened to fit.
- ``LiuWest``: kernel shrinkage (Liu-West 2001, a = (3d - 1) / (2d), h^2 = 1 - a^2) for
  the classes that only wait to be needed: cheap, keeps the mean and the covariance.
"""
from dataclasses import dataclass

import numpy as np

from .resample import systematic


@dataclass
class RandomWalk:
    steps: int = 2  # at least this many Metropolis steps per move
    max_steps: int = 3  # ... and at most this many, while the particles have moved less than
    moved: float = 0.5  # ... this expected number of accepted steps each
    low: float = 0.15  # acceptance below this shrinks the next step's scale, above ``high`` grows it
    high: float = 0.45

    min_scale: float = 0.05  # the carried scale stays within these multiples of 2.38 / sqrt(d)
    max_scale: float = 30.0

    def move(self, x, current, target, cov, box, rng, stats, scale=None):
        """Metropolis steps on rows x (n, d); ``current`` = ``target(x)``, where
        ``target(x) -> (log P_init + log L, log L)`` of rows, ``cov`` (d, d) the class's
        covariance, ``box`` (lo, hi) outside which the target is -inf, ``scale`` the
        proposal's scale (default 2.38 / sqrt(d)). Returns the moved x, its log L and
        the adapted scale for the next move."""
        cur, cur_ll = current
        L = np.linalg.cholesky(cov)
        base = 2.38 / np.sqrt(x.shape[1])
        scale = base if scale is None else scale
        total = 0.0
        for step in range(self.max_steps):
            if step >= self.steps and total >= self.moved:
                break
            prop = x + scale * rng.standard_normal(x.shape) @ L.T
            inside = np.all((prop >= box[0]) & (prop <= box[1]), axis=1)
            new, new_ll = np.full(x.shape[0], -np.inf), np.full(x.shape[0], -np.inf)
            if inside.any():
                new[inside], new_ll[inside] = target(prop[inside])
            with np.errstate(invalid="ignore"):
                accept = np.log(rng.random(x.shape[0])) < new - cur
            x = np.where(accept[:, None], prop, x)
            cur = np.where(accept, new, cur)
            cur_ll = np.where(accept, new_ll, cur_ll)
            rate = float(accept.mean())
            total += rate
            stats["moves"] += x.shape[0]
            stats["accepted"] += int(accept.sum())
            scale *= 0.6 if rate < self.low else 1.4 if rate > self.high else 1.0
            scale = float(np.clip(scale, self.min_scale * base, self.max_scale * base))
        return x, cur_ll, scale


def logsumexp(x):
    """log sum exp(x), shifted by its maximum (np.logaddexp.reduce is one element at a time)."""
    m = np.max(x)
    if not np.isfinite(m):
        return m
    return m + np.log(np.sum(np.exp(x - m)))


def _log_ess(b):
    """log of the effective sample size of log weights b (normalised or not)."""
    m = np.max(b)
    w = np.exp(b - m)
    return 2 * np.log(w.sum()) - np.log(np.sum(w * w))


@dataclass
class Tempering:
    drop: float = 0.1  # temper when a measurement leaves less than this share of the class's ESS
    gap: float = 2.0  # nats: a stage brings the class's mean fit at most this far below a perfect fit
    max_stages: int = 16  # at most this many resample-move stages (the last takes what is left)

    def needed(self, b, inc, floor):
        """Whether log weights b (n,) and the measurement's log likelihoods inc (n,) call
        for tempering: the reweighted ESS under ``drop`` times the present one, or the
        class's predictive log likelihood (its mean incremental weight) under ``floor``
        (a cloud that misfits as a whole keeps its ESS). Two passes over the rows: it
        runs for every class on every contact step."""
        top = np.max(b) if b.size > 1 else -np.inf
        if not np.isfinite(top):
            return False
        w = np.exp(b - top)
        v = b + inc
        v_top = np.max(v)
        if not np.isfinite(v_top):
            return True
        u = np.exp(v - v_top)
        sw, su = w.sum(), u.sum()
        log_pred = v_top + np.log(su) - top - np.log(sw)
        return log_pred < floor or su * su / np.sum(u * u) < self.drop * sw * sw / np.sum(w * w)

    def move(self, x, b, inc, at, rng, stats, ideal, max_stages=None):
        """Temper rows x (n, d), log weights b, with the measurement's log likelihoods
        inc, into the measurement; ``ideal`` the log likelihood of a perfect fit, against
        which a stage's share of the misfit is bounded (``gap``), so a cloud that misfits
        as a whole moves toward the fit in stages. ``at(phi, x, idx) -> (x, inc)``:
        resample-move the resampled rows x (their ancestors ``idx`` among the rows given)
        on the episode posterior times L^phi and return them with their inc. Returns (x,
        log weights after the measurement (normalised), log of the class's predictive
        likelihood (its mean incremental weight), the ancestors ``idx``). ``max_stages``
        in place of the class's own."""
        n = b.size
        last = (self.max_stages if max_stages is None else max_stages) - 1
        b = b - logsumexp(b)
        idx = np.arange(n)
        phi, log_z = 0.0, 0.0
        for stage in range(last + 1):
            rest = 1.0 - phi
            goal = np.log(0.5) + _log_ess(b)
            most = min(rest, self.gap / max(ideal - logsumexp(b + inc), self.gap))
            if stage == last:
                d = rest
            elif _log_ess(b + most * inc) >= goal:
                d = most
            else:
                lo, hi = 0.0, most
                for _ in range(30):
                    mid = 0.5 * (lo + hi)
                    lo, hi = (mid, hi) if _log_ess(b + mid * inc) >= goal else (lo, mid)
                d = max(lo, 1e-6 * rest)
            lb = b + d * inc
            s = logsumexp(lb)
            log_z += s
            b, phi = lb - s, phi + d
            stats["temper_stages"] = stats.get("temper_stages", 0) + 1
            if d >= rest:
                break
            pick = systematic(np.exp(b), rng)
            idx, b = idx[pick], np.full(n, -np.log(n))
            x, inc = at(phi, x[pick], idx)
        return x, b, log_z, idx


@dataclass
class LiuWest:
    discount: float = 0.95  # Liu-West d

    def move(self, x, mean, cov, box, rng):
        d = self.discount
        a = (3 * d - 1) / (2 * d)
        h = np.sqrt(1 - a * a)
        x = a * x + (1 - a) * mean + h * rng.standard_normal(x.shape) @ np.linalg.cholesky(cov).T
        return np.clip(x, box[0], box[1])
