"""The environment memory (beyond the paper): what the filter keeps of a touched object.

An object's posterior over x = (theta_active, c) is kept as a Gaussian mixture fitted to
the equally weighted particle sample of its episode (``ObjectMemory.fit``), not as one
Gaussian: a wide or curved posterior (a radius the path hardly excites, a tilt traded
against the probe length) keeps its shape, and a one-component fit is the moments. P_init
draws a touched object from its memory conditioned on the probe length (``conditional``),
and the resample-move's target evaluates it (``logpdf``).

``Episode`` holds the measurements of the current object since its particles were born.
"""
from dataclasses import dataclass, field

import numpy as np

KEPT, THINNED = 1, 2  # what Episode.add did with a measurement
COMPONENTS = 3  # at most this many mixture components
MIN_SHARE = 0.05  # a component with less weight than this is dropped
EM_ITER = 8


def _chol_logpdf_stack(x, means, L):
    """log N(x_i; mean_ik, L_k L_k^T) of rows x (n, d) for K components at once: means
    (n, K, d) or (K, d), factors L (K, d, d); returns (n, K). One stacked solve."""
    diff = x[:, None, :] - means  # (n, K, d)
    z = np.linalg.solve(L, diff.transpose(1, 2, 0))  # (K, d, n)
    logdet = np.sum(np.log(np.diagonal(L, axis1=1, axis2=2)), axis=1)
    out = -0.5 * np.sum(z * z, axis=1) - logdet[:, None] - 0.5 * x.shape[1] * np.log(2 * np.pi)
    return np.ascontiguousarray(out.T)  # C order: the reductions over rows that follow sum in that order


def gauss_logpdf(x, mean, cov):
    """log N(x_i; mean_i, cov) for rows x (n, d), mean (n, d) or (d,)."""
    mean = np.asarray(mean, float)
    return _chol_logpdf_stack(x, mean[..., None, :], np.linalg.cholesky(cov)[None])[:, 0]


def _logsumexp_rows(a):
    m = np.max(a, axis=1, keepdims=True)
    m = np.where(np.isfinite(m), m, 0.0)
    return (m + np.log(np.sum(np.exp(a - m), axis=1, keepdims=True)))[:, 0]


@dataclass
class ObjectMemory:
    """A Gaussian mixture over (theta_active, c): weights (K,), means (K, d), covs (K, d, d).
    The last coordinate is the probe length c."""
    weights: np.ndarray
    means: np.ndarray
    covs: np.ndarray
    seen: tuple = None  # (lo, hi) (3,) each: the box of the contacts seen, in the object's frame
    _chols: dict = field(default_factory=dict, init=False, repr=False, compare=False)  # (conditional's, marginals')

    def _cond_chols(self, dims=None):
        """The Cholesky factors (K, d-1, d-1) of theta_active | c's covariances (which do
        not depend on c), or of their ``dims`` marginals: computed once per memory."""
        key = None if dims is None else tuple(int(i) for i in dims)
        if key not in self._chols:
            if key is None:
                chols = []
                for S in self.covs:
                    s_tc, s_cc = S[:-1, -1], S[-1, -1]
                    cond = S[:-1, :-1] - np.outer(s_tc, s_tc) / s_cc
                    chols.append(np.linalg.cholesky(cond + 1e-18 * np.eye(cond.shape[0])))
                self._chols[key] = np.stack(chols)
            else:
                self._chols[key] = np.stack([np.linalg.cholesky((L @ L.T)[np.ix_(dims, dims)])
                                             for L in self._cond_chols()])
        return self._chols[key]

    @classmethod
    def gaussian(cls, mean, cov):
        return cls(np.ones(1), np.asarray(mean, float)[None], np.asarray(cov, float)[None])

    @classmethod
    def fit(cls, x, floor, components=COMPONENTS, rng=None):
        """EM fit to the equally weighted sample x (n, d); ``floor`` (d,) stds added to
        every component's diagonal (the memory is never sharper than the floor). The
        components start at quantiles of the sample's principal direction, so the fit is
        deterministic; components below MIN_SHARE are dropped (K = 1: the moments)."""
        x = np.asarray(x, float)
        n, d = x.shape
        floor2 = np.diag(np.asarray(floor, float) ** 2)
        mean = x.mean(axis=0)
        cov = np.cov(x, rowvar=False).reshape(d, d) + floor2
        K = min(components, max(1, n // (5 * (d + 1))))
        if K == 1:
            return cls.gaussian(mean, cov)
        _, vec = np.linalg.eigh(cov)
        proj = (x - mean) @ vec[:, -1]
        edges = np.quantile(proj, np.linspace(0, 1, K + 1))
        resp = np.stack([(proj >= edges[k]) & (proj <= edges[k + 1]) for k in range(K)], axis=1).astype(float)
        resp /= resp.sum(axis=1, keepdims=True)
        for _ in range(EM_ITER):
            w = resp.sum(axis=0)
            keep = w >= MIN_SHARE * n
            resp, w = resp[:, keep], w[keep]
            means = (resp.T @ x) / w[:, None]
            covs = np.empty((w.size, d, d))
            for k in range(w.size):
                dx = x - means[k]
                covs[k] = (dx * resp[:, k:k + 1]).T @ dx / w[k] + floor2
            weights = w / n
            logp = np.log(weights) + _chol_logpdf_stack(x, means, np.linalg.cholesky(covs))
            resp = np.exp(logp - _logsumexp_rows(logp)[:, None])
        return cls(weights, means, covs)

    @property
    def mean(self):
        return self.weights @ self.means

    @property
    def cov(self):
        dm = self.means - self.mean
        return np.einsum("k,kij->ij", self.weights, self.covs) + (dm * self.weights[:, None]).T @ dm

    def sample(self, n, rng):
        """n draws of (theta_active, c) from the mixture (n, d)."""
        k = np.minimum(np.searchsorted(np.cumsum(self.weights), rng.random(n)), self.weights.size - 1)
        z = rng.standard_normal((n, self.means.shape[1]))
        chols = np.linalg.cholesky(self.covs)
        return self.means[k] + np.einsum("nij,nj->ni", chols[k], z)

    def logpdf(self, x):
        """log density of rows x (n, d)."""
        if "full" not in self._chols:
            self._chols["full"] = np.linalg.cholesky(self.covs)
        return _logsumexp_rows(np.log(self.weights) + _chol_logpdf_stack(x, self.means, self._chols["full"]))

    def conditional(self, c):
        """theta_active | c as a mixture per row: (log weights (n, K), means (n, K, d-1),
        Cholesky factors (K, d-1, d-1))."""
        c = np.asarray(c, float)
        logw, means = [], []
        for w, mu, S in zip(self.weights, self.means, self.covs):
            s_tc, s_cc = S[:-1, -1], S[-1, -1]
            logw.append(np.log(w) - 0.5 * (c - mu[-1]) ** 2 / s_cc - 0.5 * np.log(2 * np.pi * s_cc))
            means.append(mu[:-1] + np.outer(c - mu[-1], s_tc / s_cc))
        logw = np.stack(logw, axis=1)
        logw -= _logsumexp_rows(logw)[:, None]
        return logw, np.stack(means, axis=1), self._cond_chols()

    def sample_given_c(self, c, rng, cond=None):
        """A draw of theta_active for each c (``cond``: ``conditional(c)``, if known)."""
        logw, means, chols = self.conditional(c) if cond is None else cond
        n = logw.shape[0]
        u = rng.random(n)
        k = np.minimum(np.sum(np.cumsum(np.exp(logw), axis=1) < u[:, None], axis=1), logw.shape[1] - 1)
        z = rng.standard_normal((n, means.shape[2]))
        return means[np.arange(n), k] + np.einsum("nij,nj->ni", chols[k], z)

    def logpdf_given_c(self, theta, c, dims=None, cond=None):
        """log p(theta_active | c) of rows; with ``dims``, the marginal of those
        coordinates of theta_active (theta still holds them all)."""
        logw, means, chols = self.conditional(c) if cond is None else cond
        if dims is not None:
            if len(dims) == 0:
                return np.zeros(theta.shape[0])
            theta, means = theta[:, dims], means[:, :, dims]
            chols = self._cond_chols(dims)  # (cond is this memory's conditional: its factors are kept)
        return _logsumexp_rows(logw + _chol_logpdf_stack(theta, means, chols))

    def c_moments(self):
        """(mean, variance) of the probe length."""
        return float(self.mean[-1]), float(self.cov[-1, -1])


@dataclass
class Episode:
    """The current object's measurements since its particles were born, thinned by
    doubling the stride. Its prior is P_init as the memories held at its start: they
    change only when an episode ends."""
    cls: int
    meas: list
    stride: int = 1
    count: int = 0
    snapshot: ObjectMemory = None  # the latest posterior, committed when the episode ends
    scale: float = None  # its moves' random-walk scale, carried from move to move (moves.RandomWalk)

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
