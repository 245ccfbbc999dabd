"""Resampling schemes: each returns N ancestor indices for normalised weights w (N,)."""
import numpy as np


def _search(cdf, u):
    # Guard the classic round-off bug: the last cumulative weight may be below 1.
    return np.minimum(np.searchsorted(cdf, u, side="right"), cdf.size - 1)


def systematic(w, rng):
    n = w.size
    return _search(np.cumsum(w), (rng.random() + np.arange(n)) / n)


def stratified(w, rng):
    n = w.size
    return _search(np.cumsum(w), (rng.random(n) + np.arange(n)) / n)


def multinomial(w, rng):
    return _search(np.cumsum(w), np.sort(rng.random(w.size)))


def residual(w, rng):
    n = w.size
    counts = np.floor(n * w).astype(np.int64)
    idx = np.repeat(np.arange(n), counts)
    rest = n - idx.size
    if rest:
        resid = n * w - counts
        idx = np.concatenate([idx, _search(np.cumsum(resid / resid.sum()), np.sort(rng.random(rest)))])
    return idx


RESAMPLERS = {"systematic": systematic, "stratified": stratified,
              "multinomial": multinomial, "residual": residual}
