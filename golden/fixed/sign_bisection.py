"""One step of design B of ``docs/design/general-root-finder.md``, for its size: the
bisection on the sign of the cleared secular function

    G(lam) = delta prod_j d_j^2 + sum_i u_i prod_(j != i) d_j^2,  d_j = 1 + 2 lam l_j,

which has g's sign where every d_j > 0 (u_i = l_i q_i^2, per particle), in the lane's
normalised variables. Products only, no division: d_j (3), the pairwise products
e_i (3), D = d_0 e_0, their squares (4) and u_i e_i^2 (3).

The words are set by the ranges of a bracket inside (-64, 64) (d < 128, e < 2^13,
D < 2^19, G < 2^39) at 2^-23 to 2^-26, fixed point throughout: what the note's
estimate assumed, for ``make lane-size LANE=sign-step``. Their precision near the
root is not analysed (near a pole G is tiny where it changes sign; a built design B
would need a block exponent, as the bisection lane's Bernstein steps have).
"""
from .dataflow import BOOL, Fmt, Graph

FORMATS = {
    "u": Fmt(31, 20),      # u_i = l'_i q'_i^2 (< 1024)
    "l": Fmt(30, 28),      # l'_i
    "delta": Fmt(2, 0),
    "lam": Fmt(31, 24),    # the bracket [lo, hi] and its midpoint
    "lam_l": Fmt(33, 26),
    "d": Fmt(33, 25),      # d_j (< 128)
    "e": Fmt(40, 26),      # d_j d_k (< 2^13)
    "D": Fmt(46, 26),      # d_0 d_1 d_2 (< 2^19)
    "E": Fmt(53, 26),      # e_i^2 (< 2^26)
    "D2": Fmt(62, 23),     # D^2 (< 2^38)
    "uE": Fmt(62, 25),     # u_i e_i^2 (< 2^36)
    "G": Fmt(64, 24),      # (a node is at most 64 bits: the model holds int64)
}


def sign_step(g, u, l, delta, lo, hi):
    """The step's nodes: {"lo", "hi", "right"} (right: G(mid) > 0, the root above mid)."""
    F = FORMATS
    mid = g.cast(g.wire(g.add(lo, hi, Fmt(32, 24)), Fmt(32, 25), -1), F["lam"], "mid")
    one = g.const(1.0, F["d"])
    d = [g.add(one, g.wire(g.mul(mid, l[i], F["lam_l"]), Fmt(34, 25), 1), F["d"], f"d{i}") for i in range(3)]
    e = [g.mul(d[(i + 1) % 3], d[(i + 2) % 3], F["e"], f"e{i}") for i in range(3)]
    D = g.mul(d[0], e[0], F["D"], "D")
    terms = [g.mul(u[i], g.square(e[i], F["E"]), F["uE"], f"uE{i}") for i in range(3)]
    D2 = g.square(D, F["D2"], "D2")
    dterm = g.mux(g.eq(delta, 0), g.zero(F["D2"]),
                  g.mux(g.lt(delta, g.zero(delta.fmt)), g.sub(g.zero(F["D2"]), D2, F["D2"]), D2))
    G = g.sum(terms + [dterm], F["G"], "G")
    right = g.lt(g.zero(F["G"]), G, "right")
    return {"lo": g.mux(right, mid, lo, "lo_next"), "hi": g.mux(right, hi, mid, "hi_next"), "right": right}


def build_step():
    """The step as a graph: inputs u0-u2, l0-l2, delta, lo, hi; outputs lo, hi, and for
    ``hdl.lane.Lanes`` ``ll`` = the next lo, ``r`` = the next hi, flag_4 = right."""
    F = FORMATS
    g = Graph()
    u = [g.input(f"u{i}", F["u"]) for i in range(3)]
    l = [g.input(f"l{i}", F["l"]) for i in range(3)]
    delta = g.input("delta", F["delta"])
    lo, hi = g.input("lo", F["lam"]), g.input("hi", F["lam"])
    g.input("unused", BOOL, "meas")
    out = sign_step(g, u, l, delta, lo, hi)
    g.output("lo", out["lo"])
    g.output("hi", out["hi"])
    g.output("ll", out["lo"])
    g.output("r", out["hi"])
    g.output("flag_4", out["right"])
    return g
