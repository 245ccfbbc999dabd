"""One pass of the general quadrics' iterating root finder (design D of
``docs/design/general-root-finder.md``): a safeguarded Halley step on

    g(lam) = sum_i l_i q_i^2 / (1 + 2 lam l_i)^2 + delta,

decreasing on the interval where every d_i = 1 + 2 lam l_i > 0, as a dataflow graph.
A particle enters with lam = 0 and the finite bracket [lo, hi] of ``docs/model.md``
and passes through the unit until ``done`` (``iterate`` is the loop, in NumPy).

Everything is in the lane's normalised variables (q' = q / S, l' = l S^2, |l'| <= 1,
lam' = lam / S^2; g is the same function of them). One pass, with p_i = q_i / d_i:

- g = delta + sum_i n_i p_i with n_i = l_i p_i (three divisions and six products at
  full precision: g's rounding is what limits the root, see the note);
- A = sum_i n_i v_i and B = sum_i l_i v_i^2 with v_i = n_i / d_i (g' = -4 A,
  g'' = 24 B), used only for the step, so at lower precision: an error of e in them
  makes the step's error e times the step, which the next pass removes;
- the Newton step N = g / (4 A), the Halley step N / h with h = 1 - 3 N (B / A)
  (1 / h from a table);
- the bracket end of g's sign moves to lam; lam + N / h if it is inside the new
  bracket (its ends included: a step that rounds to zero keeps lam), the end it
  passed if the pass has converged (a root within a rounding of that end), else the
  bracket's midpoint;
- ``done``: converged (|N| and |g| small: the step just taken is within the target),
  the bracket narrow, or g = 0.

A value the step needs that does not fit its word (|v_i| >= 4096, |N| >= 64,
|B / A| >= 4096, h outside [1/4, 4)) is not a saturation: its range is tested first
(comparisons against exact shifts, no products) and the pass bisects instead
(Newton's step where only the Halley correction is out of range). Every other cast that can clip is the graph's
flagged saturation (``evaluate``'s overflow), so no pass gives a wrong value silently.
"""
import numpy as np

from .dataflow import BOOL, Fmt, Graph, evaluate

FORMATS = {
    "q": Fmt(31, 25),      # q' (|q'| < 32)
    "l": Fmt(30, 28),      # l' (|l'| <= 1), the lane's shape
    "l_step": Fmt(18, 16),  # l' in B = sum l'_i v_i^2 (one 18 x 18 chunk)
    "delta": Fmt(2, 0),    # -1, 0 (a cone) or 1
    "lam": Fmt(31, 24),    # lam' and the bracket, in (-64, 64): two 18 x 18 chunks
    "lam_l": Fmt(29, 22),  # lam' l'_i
    "d": Fmt(29, 21),      # d_i = 1 + 2 lam' l'_i (a divisor only)
    "p": Fmt(27, 21),      # p_i = q_i / d_i (|p| < 32, else flagged)
    "n": Fmt(27, 21),      # n_i = l_i p_i
    "t": Fmt(33, 22),      # n_i p_i = l_i p_i^2
    "g": Fmt(35, 22),      # g
    "v": Fmt(27, 14),      # v_i = n_i / d_i (|v| < 4096, else bisect)
    "nv": Fmt(39, 20),     # n_i v_i >= 0
    "A": Fmt(41, 20),      # A = -g' / 4 (a divisor only)
    "lv": Fmt(27, 14),     # l_i v_i
    "lvv": Fmt(44, 16),    # l_i v_i^2
    "B": Fmt(46, 16),      # B = g'' / 24 (a dividend only)
    "c": Fmt(22, 9),       # B / A (|B / A| < 4096, else Newton)
    "Nc": Fmt(44, 24),     # N B / A
    "h": Fmt(47, 24),      # h = 1 - 3 N B / A, Halley's divisor of Newton's step
    "inv_h": Fmt(18, 14),  # 1 / h from a table, h in [1/4, 4) (else Newton)
    "x": Fmt(33, 24),      # the step (|x| <= 4 |N| < 256)
    "cand": Fmt(34, 24),   # lam + x, compared with the bracket before its cast
}
N_TOL = 2.0**-12   # done: the Newton step |g / g'| at most this (lam' units)
G_TOL = 2.0**-10   # ... and |g| at most this (near a pole g' is large where lam is far off)
W_TOL = 2.0**-20   # done: the bracket at most this wide
V_MAX, N_MAX, C_MAX = 12, 6, 12  # log2 of the step words' ranges (above)
H_MIN, H_MAX = 0.25, 4.0
INV_H_STEP_LOG2 = -9  # the 1 / h table's step (1,920 entries: two DP16KD)
PASSES_MAX = 14    # passes before an unconverged particle is flagged
INV_H_TABLE = 1.0 / (H_MIN + np.arange(int((H_MAX - H_MIN) * 2**-INV_H_STEP_LOG2)) * 2.0**INV_H_STEP_LOG2)
INPUTS = ["q0", "q1", "q2", "l0", "l1", "l2", "delta", "lam", "lo", "hi"]


def _abs(g, x):
    """|x| one bit wider (exact)."""
    f = Fmt(x.fmt.width + 1, x.fmt.frac)
    w = g.wire(x, f)
    return g.mux(g.lt(x, g.zero(x.fmt)), g.sub(g.zero(f), w, f), w)


def _below(g, a, b, k):
    """|a| < 2**k b, exactly (b shifted by wiring, no product)."""
    return g.lt(_abs(g, a), g.wire(b, Fmt(b.fmt.width + k, b.fmt.frac), k))


def halley_pass(g, q, l, delta, lam, lo, hi):
    """The pass's nodes from its operands (graph nodes of ``FORMATS``' formats):
    {"lam", "lo", "hi", "done", "raise_lo", "lower_hi", "halley", "bisect"}."""
    F = FORMATS
    one = g.const(1.0, F["d"])
    d = [g.add(one, g.wire(g.mul(lam, l[i], F["lam_l"], f"lam_l{i}"), Fmt(30, 21), 1), F["d"], f"d{i}")
         for i in range(3)]
    p = [g.div(q[i], d[i], F["p"], f"p{i}") for i in range(3)]
    n = [g.mul(l[i], p[i], F["n"], f"n{i}") for i in range(3)]
    t = [g.mul(n[i], p[i], F["t"], f"t{i}") for i in range(3)]
    gv = g.sum(t + [g.cast(delta, F["g"])], F["g"], "g")
    zero = g.zero(F["g"])
    raise_lo, lower_hi = g.lt(zero, gv, "raise_lo"), g.lt(gv, zero, "lower_hi")
    lo_n = g.mux(raise_lo, lam, lo, "lo_next")
    hi_n = g.mux(lower_hi, lam, hi, "hi_next")

    v_ok = g.all_([_below(g, n[i], d[i], V_MAX) for i in range(3)])
    with g.guard(v_ok):
        v = [g.div(n[i], d[i], F["v"], f"v{i}") for i in range(3)]
        A = g.sum([g.mul(n[i], v[i], F["nv"]) for i in range(3)], F["A"], "A")
        lv = [g.mul(g.cast(l[i], F["l_step"]), v[i], F["lv"]) for i in range(3)]
        B = g.sum([g.mul(lv[i], v[i], F["lvv"]) for i in range(3)], F["B"], "B")
        n_ok = g.and_(v_ok, _below(g, gv, A, N_MAX + 2), "newton_ok")
        with g.guard(n_ok):
            N = g.div(gv, g.wire(A, Fmt(43, 20), 2), F["lam"], "newton")
            c_ok = g.and_(n_ok, _below(g, B, A, C_MAX))
            with g.guard(c_ok):
                c = g.div(B, A, F["c"], "b_over_a")
                Nc = g.mul(N, c, F["Nc"], "n_c")
                h = g.sub(g.const(1.0, F["h"]), g.add(g.wire(Nc, Fmt(45, 24), 1), Nc, F["h"]), F["h"], "h")
                h_ok = g.and_(c_ok, g.and_(g.not_(g.lt(h, g.const(H_MIN, F["h"]))),
                                           g.lt(h, g.const(H_MAX, F["h"]))), "halley")
                with g.guard(h_ok):
                    inv_h = g.lut(h, INV_H_TABLE, F["inv_h"], H_MIN, INV_H_STEP_LOG2, "inv_h")
                    xh = g.mul(N, inv_h, F["x"], "x_halley")
            x = g.mux(h_ok, xh, g.wire(N, F["x"]), "x")
            cand = g.add(lam, x, F["cand"], "cand")
    below = g.lt(cand, lo_n)
    inside = g.all_([n_ok, g.not_(below), g.not_(g.lt(hi_n, cand))])
    with g.guard(n_ok):
        near = g.and_(_below(g, N, g.const(N_TOL, F["lam"]), 0), _below(g, gv, g.const(G_TOL, F["g"]), 0))
    near = g.and_(n_ok, near, "near")
    mid = g.cast(g.wire(g.add(lo_n, hi_n, Fmt(32, 24)), Fmt(32, 25), -1), F["lam"], "mid")
    with g.guard(inside):
        stepped = g.cast(cand, F["lam"], "stepped")
    # a converging step that rounds past an end (a root within a bit or two of it) stops there
    end = g.mux(below, lo_n, hi_n)
    lam_n = g.mux(inside, stepped, g.mux(near, end, mid), "lam_next")
    narrow = g.not_(g.lt(g.const(W_TOL, F["lam"]), g.sub(hi_n, lo_n, Fmt(32, 24))))
    done = g.any_([near, narrow, g.eq(gv, 0)])
    return {"lam": lam_n, "lo": lo_n, "hi": hi_n, "done": done, "raise_lo": raise_lo,
            "lower_hi": lower_hi, "halley": g.and_(inside, h_ok), "bisect": g.not_(g.or_(inside, near))}


def build_pass():
    """The pass as a graph: particle inputs ``INPUTS``; outputs lam, lo, hi, done (and
    the bisect and halley bits), and for ``hdl.lane.Lanes`` ``ll`` = the next lam,
    ``r`` = the next lo, flag_4 = done, flag_8 = lo moved, flag_16 = hi moved (the next
    hi is lam or hi by that bit)."""
    F = FORMATS
    g = Graph()
    q = [g.input(f"q{i}", F["q"]) for i in range(3)]
    l = [g.input(f"l{i}", F["l"]) for i in range(3)]
    delta = g.input("delta", F["delta"])
    lam, lo, hi = (g.input(k, F["lam"]) for k in ("lam", "lo", "hi"))
    g.input("unused", BOOL, "meas")  # (the lane's measurement port)
    out = halley_pass(g, q, l, delta, lam, lo, hi)
    for k in ("lam", "lo", "hi", "done", "halley", "bisect"):
        g.output(k, out[k])
    g.output("ll", out["lam"])
    g.output("r", out["lo"])
    for bit, k in ((4, "done"), (8, "raise_lo"), (16, "lower_hi")):
        g.output(f"flag_{bit}", out[k])
    return g


def normalise(q, l):
    """(q', l') of points q (N, 3) on shapes l (N, 3): S^2 = 1 / max |l_i|."""
    s2 = 1.0 / np.max(np.abs(l), axis=1, keepdims=True)
    return q / np.sqrt(s2), l * s2


def registers(qn, ln, delta, lo, hi):
    """The first pass's inputs (integers): lam = 0, the bracket [lo, hi] rounded outwards
    (the root may be within a bit of an end)."""
    F = FORMATS
    lam_f = F["lam"]
    regs = {f"q{i}": F["q"].quantise(qn[:, i]) for i in range(3)}
    regs.update({f"l{i}": F["l"].quantise(ln[:, i]) for i in range(3)})
    regs["delta"] = F["delta"].quantise(delta)
    regs["lo"] = np.floor(np.asarray(lo) * 2.0**lam_f.frac).astype(np.int64)
    regs["hi"] = np.ceil(np.asarray(hi) * 2.0**lam_f.frac).astype(np.int64)
    regs["lam"] = np.zeros_like(regs["lo"])
    return regs


def iterate(graph, regs, passes=PASSES_MAX):
    """The unit's loop in NumPy: each row passes until ``done``, at most ``passes``
    times. Returns (lam integers, passes taken, flagged: a saturation in any pass or
    not done after ``passes``)."""
    regs = {k: np.array(v, dtype=np.int64) for k, v in regs.items()}
    n = regs["lam"].size
    taken, done, ovf = np.zeros(n, np.int64), np.zeros(n, bool), np.zeros(n, bool)
    active = np.arange(n)
    for _ in range(passes):
        if active.size == 0:
            break
        sub = {k: v[active] for k, v in regs.items()}
        out, o = evaluate(graph, sub, {"unused": 0})
        taken[active] += 1
        ovf[active] |= o
        for k in ("lam", "lo", "hi"):
            regs[k][active] = out[k]
        fin = out["done"].astype(bool) | o
        done[active[fin]] = True
        active = active[~fin]
    return regs["lam"], taken, ovf | ~done
