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
- ``LiuWest``: kernel shrinkage (Liu-West 2001, a = (3d - 1) / (2d), h^2 = 1 - a^2) for
  the classes that only wait to be needed: cheap, keeps the mean and the covariance.
"""
from dataclasses import dataclass

import numpy as np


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


@dataclass
class LiuWest:
    discount: float = 0.95  # Liu-West d

    def move(self, x, mean, cov, box, rng):
        d = self.discount
        a = (3 * d - 1) / (2 * d)
        h = np.sqrt(1 - a * a)
        x = a * x + (1 - a) * mean + h * rng.standard_normal(x.shape) @ np.linalg.cholesky(cov).T
        return np.clip(x, box[0], box[1])
