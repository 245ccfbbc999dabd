"""The object kinds of ``docs/interfaces.md``: one table, shared by every backend.

Every object's parameters live in one row of 9 columns, ``PARAMS``; a sphere's or a
cylinder's radius ``r`` is stored in column ``a``. A quadric's surface in its own frame
{e} is f(x) = sum_i l_i x_i^2 + delta = 0 with l_i = sign_i / s_i^2 (s = semi-axes),
and free space is f > 0 (the solid is f <= 0). The plane is z = 0, free space z > 0.
"""
from dataclasses import dataclass

import numpy as np

from .frames import euler_to_R

PARAMS = ("px", "py", "pz", "thx", "thy", "thz", "a", "b", "c")
COL = {name: i for i, name in enumerate(PARAMS)}
MIN_SEMI_AXIS = 1e-3  # m; shape draws are clipped to this so no quadric degenerates


@dataclass(frozen=True)
class Kind:
    name: str
    code: int
    params: tuple  # the parameter names that matter, as a prior file spells them
    signs: tuple = (0, 0, 0)  # sign of l_i per axis (0: no term, a cylinder's axis)
    delta: float = -1.0
    semi: tuple = ("a", "b", "c")  # the column each axis's semi-axis comes from

    @property
    def columns(self):
        """Columns of PARAMS that this kind's parameters occupy (``r`` -> ``a``)."""
        return tuple(COL["a" if p == "r" else p] for p in self.params)

    @property
    def is_plane(self):
        return self.name == "plane"

    @property
    def unbounded(self):
        """Whether the surface goes on for ever (a plane, any cylinder, hyperboloid or
        cone): a real object of the kind ends where the model does not say."""
        return self.name not in ("sphere", "ellipsoid")


_XYZ = PARAMS[:6]  # the pose
KINDS = {k.name: k for k in (
    Kind("plane", 0, ("pz", "thx", "thy")),
    Kind("sphere", 1, ("px", "py", "pz", "r"), (1, 1, 1), -1.0, ("a", "a", "a")),
    Kind("cylinder", 2, ("px", "pz", "thx", "thz", "r"), (1, 0, 1), -1.0, ("a", "a", "a")),
    Kind("ellipsoid", 3, _XYZ + ("a", "b", "c"), (1, 1, 1), -1.0),
    Kind("hyperboloid1", 4, _XYZ + ("a", "b", "c"), (1, 1, -1), -1.0),
    Kind("hyperboloid2", 5, _XYZ + ("a", "b", "c"), (-1, -1, 1), -1.0),
    Kind("cone", 6, _XYZ + ("a", "b", "c"), (1, 1, -1), 0.0),
    Kind("elliptic_cylinder", 7, ("px", "pz", "thx", "thy", "thz", "a", "c"), (1, 0, 1), -1.0),
    Kind("hyperbolic_cylinder", 8, ("px", "pz", "thx", "thy", "thz", "a", "c"), (1, 0, -1), -1.0),
)}
PLANE = KINDS["plane"].code
_BY_CODE = {k.code: k for k in KINDS.values()}


def geometry(code, theta):
    """log_lik's per-particle arguments of rows theta (n, 9) of kind codes ``code`` (n,):
    (code, R_e, p_e, l, delta), the host's part of the datapath."""
    l, delta = shape_terms(code, theta)
    return code, euler_to_R(theta[:, 3], theta[:, 4], theta[:, 5]), np.ascontiguousarray(theta[:, :3]), l, delta


def params_row(params):
    """The 9-column row (PARAMS) of a kind's named parameters (``r`` in column ``a``);
    the others 0."""
    row = np.zeros(len(PARAMS))
    for p, v in params.items():
        row[COL["a" if p == "r" else p]] = v
    return row


def shape_terms(kind_code, params):
    """(l, delta) of each row: l (N, 3) = sign_i / s_i^2, delta (N,). Planes get l = 0.

    ``kind_code`` (N,) int, ``params`` (N, 9). Vectorised over rows.
    """
    kind_code = np.asarray(kind_code)
    params = np.asarray(params, dtype=float)
    n = params.shape[0]
    lam = np.zeros((n, 3))
    delta = np.zeros(n)
    one = bool(n) and kind_code.ndim == 1 and bool((kind_code == kind_code[0]).all())  # one kind: no masks
    if one:
        kinds = [_BY_CODE[int(kind_code[0])]] if int(kind_code[0]) in _BY_CODE else []  # (-1: no contact)
    else:
        kinds = KINDS.values()
    for kind in kinds:
        rows = slice(None) if one else kind_code == kind.code
        if kind.is_plane or not (one or rows.any()):
            continue
        for i, (sign, col) in enumerate(zip(kind.signs, kind.semi)):
            if sign:
                s = np.maximum(params[rows, COL[col]], MIN_SEMI_AXIS)
                lam[rows, i] = sign / (s * s)
        delta[rows] = kind.delta
    return lam, delta
