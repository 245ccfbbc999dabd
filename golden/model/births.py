"""Births (beyond the paper): where the filter's fresh particles come from.

P_init (eq. 24's redraw) is the prior of a fresh particle of object j: c from the latest
probe-length posterior (or its prior box), then theta_j from j's memory conditioned on c
(a touched object is where it was seen) or uniform in j's prior box. A memory can be
wrong (a local patch of an elliptic cylinder is also a circular one's), so a touched
object keeps a small ``relocation`` share uniform in its box: the prior probability
that it is elsewhere. Small, because objects do not move: a table seen at z = 0 is not
to be found 9 cm higher on a ball's flat top (the share's log, -9.2 nats at 1e-4, is
what a relocation must win by). The share of fresh particles drawn there, SEARCH (and
RESET_SEARCH after a reset, when no hypothesis explained the data), is the proposal's,
not the prior's: the weights carry the ratio.

A 10-parameter object drawn from its prior box almost never lies within a few s_d of the
probe tip with the right normal, so fresh particles are drawn from a proposal built from
the current measurement, and carry the importance weight P_init / proposal, so the
posterior stays exact:

    q(x) = alpha P_init(x) + (1 - alpha) P_init(u, c) N(pos; pos*(u, c, z_k), Sigma)

x = (theta_active, c); pos the object's active position coordinates (px, py, pz), u the
rest (orientation and shape). The measurement's component draws u and c from P_init and
places the object so that its surface passes through the measured tip X = p_m + c z
with its normal along the measured force (``surface_point``: the point of the surface
whose normal is n_e = R_e^T f / |f|, the point p = s Lambda^-1 n_e); Sigma is s_d
along the normal and the friction cone's angle times the surface's size across it. The
weight P_init / q depends only on the position block:
P(pos | u, c) / (alpha P(pos | u, c) + (1 - alpha) N(pos; pos*, Sigma)) <= 1 / alpha.
"""
import numpy as np

from .frames import euler_to_R
from .kinds import KINDS, shape_terms
from .memory import gauss_logpdf

ALPHA = 0.25  # P_init's share of the proposal (the defensive component)
RELOCATION = 1e-4  # a touched object's P_init: this share uniform in its box, the rest its memory
SEARCH = 0.05  # the share of a touched object's fresh particles drawn anywhere in its box
RESET_SEARCH = 0.5  # ... in a reset's redraw (no hypothesis explained the data: a memory may be wrong)
POS = np.arange(3)  # px, py, pz in kinds.PARAMS
MIN_FORCE = 0.5  # N: below this the force's direction says nothing; the probe axis is used


class Space:
    """The parameter space of a prior: per class (0 = no contact) the kind, the box and
    the active columns (the kind's parameters whose prior box has a width)."""

    def __init__(self, prior):
        kinds = [KINDS[o.kind] for o in prior.objects]
        self.kinds = [None] + kinds
        self.n_obj = len(kinds)
        self.kind_of = np.array([-1] + [k.code for k in kinds], dtype=np.int64)
        boxes = [o.box() for o in prior.objects]
        self.lo = np.array([np.zeros(9)] + [b[0] for b in boxes])
        self.hi = np.array([np.zeros(9)] + [b[1] for b in boxes])
        self.cols = [None] + [np.array([c for c in k.columns if self.hi[j, c] > self.lo[j, c]], dtype=np.int64)
                              for j, k in enumerate(kinds, start=1)]
        self.c_box = np.array(prior.probe_length, dtype=float)
        # per class: the active position columns, the rest's indices into cols, and the
        # position columns as a mask over theta's nine (the births' proposal moves these)
        self.ipos = [None] + [np.intersect1d(c, POS) for c in self.cols[1:]]
        self.rest = [None] + [np.flatnonzero(~np.isin(c, POS)) for c in self.cols[1:]]
        self.pos_mask = [None] + [np.isin(np.arange(9), ip) for ip in self.ipos[1:]]

    def x_box(self, j):
        """(low, high) of class j's x = (theta_active, c)."""
        return (np.append(self.lo[j, self.cols[j]], self.c_box[0]),
                np.append(self.hi[j, self.cols[j]], self.c_box[1]))


class Births:
    """Draws from P_init or from the measurement-driven proposal, with log P_init / q."""

    def __init__(self, space, noise, rng, relocation=RELOCATION):
        self.space, self.rng, self.relocation = space, rng, relocation
        self.s_d, self.mu = noise.distance, noise.friction

    # -- P_init ---------------------------------------------------------------------
    def _draw_c(self, n, c_memory):
        box = self.space.c_box
        if c_memory is None:
            return self.rng.uniform(box[0], box[1], n)
        mu, var = c_memory  # the probe is the tool's, not an object's: its posterior carries over
        return np.clip(mu + np.sqrt(var) * self.rng.standard_normal(n), box[0], box[1])

    def _draw_theta(self, j, c, memory, cond, share):
        """Rows of class j's theta: from its memory given c, or (``share`` of them, and
        all for an object not touched) uniform in its box."""
        sp = self.space
        theta = self.rng.uniform(sp.lo[j], sp.hi[j], (c.size, 9))
        if memory is not None:  # a touched object is where it was seen (or, relocated, anywhere)
            seen = self.rng.random(c.size) >= share
            theta[np.ix_(seen, sp.cols[j])] = memory.sample_given_c(c, self.rng, cond)[seen]
        return np.clip(theta, sp.lo[j], sp.hi[j])

    def _theta_logpdf(self, j, x, c, memory, cond, dims=None, relocation=None, parts=None):
        """log P_init(theta_active | c) of rows x (n, d) (the ``dims`` marginal): the
        memory's mixture, and the box's uniform ``relocation`` share (a memory can be
        wrong: another object's contact taken for this one's). ``parts``: the
        (box, memory) log densities of ``_theta_parts`` when known."""
        log_box, log_mem = self._theta_parts(j, x, c, memory, cond, dims) if parts is None else parts
        if log_mem is None:
            return log_box
        eps = self.relocation if relocation is None else relocation
        return np.logaddexp(np.log1p(-eps) + log_mem, np.log(eps) + log_box)

    def _theta_parts(self, j, x, c, memory, cond, dims=None):
        """The box's and the memory's log densities of rows x (the memory's None
        without one), which ``_theta_logpdf`` mixes."""
        sp = self.space
        cols = sp.cols[j]
        dims = np.arange(cols.size) if dims is None else dims
        log_box = np.full(c.size, -np.sum(np.log(sp.hi[j, cols[dims]] - sp.lo[j, cols[dims]])))
        if memory is None:
            return log_box, None
        return log_box, memory.logpdf_given_c(x, c, dims=dims, cond=cond)

    def init_logpdf(self, j, x, memory, c_memory):
        """log P_init of class j's rows x = (theta_active, c) (n, d+1); -inf outside the box."""
        lo, hi = self.space.x_box(j)
        inside = np.all((x >= lo) & (x <= hi), axis=1)
        c = x[:, -1]
        if c_memory is None:
            log_p = np.full(c.size, -np.log(hi[-1] - lo[-1]))
        else:
            log_p = gauss_logpdf(c[:, None], np.array([c_memory[0]]), np.array([[c_memory[1]]]))
        cond = memory.conditional(c) if memory is not None else None
        log_p = log_p + self._theta_logpdf(j, x[:, :-1], c, memory, cond)
        return np.where(inside, log_p, -np.inf)

    # -- the proposal -----------------------------------------------------------------
    def draw(self, obj, memory, c_memory, meas=None, search=SEARCH):
        """Fresh particles of classes ``obj`` (n,): theta (n, 9), c (n,) and the log
        importance weight log P_init / q (n,) (0 where drawn from P_init alone: no
        contact). ``search``: the share of a touched object's draws taken anywhere in
        its box (its prior share there is ``relocation``, much smaller: the weights
        carry the ratio, so a relocation is looked for often and believed only when
        the data need it)."""
        sp, rng, n = self.space, self.rng, obj.size
        c = self._draw_c(n, c_memory)
        theta = np.zeros((n, 9))
        log_ratio = np.zeros(n)
        for j in range(1, sp.n_obj + 1):
            sel = np.flatnonzero(obj == j)
            if not sel.size:
                continue
            mem = memory[j]
            cond = mem.conditional(c[sel]) if mem is not None else None
            share = max(search, self.relocation) if mem is not None else None
            th = self._draw_theta(j, c[sel], mem, cond, share)
            cols, ipos, rest = sp.cols[j], sp.ipos[j], sp.rest[j]
            if meas is not None and ipos.size:
                star, chol = self._target(j, th, c[sel], meas, ipos)
                from_meas = rng.random(sel.size) >= ALPHA
                z = rng.standard_normal((sel.size, ipos.size))
                moved = star + np.einsum("nij,nj->ni", chol, z)
                th[from_meas[:, None] & sp.pos_mask[j][None]] = moved[from_meas].ravel()
            x = th[:, cols]
            inside = np.all((x >= sp.lo[j, cols]) & (x <= sp.hi[j, cols]), axis=1)
            parts = self._theta_parts(j, x, c[sel], mem, cond)
            log_p = self._theta_logpdf(j, x, c[sel], mem, cond, parts=parts)  # P_init(theta | c)
            log_q = self._theta_logpdf(j, x, c[sel], mem, cond, relocation=share, parts=parts)  # the draw's
            if meas is not None and ipos.size:  # u as drawn, the position from the mixture
                log_qu = self._theta_logpdf(j, x, c[sel], mem, cond, dims=rest, relocation=share)
                log_n = _chol_logpdf_rows(th[:, ipos], star, chol)
                log_q = log_qu + np.logaddexp(np.log(ALPHA) + log_q - log_qu, np.log1p(-ALPHA) + log_n)
            with np.errstate(invalid="ignore"):
                log_ratio[sel] = np.where(inside, log_p - log_q, -np.inf)
            theta[sel] = th
        return theta, c, log_ratio

    def _target(self, j, th, c, meas, ipos):
        """pos* (n, |ipos|) and the Cholesky factor of Sigma (n, |ipos|, |ipos|)."""
        kind = self.space.kinds[j]
        n = c.size
        X = meas.p_m + c[:, None] * meas.R_m[:, 2]
        f = meas.force
        nf = np.linalg.norm(f)
        nhat = f / nf if nf > MIN_FORCE else -meas.R_m[:, 2]
        R = euler_to_R(th[:, 3], th[:, 4], th[:, 5])
        p_e, size = surface_frame(kind, th, R, X, nhat, self._centre(j))
        # Sigma (world): s_d along the normal, the friction cone's angle times the size across
        s_t = np.clip(0.5 * size * max(self.mu, 0.05), 2 * self.s_d, 0.02)
        P = np.eye(3) - np.outer(nhat, nhat)
        S = self.s_d**2 * np.outer(nhat, nhat)[None] + (s_t**2)[:, None, None] * P[None]
        S = S[:, ipos][:, :, ipos] + 1e-12 * np.eye(ipos.size)
        if kind.is_plane:  # pz alone: the plane through X; its error is the tip's along the normal
            S = np.full((n, 1, 1), self.s_d**2)
        return p_e[:, ipos], np.linalg.cholesky(S)

    def _centre(self, j):
        return 0.5 * (self.space.lo[j, :3] + self.space.hi[j, :3])


def _chol_logpdf_rows(x, mean, chol):
    """log N(x_i; mean_i, L_i L_i^T) with a factor per row."""
    z = np.linalg.solve(chol, (x - mean)[:, :, None])[:, :, 0]
    logdet = np.sum(np.log(np.diagonal(chol, axis1=1, axis2=2)), axis=1)
    return -0.5 * np.sum(z * z, axis=1) - logdet - 0.5 * x.shape[1] * np.log(2 * np.pi)


def surface_frame(kind, th, R, X, nhat, centre):
    """Where the object's frame must be so that its surface passes through the world
    points X (n, 3) with outward normal ``nhat`` (3,), for the orientation and shape in
    th (n, 9) (R their rotations): p_e (n, 3), and the surface's size (n,) (the scale of
    how far a normal error moves the point). Where no point of the surface has that
    normal (a hyperboloid's or a cone's), the nearest vertex or generator is used: any
    deterministic choice keeps the proposal's density exact."""
    n = X.shape[0]
    n_e = np.einsum("nji,j->ni", R, nhat)  # R^T nhat per row
    if kind.is_plane:  # z_e = 0 through X: pz = (n_w . X) / n_w[2], n_w = R e_z
        nw = R[:, :, 2]
        p_e = np.zeros((n, 3))
        p_e[:, 2] = np.sum(nw * X, axis=1) / np.where(np.abs(nw[:, 2]) > 1e-6, nw[:, 2], 1e-6)
        return p_e, np.full(n, 1.0)
    l, delta = shape_terms(np.full(n, kind.code), th)
    axial = np.array([s == 0 for s in kind.signs])  # a cylinder's axis: no term
    ne = np.where(axial[None], 0.0, n_e)
    safe_l = np.where(l == 0, 1.0, l)
    ps = np.zeros((n, 3))
    if kind.delta == 0.0:  # cone: the generator whose normal is n_e, nearest the box centre
        ps = _cone_point(l, ne, R, X, centre)
    else:
        s2 = np.sum(np.where(axial[None], 0.0, ne * ne / safe_l), axis=1)  # p = s Lambda^-1 n_e
        ok = s2 > 1e-9
        s = np.sqrt(-delta / np.where(ok, s2, 1.0))
        ps = np.where(ok[:, None], s[:, None] * ne / safe_l, _vertex(l, ne))
        ps = np.where(axial[None], 0.0, ps)
    p_e = X - np.einsum("nij,nj->ni", R, ps)
    if axial.any():  # slide along the axis to the frame's reference plane (py = 0)
        a = R[:, :, int(np.flatnonzero(axial)[0])]
        t = np.where(np.abs(a[:, 1]) > 0.1, p_e[:, 1] / np.where(np.abs(a[:, 1]) > 0.1, a[:, 1], 1.0), 0.0)
        p_e = p_e - t[:, None] * a
    semi = 1.0 / np.sqrt(np.abs(np.where(l == 0, np.inf, l)))
    return p_e, np.max(np.where(axial[None], 0.0, semi), axis=1)


def _vertex(l, ne):
    """A vertex of the surface on the axis with a positive l_i (for delta = -1), the one
    the normal leans to most: (+-1 / sqrt(l_i)) e_i."""
    score = np.where(l > 0, np.abs(ne) / np.sqrt(np.where(l > 0, l, 1.0)), -np.inf)
    i = np.argmax(score, axis=1)
    out = np.zeros_like(ne)
    rows = np.arange(ne.shape[0])
    sign = np.where(ne[rows, i] < 0, -1.0, 1.0)
    out[rows, i] = sign / np.sqrt(l[rows, i])
    return out


def _cone_point(l, ne, R, X, centre):
    """Cone sum l_i x_i^2 = 0 (l_2 < 0): the generator p = t g, g = (cos/sqrt(l0),
    sin/sqrt(l1), 1/sqrt(-l2)), whose normal Lambda p = t (sqrt(l0) cos, sqrt(l1) sin,
    -sqrt(-l2)) is closest to n_e; t's sign from n_e's z, its size putting the apex
    nearest the box centre (and at least 2 cm from X)."""
    a, b, c = 1 / np.sqrt(l[:, 0]), 1 / np.sqrt(l[:, 1]), 1 / np.sqrt(-l[:, 2])
    sgn = np.where(ne[:, 2] > 0, -1.0, 1.0)
    ang = np.arctan2(sgn * ne[:, 1] * b, sgn * ne[:, 0] * a)
    g = np.stack([a * np.cos(ang), b * np.sin(ang), c], axis=1)
    Rg = np.einsum("nij,nj->ni", R, g)
    t = np.sum(Rg * (X - centre), axis=1) / np.sum(g * g, axis=1)
    t_min = 0.02 / np.linalg.norm(g, axis=1)
    t = sgn * np.maximum(np.where(np.sign(t) == sgn, np.abs(t), 0.0), t_min)
    return t[:, None] * g
