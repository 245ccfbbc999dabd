"""A fixed-point dataflow graph: the one description of the datapath that both the
NumPy model (``evaluate``, here) and the Amaranth pipeline (``hdl/lane.py``) are made
from, so the two cannot drift apart.

Every node is an integer with a format ``Fmt(width, frac)`` (value = int * 2**-frac).
The operations and their exact semantics (the HDL implements the same ones):

=================  ==================================================================
``add/sub``        exact sum at the finer of the two fractions, then ``cast``
``mul``            exact product (frac fa + fb), then ``cast``
``cast``           to another format: shift left exactly, or right with round half up
                   (floor(x / 2**s + 1/2)); then saturate to the width (flagged)
``shr``            arithmetic right shift by a constant (floor), same format
``scale``          times 2**k (a constant): ``cast`` of the integer read at k fewer
                   fractional bits (a block exponent's shift), saturated (flagged);
                   ``fits``: the builder's claim that it cannot clip where its guard
                   holds (``evaluate`` raises if it does), so the HDL builds no clamp
``shl``            exact left shift by an unsigned node (a run-time exponent), wider
``wire``           times 2**k (a constant) in a format that holds every value exactly:
                   the same bits, no logic (an average's halving, an exact widening)
``div``            trunc(a * 2**(fo - fa + fb) / b), saturated; b == 0 saturates to
                   the sign of a (flagged)
``sqrt``           floor(sqrt(a)) at the output's fraction (a < 0 counts as 0)
``mux``            ``sel ? a : b`` (same format)
``lt/eq/and/or``   1-bit results
``lut``            a table indexed by the input rounded to a power-of-two step
=================  ==================================================================

``cast_int``, ``mul_int``, ``div_int`` and ``sqrt_int`` are these semantics as functions
of integer arrays and their formats; the evaluator uses them, and so do the tests of
``hdl/arith.py``'s standalone components, whose mirror they are (``SatMul``: ``mul_int``
of formats (wa, shift) and (wb, 0) to (w, 0); ``PipelinedDivider``: ``div_int`` of (wn, 0)
and (wd, 0) to (w, frac); ``PipelinedSqrt``: ``sqrt_int`` of unsigned (w, 0) to
unsigned ((w + 1) // 2, 0)). Values that could exceed 62 bits are computed with Python
integers, so nothing overflows.

Saturation is the only way a value leaves its range: every ``cast`` that can clip
records a bit, and ``Graph.overflow`` ORs the bits of the operations whose guard is
true (a guard is the condition under which an operation's result is used, e.g. "this
particle is a general quadric"). Nothing wraps: a ``scale`` built with ``fits`` has no
bit because its guard is the test that it fits (``evaluate`` raises if it clips where
the guard holds; where it does not, the HDL's wrapped value is never used).

The HDL gives every operation a latency (``hdl.schedule``), schedules the graph as soon
as possible and delays operands so they meet; the NumPy model evaluates node by node,
vectorised over particles, and evaluates a guarded node only on the rows where its
guard holds (its value is never used elsewhere).
"""
from contextlib import contextmanager
from dataclasses import dataclass, field
from functools import reduce

import numpy as np

from .ops import Op

INT64_BITS = 62  # intermediate results up to this many bits are computed in int64
# batches of at least this many rows run the graph compiled by Numba (``compiled``),
# when it fits int64; None: always NumPy. The kernel is the faster at every size
# (the closed-form lane, this 2-core machine: 1.3 against 4.0 ms at 64 rows, 1.8
# against 7.3 ms at 4,096, prepare() included)
COMPILED_MIN_ROWS = 1


@dataclass(frozen=True)
class Fmt:
    """Signed (or unsigned) fixed point: ``width`` bits, ``frac`` of them fractional."""
    width: int
    frac: int
    signed: bool = True

    def __post_init__(self):
        if not 1 <= self.width <= 256:
            raise ValueError(f"format width must be in [1, 256], not {self.width}")

    @property
    def lo(self):
        return -(1 << (self.width - 1)) if self.signed else 0

    @property
    def hi(self):
        return (1 << (self.width - 1)) - 1 if self.signed else (1 << self.width) - 1

    def quantise(self, x, name="value"):
        """Round floats to this format (half away from zero); ValueError if out of range."""
        v = np.rint(np.asarray(x, dtype=float) * 2.0 ** self.frac)
        if not np.all(np.isfinite(v)):
            raise ValueError(f"{name} is not finite")
        if v.size and (v.min() < self.lo or v.max() > self.hi):
            bad = float(np.asarray(x).flat[np.argmax((v < self.lo) | (v > self.hi))])
            raise ValueError(f"{name} = {bad} does not fit {self} "
                             f"(range [{self.lo * 2.0**-self.frac}, {self.hi * 2.0**-self.frac}])")
        return v.astype(np.int64)

    def real(self, v):
        """Integers of this format as floats."""
        return np.asarray(v, dtype=float) * 2.0 ** -self.frac

    def __str__(self):
        return f"{'s' if self.signed else 'u'}{self.width}.{self.frac}"


BOOL = Fmt(1, 0, signed=False)


@dataclass(eq=False)
class Node:
    op: Op
    args: tuple
    fmt: Fmt
    attrs: dict = field(default_factory=dict)
    guard: "Node | None" = None
    name: str = ""
    index: int = -1
    saturates: bool = False  # records an overflow bit (a cast that can clip)

    def __repr__(self):
        return f"<{self.op.value} {self.name or self.index} {self.fmt}>"


def _shift_bits(a_fmt, out_fmt):
    return 2 * out_fmt.frac - a_fmt.frac


def root_bits(a, fmt):
    """Bits of floor(sqrt(x << s)) for a non-negative x of format a, the root at fmt."""
    s = _shift_bits(a, fmt)
    width = a.width - (1 if a.signed else 0) + max(s, 0)
    return (width + 1) // 2


def quotient_bits(a, b, fmt):
    """Magnitude bits of the quotient of formats a / b at fmt that a saturated result uses."""
    return min(a.width + fmt.frac - a.frac + b.frac, fmt.width)


def sqrt_root_bits(node):
    """Bits of floor(sqrt(a << s)) for the sqrt's non-negative input."""
    return root_bits(node.args[0].fmt, node.fmt)


def div_quotient_bits(node):
    return quotient_bits(node.args[0].fmt, node.args[1].fmt, node.fmt)


class Graph:
    """Builder of the datapath: inputs, operations, outputs."""

    def __init__(self):
        self.nodes = []
        self.inputs = {}  # name -> node; attrs["scope"] is "particle" or "meas"
        self.outputs = {}
        self.overflow_floor = {}  # output name -> the value it takes on an overflow
        self._guards = []

    # -- construction ------------------------------------------------------------
    def _add(self, op, args, fmt, name="", saturates=False, **attrs):
        if len(args) != op.info.arity:
            raise ValueError(f"{op.value} {name}: {len(args)} operands, not {op.info.arity}")
        guard = self._guards[-1] if self._guards else None
        node = Node(op, tuple(args), fmt, attrs, guard, name, len(self.nodes), saturates)
        self.nodes.append(node)
        return node

    @contextmanager
    def guard(self, cond):
        """Operations built inside are used only where ``cond`` (a 1-bit node) holds."""
        if self._guards:
            cond = self.and_(self._guards[-1], cond)
        self._guards.append(cond)
        try:
            yield
        finally:
            self._guards.pop()

    def input(self, name, fmt, scope="particle"):
        if name in self.inputs:
            raise ValueError(f"input {name!r} declared twice")
        node = self._add(Op.INPUT, (), fmt, name, scope=scope)
        self.inputs[name] = node
        return node

    def const(self, value, fmt, name=""):
        """A constant given as a real number (quantised to ``fmt``)."""
        return self._add(Op.CONST, (), fmt, name, value=int(fmt.quantise(value, name or "const")))

    def cast(self, a, fmt, name=""):
        return self._add(Op.CAST, (a,), fmt, name, saturates=_can_clip(a.fmt, fmt))

    def add(self, a, b, fmt, name=""):
        return self._add(Op.ADD, (a, b), fmt, name, saturates=True)

    def sub(self, a, b, fmt, name=""):
        return self._add(Op.SUB, (a, b), fmt, name, saturates=True)

    def mul(self, a, b, fmt, name=""):
        return self._add(Op.MUL, (a, b), fmt, name, saturates=True)

    def shr(self, a, k, name=""):
        return self._add(Op.SHR, (a,), a.fmt, name, k=int(k))

    def scale(self, a, k, fmt, name="", fits=False):
        """a * 2**k (k a constant integer) cast to fmt. ``fits``: it never clips where
        its guard holds (the guard is the test that it fits), so it needs no saturation:
        ``evaluate`` checks the claim on every row it evaluates."""
        if fits:
            return self._add(Op.SCALE, (a,), fmt, name, k=int(k), fits=True)
        return self._add(Op.SCALE, (a,), fmt, name, saturates=_can_clip(scaled_fmt(a.fmt, k), fmt), k=int(k))

    def wire(self, a, fmt, k=0, name=""):
        """a * 2**k in fmt, exactly: fmt must hold all of a's values times 2**k (at least
        their fraction and integer bits), so the HDL only rewires a's bits (a itself, no
        node, where it is a's own format)."""
        src = scaled_fmt(a.fmt, k)
        if fmt.frac < src.frac or _can_clip(src, fmt):
            raise ValueError(f"wire {name}: {fmt} does not hold {a.fmt} times 2**{k} exactly")
        if k == 0 and fmt == a.fmt:
            return a
        return self._add(Op.WIRE, (a,), fmt, name, k=int(k))

    def shl(self, a, k, e0, name=""):
        """a * 2**(k + e0), exact: a shifted left by the unsigned node k (a run-time
        exponent: a measurement register), its format a's widened by k's largest value,
        with e0 fewer fractional bits."""
        if k.fmt.signed or k.fmt.frac:
            raise ValueError(f"shl {name}: the shift must be an unsigned integer, not {k.fmt}")
        return self._add(Op.SHL, (a, k), Fmt(a.fmt.width + 2**k.fmt.width - 1, a.fmt.frac - int(e0)),
                         name, e0=int(e0))

    def div(self, a, b, fmt, name=""):
        if fmt.frac - a.fmt.frac + b.fmt.frac < 0:
            raise ValueError(f"div {name}: output fraction too small for {a.fmt}/{b.fmt}")
        return self._add(Op.DIV, (a, b), fmt, name, saturates=True)

    def sqrt(self, a, fmt, name=""):
        if _shift_bits(a.fmt, fmt) < 0:
            raise ValueError(f"sqrt {name}: need 2*frac_out >= frac_in ({a.fmt} -> {fmt})")
        return self._add(Op.SQRT, (a,), fmt, name, saturates=True)

    def mux(self, sel, a, b, name=""):
        if a.fmt != b.fmt:
            raise ValueError(f"mux {name}: operand formats differ ({a.fmt}, {b.fmt})")
        return self._add(Op.MUX, (sel, a, b), a.fmt, name)

    def lt(self, a, b, name=""):
        return self._add(Op.LT, (a, b), BOOL, name)

    def eq(self, a, k, name=""):
        return self._add(Op.EQK, (a,), BOOL, name, k=int(k))

    def and_(self, a, b, name=""):
        return self._add(Op.AND, (a, b), BOOL, name)

    def or_(self, a, b, name=""):
        return self._add(Op.OR, (a, b), BOOL, name)

    def not_(self, a, name=""):
        return self._add(Op.NOT, (a,), BOOL, name)

    def any_(self, xs):
        """The or of the 1-bit nodes ``xs``, a chain of ``or_``."""
        return reduce(self.or_, xs)

    def all_(self, xs):
        """The and of the 1-bit nodes ``xs``, a chain of ``and_``."""
        return reduce(self.and_, xs)

    def lut(self, a, table, fmt, lo, step_log2, name="", loadable=False):
        """``table[clamp(round((a - lo) / 2**step_log2), 0, len - 1)]``; ``table`` holds
        reals (quantised to ``fmt``), ``lo`` a real multiple of a's LSB, the step a power
        of two not finer than a's LSB. ``loadable``: the contents are run-time data
        (``evaluate``'s ``tables``, the hardware's table port), ``table`` their default."""
        shift = a.fmt.frac + step_log2
        if shift < 1:
            raise ValueError(f"lut {name}: step 2**{step_log2} is finer than {a.fmt}")
        if loadable and not name:
            raise ValueError("a loadable lut needs a name (the tables' key)")
        table = fmt.quantise(np.asarray(table, dtype=float), f"lut {name} table")
        return self._add(Op.LUT, (a,), fmt, name, table=tuple(int(v) for v in table),
                         lo=int(a.fmt.quantise(lo)), shift=shift, loadable=bool(loadable))

    @property
    def tables(self):
        """The loadable luts by name."""
        return {n.name: n for n in self.nodes if n.op is Op.LUT and n.attrs["loadable"]}

    def check_tables(self, tables):
        """``tables`` (name -> int array) for the loadable luts, checked: every name a
        loadable lut, each of its length and within its format. Returns {node index:
        int64 array}; a missing table is the lut's default."""
        known = self.tables
        out = {}
        for name, values in (tables or {}).items():
            if name not in known:
                raise ValueError(f"no loadable table {name!r} (the graph's: {sorted(known) or 'none'})")
            n = known[name]
            v = np.asarray(values)
            if not np.issubdtype(v.dtype, np.integer) or v.shape != (len(n.attrs["table"]),):
                raise ValueError(f"table {name!r} must be {len(n.attrs['table'])} integers, not "
                                 f"{v.dtype} of shape {v.shape}")
            if np.any((v < n.fmt.lo) | (v > n.fmt.hi)):
                raise ValueError(f"table {name!r} has values outside {n.fmt}")
            out[n.index] = v.astype(np.int64)
        return out

    # -- helpers built from the primitives ---------------------------------------
    def zero(self, fmt):
        return self.const(0.0, fmt)

    def max0(self, a, name=""):
        return self.mux(self.lt(a, self.zero(a.fmt)), self.zero(a.fmt), a, name)

    def square(self, a, fmt, name=""):
        return self.mul(a, a, fmt, name)

    def dot(self, xs, ys, fmt, prod_fmt=None, name=""):
        """sum_i x_i y_i: products in ``prod_fmt`` (default ``fmt``), summed in ``fmt``."""
        prods = [self.mul(x, y, prod_fmt or fmt, f"{name}_p{i}") for i, (x, y) in enumerate(zip(xs, ys))]
        return self.sum(prods, fmt, name)

    def sum(self, xs, fmt, name=""):
        """Balanced adder tree."""
        xs = list(xs)
        while len(xs) > 1:
            nxt = [self.add(xs[i], xs[i + 1], fmt, f"{name}_s") for i in range(0, len(xs) - 1, 2)]
            if len(xs) % 2:
                nxt.append(xs[-1])
            xs = nxt
        return xs[0] if xs[0].fmt == fmt else self.cast(xs[0], fmt, name)

    def output(self, name, node, on_overflow=None):
        """An output; ``on_overflow`` (a real): its value wherever an overflow occurred
        (a saturated intermediate makes the result untrustworthy)."""
        self.outputs[name] = node
        if on_overflow is not None:
            self.overflow_floor[name] = int(node.fmt.quantise(on_overflow, name))


def scaled_fmt(a, k):
    """The format that reads a's integers as their value times 2**k (``scale``)."""
    return Fmt(a.width, a.frac - k, a.signed)


def _can_clip(a, fmt):
    """Whether casting format a to fmt can leave fmt's range (a rounding's carry too:
    the largest value of a rounds up past fmt's when their integer bits are equal)."""
    ia, io = a.width - a.frac - (1 if a.signed else 0), fmt.width - fmt.frac - (1 if fmt.signed else 0)
    return a.signed and not fmt.signed or ia > io or (ia == io and fmt.frac < a.frac)


# -- NumPy semantics ------------------------------------------------------------
def _int(x, bits):
    """x as int64 when ``bits`` fit, else as Python integers (object array)."""
    return x.astype(object) if bits > INT64_BITS else x


def cast_int(x, a, fmt):
    """(value, clipped) of integers x of format a cast to fmt (see the module table)."""
    s = fmt.frac - a.frac
    if s >= 0:
        x = _int(x, a.width + s) << s if s else x
    else:
        s = -s
        x = (x >> s) + ((x >> (s - 1)) & 1)
    clipped = (x < fmt.lo) | (x > fmt.hi)
    x = np.minimum(np.maximum(x, fmt.lo), fmt.hi)
    return np.asarray(x).astype(np.int64), np.asarray(clipped, dtype=bool)


def _align(x, a, frac):
    s = frac - a.frac
    return _int(x, a.width + s) << s if s else x


def isqrt_exact(x):
    """floor(sqrt(x)) of non-negative integers (int64 or Python ints)."""
    x = np.asarray(x)
    if x.dtype != object:
        r = np.floor(np.sqrt(x.astype(np.float64))).astype(np.int64)
        for _ in range(4):
            r = np.where(r * r > x, r - 1, r)
            r = np.where((r + 1) * (r + 1) <= x, r + 1, r)
        return r
    import math
    return np.array([math.isqrt(int(v)) for v in x.ravel()], dtype=object).reshape(x.shape)


def mul_int(x, a, y, b, fmt):
    """(value, clipped): the exact product of x (format a) and y (format b), whose
    fraction is a.frac + b.frac, cast to fmt (``mul``)."""
    bits = a.width + b.width
    x, y = _int(np.asarray(x), bits), _int(np.asarray(y), bits)
    return cast_int(x * y, Fmt(bits, a.frac + b.frac), fmt)


def div_int(x, a, y, b, fmt):
    """(value, clipped): the quotient of x (format a) by y (format b) at fmt (``div``),
    trunc(x * 2**(fmt.frac - a.frac + b.frac) / y) saturated to fmt; y == 0 gives fmt's
    maximum where x >= 0, its minimum elsewhere, and is flagged."""
    s = fmt.frac - a.frac + b.frac
    if s < 0:
        raise ValueError(f"div: output fraction too small for {a}/{b} -> {fmt}")
    bits = a.width + s
    num, den = np.broadcast_arrays(_int(np.asarray(x), bits), _int(np.asarray(y), bits))
    num = num << s
    dz = den == 0
    mag = np.abs(num) // np.where(dz, 1, np.abs(den))
    q = np.where((num < 0) != (den < 0), -mag, mag)
    v, clipped = cast_int(q, Fmt(bits + 1, fmt.frac), fmt)
    v = np.where(dz, np.where(np.asarray(x) >= 0, fmt.hi, fmt.lo), v).astype(np.int64)
    return v, clipped | dz


def sqrt_int(x, a, fmt):
    """(value, clipped): floor(sqrt(x)) of x (format a; x < 0 counts as 0) at fmt
    (``sqrt``: the root of x * 2**(2 fmt.frac - a.frac), which needs 2 fmt.frac >= a.frac)."""
    s = _shift_bits(a, fmt)
    if s < 0:
        raise ValueError(f"sqrt: need 2*frac_out >= frac_in ({a} -> {fmt})")
    x = _int(np.maximum(np.asarray(x), 0), a.width + s) << s
    r = isqrt_exact(x)
    return cast_int(r, Fmt(root_bits(a, fmt) + 1, fmt.frac), fmt)


def _aligned_pair(a, f, extra):
    """Both operands at the finer fraction, as integers of the wider width (+ extra)."""
    frac = max(f[0].frac, f[1].frac)
    bits = max(f[0].width + frac - f[0].frac, f[1].width + frac - f[1].frac) + extra
    return _int(_align(a[0], f[0], frac), bits), _int(_align(a[1], f[1], frac), bits), Fmt(bits, frac)


def _eval_add(n, a, f, tables):
    x, y, fmt = _aligned_pair(a, f, 1)
    return cast_int(x + y if n.op is Op.ADD else x - y, fmt, n.fmt)


def _eval_scaled(n, a, f, tables):  # a scale is a cast of the integer read k bits coarser; a wire too
    return cast_int(a[0], scaled_fmt(f[0], n.attrs["k"]), n.fmt)


def _eval_lt(n, a, f, tables):
    x, y, _ = _aligned_pair(a, f, 0)
    return np.asarray(x < y).astype(np.int64), None


def _eval_lut(n, a, f, tables):
    table = tables.get(n.index) if tables else None
    table = np.array(n.attrs["table"], dtype=np.int64) if table is None else table
    s = n.attrs["shift"]
    idx = (a[0] - n.attrs["lo"] + (1 << (s - 1))) >> s
    return table[np.clip(idx, 0, len(table) - 1)], None


# Each operation's exact semantics: (node, operand values, operand formats, tables) ->
# (value, clip bits or None). INPUT and CONST are the evaluator's own.
_EVAL = {
    Op.ADD: _eval_add,
    Op.SUB: _eval_add,
    Op.MUL: lambda n, a, f, t: mul_int(a[0], f[0], a[1], f[1], n.fmt),
    Op.CAST: lambda n, a, f, t: cast_int(a[0], f[0], n.fmt),
    Op.SHR: lambda n, a, f, t: (a[0] >> n.attrs["k"], None),
    Op.SCALE: _eval_scaled,
    Op.WIRE: _eval_scaled,
    Op.SHL: lambda n, a, f, t: (np.left_shift(_int(np.asarray(a[0]), n.fmt.width), np.asarray(a[1])), None),
    Op.DIV: lambda n, a, f, t: div_int(a[0], f[0], a[1], f[1], n.fmt),
    Op.SQRT: lambda n, a, f, t: sqrt_int(a[0], f[0], n.fmt),
    Op.MUX: lambda n, a, f, t: (np.where(a[0].astype(bool), a[1], a[2]).astype(np.int64), None),
    Op.LT: _eval_lt,
    Op.EQK: lambda n, a, f, t: ((a[0] == n.attrs["k"]).astype(np.int64), None),
    Op.AND: lambda n, a, f, t: (a[0] & a[1], None),
    Op.OR: lambda n, a, f, t: (a[0] | a[1], None),
    Op.NOT: lambda n, a, f, t: (1 - a[0], None),
    Op.LUT: _eval_lut,
}


def _eval_node(n, vals, tables=None):
    return _EVAL[n.op](n, [vals[x.index] for x in n.args], [x.fmt for x in n.args], tables)


def _check_input(node, src):
    """The input's values (int64), or a ValueError naming it when one is outside its format."""
    v = np.asarray(src[node.name], dtype=np.int64)
    if np.any((v < node.fmt.lo) | (v > node.fmt.hi)):
        raise ValueError(f"input {node.name!r} has values outside {node.fmt}")
    return v


def _check_fits(n, clipped):
    if np.any(clipped):
        raise AssertionError(f"{n}: built as fitting where its guard holds, but it clips on "
                             f"{int(np.sum(clipped))} of those rows")


def evaluate(graph, particle, meas, masked=True, clips=None, tables=None):
    """Run the graph on N particles: ``particle`` and ``meas`` map input names to int
    arrays (N,) and scalars. Returns (outputs dict of int64 arrays, overflow bool (N,)).

    ``masked``: evaluate a guarded node only where its guard holds (fast); False
    evaluates every node on every row, as the HDL does (a test checks both agree).
    ``clips``: a dict that receives, per saturating node that clipped, its clip count
    (the tool for choosing formats). ``tables``: the loadable luts' contents by name
    (``Graph.check_tables``); a lut not named keeps its default."""
    lut_tables = graph.check_tables(tables)
    n_rows = None
    for name, node in graph.inputs.items():
        src = particle if node.attrs["scope"] == "particle" else meas
        if name not in src:
            raise KeyError(f"missing {node.attrs['scope']} input {name!r}")
        if node.attrs["scope"] == "particle":
            n_rows = np.asarray(src[name]).shape[0]
    if n_rows is None:
        raise ValueError("no particle inputs")
    if masked and clips is None and COMPILED_MIN_ROWS is not None and n_rows >= COMPILED_MIN_ROWS:
        from .compiled import compile_graph
        run = compile_graph(graph)
        if run is not None:
            for node in graph.inputs.values():
                _check_input(node, particle if node.attrs["scope"] == "particle" else meas)
            return run(particle, meas, lut_tables)
    vals, ovf = {}, np.zeros(n_rows, dtype=bool)
    zero = np.zeros(n_rows, dtype=np.int64)  # the value of a node no row uses (shared)
    zero.setflags(write=False)
    rows_of = {}  # guard index -> the rows where it holds (None: all)
    for n in graph.nodes:
        if n.op is Op.INPUT:
            src = particle if n.attrs["scope"] == "particle" else meas
            vals[n.index] = np.broadcast_to(_check_input(n, src), (n_rows,))
            continue
        if n.op is Op.CONST:
            vals[n.index] = np.full(n_rows, n.attrs["value"], dtype=np.int64)
            continue
        rows = None
        if n.guard is not None and masked:
            if n.guard.index not in rows_of:
                gv = vals[n.guard.index].astype(bool)
                rows_of[n.guard.index] = None if gv.all() else np.flatnonzero(gv)
            rows = rows_of[n.guard.index]
        if rows is None:
            v, clipped = _eval_node(n, vals, lut_tables)
            if clipped is not None and n.saturates:
                clipped = clipped if n.guard is None else clipped & vals[n.guard.index].astype(bool)
                ovf |= clipped
        elif rows.size == 0:
            v, clipped = zero, None
        else:
            sub = {x.index: vals[x.index][rows] for x in n.args}
            v_rows, clipped = _eval_node(n, sub, lut_tables)
            v = np.zeros(n_rows, dtype=np.int64)
            v[rows] = v_rows
            if clipped is not None and n.saturates:
                ovf[rows] |= clipped
                clipped = ovf[:0] if not clipped.any() else clipped
        if n.attrs.get("fits") and clipped is not None:
            _check_fits(n, clipped if rows is not None or n.guard is None
                        else clipped & vals[n.guard.index].astype(bool))
        if clips is not None and clipped is not None and n.saturates and np.any(clipped):
            key = f"{n.op.value}:{n.name or n.index}"
            clips[key] = clips.get(key, 0) + int(np.sum(clipped))
        vals[n.index] = np.asarray(v, dtype=np.int64)
    out = {k: vals[node.index] for k, node in graph.outputs.items()}
    for k, v in graph.overflow_floor.items():
        out[k] = np.where(ovf, v, out[k])
    return out, ovf
