"""Pipelined fixed-point building blocks, bit-exact with ``golden/fixed_arith.py``.

Every component has a stream input ``i`` and a stream output ``o`` (``lib.stream``
valid/ready, payload a ``data.StructLayout``), accepts one operand set per clock
(initiation interval 1) and exposes its ``latency``: the number of clock cycles from
an accepted input to its output being valid when the output is never stalled.

Backpressure stalls the whole pipeline: a global enable ``en = ~o.valid | o.ready``
clocks every stage and is the input's ``ready``.  ``o.valid`` and ``o.payload`` are
registers, so they hold while the output is stalled, as the stream rules require.

=====================  ====================================  =========================
component              NumPy mirror                          latency
=====================  ====================================  =========================
``SatMul``             ``fixed_arith.mul(a, b, shift, w)``   3
``PipelinedDivider``   ``fixed_arith.div(n, d, f, w)``       ``quotient_bits + 2``
``PipelinedSqrt``      ``fixed_arith.isqrt(x, width)``       ``(width + 1) // 2``
=====================  ====================================  =========================
"""
from amaranth.hdl import Const, Module, Mux, Signal, signed, unsigned
from amaranth.lib import data, stream, wiring
from amaranth.lib.wiring import In, Out

__all__ = ["SatMul", "PipelinedDivider", "PipelinedSqrt"]


def _check_width(name, value, lo, hi):
    if isinstance(value, bool) or not isinstance(value, int):
        raise TypeError(f"{name} must be an integer, not {value!r}")
    if not lo <= value <= hi:
        raise ValueError(f"{name} must be in [{lo}, {hi}], not {value}")


def _pipeline(m, i, o, depth):
    """The stall-the-whole-pipeline control of a ``depth``-stage pipeline.

    Returns the global enable; ``valids[k]`` is the valid bit of stage ``k``'s
    registers and the last one is ``o.valid``.
    """
    en = Signal()
    m.d.comb += [en.eq(~o.valid | o.ready), i.ready.eq(en)]
    valids = [Signal(name=f"valid_{k}") for k in range(depth - 1)] + [o.valid]
    with m.If(en):
        m.d.sync += valids[0].eq(i.valid)
        for k in range(1, depth):
            m.d.sync += valids[k].eq(valids[k - 1])
    return en


def _saturated(m, x, width, name):
    """Combinational ``(value, ovf)``: ``x`` clipped to signed ``width`` bits."""
    lo, hi = -(1 << (width - 1)), (1 << (width - 1)) - 1
    value = Signal(signed(width), name=f"{name}_sat")
    ovf = Signal(name=f"{name}_ovf")
    with m.If(x > hi):
        m.d.comb += [value.eq(hi), ovf.eq(1)]
    with m.Elif(x < lo):
        m.d.comb += [value.eq(lo), ovf.eq(1)]
    with m.Else():
        m.d.comb += value.eq(x)
    return value, ovf


class SatMul(wiring.Component):
    """Rounded, saturated signed product ``sat(round_shift(a * b, shift), out_width)``.

    Stages: registered operands, registered full product (what lets Yosys map one
    MULT18X18D when both widths are <= 18), then round-half-up and saturate into the
    output register.  Mirror: ``golden.fixed_arith.mul(a, b, shift, out_width)``.

    Parameters
    ----------
    a_width, b_width : int, 2..31
        Signed operand widths.
    shift : int, 0..a_width+b_width-1
        Fractional bits dropped from the product, rounded half up.
    out_width : int, 2..63

    Members
    -------
    i : In(stream.Signature(StructLayout({"a": signed(a_width), "b": signed(b_width)})))
    o : Out(stream.Signature(StructLayout({"value": signed(out_width), "ovf": 1})))
    """

    def __init__(self, a_width, b_width, shift, out_width):
        _check_width("a_width", a_width, 2, 31)
        _check_width("b_width", b_width, 2, 31)
        _check_width("shift", shift, 0, a_width + b_width - 1)
        _check_width("out_width", out_width, 2, 63)
        self.a_width, self.b_width = a_width, b_width
        self.shift, self.out_width = shift, out_width
        super().__init__({
            "i": In(stream.Signature(data.StructLayout({
                "a": signed(a_width), "b": signed(b_width)}))),
            "o": Out(stream.Signature(data.StructLayout({
                "value": signed(out_width), "ovf": 1}))),
        })

    @property
    def latency(self):
        return 3

    def elaborate(self, platform):
        m = Module()
        en = _pipeline(m, self.i, self.o, self.latency)

        a = Signal(signed(self.a_width))
        b = Signal(signed(self.b_width))
        p = Signal(signed(self.a_width + self.b_width))
        with m.If(en):
            m.d.sync += [a.eq(self.i.payload.a), b.eq(self.i.payload.b), p.eq(a * b)]

        if self.shift == 0:
            rounded = p
        else:  # floor(p / 2**shift) + bit (shift-1): round half up, cannot overflow
            rounded = (p >> self.shift) + p[self.shift - 1]
        value, ovf = _saturated(m, rounded, self.out_width, "prod")
        with m.If(en):
            m.d.sync += [self.o.payload.value.eq(value), self.o.payload.ovf.eq(ovf)]
        return m


class PipelinedDivider(wiring.Component):
    """Signed fixed-point quotient ``sat(trunc((num << frac_bits) / den), out_width)``.

    Restoring division of magnitudes unrolled one stage per quotient bit (II = 1):

    * stage 0: magnitudes ``N = |num| << frac_bits`` and ``D = |den|``, the sign of
      the quotient, ``num < 0`` and ``den == 0`` are registered;
    * ``quotient_bits`` stages, MSB first: ``if R >= D << k: R -= D << k; q |= 1 << k``.
      Only ``quotient_bits = min(num_width + frac_bits, out_width)`` bits are computed
      (an ``out_width``-bit magnitude is all a saturated result can use); the first of
      these stages also registers ``N >= D << quotient_bits``, i.e. the quotient is too
      large for those bits;
    * last stage: sign, saturation and ``den == 0`` into the output register.

    ``den == 0`` gives the maximum if ``num >= 0``, else the minimum, with ``ovf`` set.
    Mirror: ``golden.fixed_arith.div(num, den, frac_bits, out_width)``.

    Parameters
    ----------
    num_width, den_width : int, 2..62
        Signed widths; ``num_width + frac_bits <= 62``.
    frac_bits : int, >= 0
    out_width : int, 2..63

    Members
    -------
    i : In(stream.Signature(StructLayout({"num": signed(num_width),
                                          "den": signed(den_width)})))
    o : Out(stream.Signature(StructLayout({"value": signed(out_width), "ovf": 1})))
    """

    def __init__(self, num_width, den_width, frac_bits, out_width):
        _check_width("num_width", num_width, 2, 62)
        _check_width("den_width", den_width, 2, 62)
        _check_width("frac_bits", frac_bits, 0, 62 - num_width)
        _check_width("out_width", out_width, 2, 63)
        self.num_width, self.den_width = num_width, den_width
        self.frac_bits, self.out_width = frac_bits, out_width
        super().__init__({
            "i": In(stream.Signature(data.StructLayout({
                "num": signed(num_width), "den": signed(den_width)}))),
            "o": Out(stream.Signature(data.StructLayout({
                "value": signed(out_width), "ovf": 1}))),
        })

    @property
    def dividend_bits(self):
        """Bits of the magnitude ``|num| << frac_bits``."""
        return self.num_width + self.frac_bits

    @property
    def quotient_bits(self):
        """Quotient magnitude bits computed, one pipeline stage each."""
        return min(self.dividend_bits, self.out_width)

    @property
    def latency(self):
        return self.quotient_bits + 2

    def elaborate(self, platform):
        m = Module()
        en = _pipeline(m, self.i, self.o, self.latency)
        nb, qb, dw = self.dividend_bits, self.quotient_bits, self.den_width

        # Stage 0: magnitudes and flags.
        num, den = self.i.payload.num, self.i.payload.den
        r = Signal(unsigned(nb), name="rem_in")
        d = Signal(unsigned(dw), name="den_in")
        neg, num_neg, dz = Signal(name="neg_in"), Signal(name="num_neg_in"), Signal(name="dz_in")
        with m.If(en):
            m.d.sync += [
                # |min| = 2**(width-1) fits the unsigned register of the same width
                r.eq(Mux(num < 0, -num, num) << self.frac_bits),
                d.eq(Mux(den < 0, -den, den)),
                neg.eq((num < 0) ^ (den < 0)),
                num_neg.eq(num < 0),
                dz.eq(den == 0),
            ]
        q = Const(0, qb)
        big = Const(0, 1)  # quotient >= 2**qb (only possible if nb > qb)

        # One stage per quotient bit, MSB first.  Before the stage of bit k the
        # remainder is below D << (k+1) (when the quotient fits), so after it the
        # remainder is below D << k <= 2**(dw-1+k) and fits min(nb, dw-1+k) bits.
        for k in reversed(range(qb)):
            trial = d << k
            take = r >= trial
            r_next = Signal(unsigned(min(nb, dw - 1 + k)), name=f"rem_{k}")
            q_next = Signal(unsigned(qb), name=f"quo_{k}")
            d_next = Signal(unsigned(dw), name=f"den_{k}")
            flags = [Signal(name=f"{n}_{k}") for n in ("neg", "num_neg", "dz", "big")]
            with m.If(en):
                m.d.sync += [
                    r_next.eq(Mux(take, r - trial, r)),
                    q_next.eq(q | (take << k)),
                    d_next.eq(d),
                    flags[0].eq(neg), flags[1].eq(num_neg), flags[2].eq(dz),
                ]
                if k == qb - 1 and nb > qb:
                    m.d.sync += flags[3].eq(r >= (d << qb))
                else:
                    m.d.sync += flags[3].eq(big)
            r, q, d = r_next, q_next, d_next
            neg, num_neg, dz, big = flags

        # Last stage: sign, saturate, den == 0.
        lo, hi = -(1 << (self.out_width - 1)), (1 << (self.out_width - 1)) - 1
        value, ovf = _saturated(m, Mux(neg, -q, q), self.out_width, "quo")
        with m.If(en):
            with m.If(dz):
                m.d.sync += [self.o.payload.value.eq(Mux(num_neg, lo, hi)),
                             self.o.payload.ovf.eq(1)]
            with m.Elif(big):
                m.d.sync += [self.o.payload.value.eq(Mux(neg, lo, hi)),
                             self.o.payload.ovf.eq(1)]
            with m.Else():
                m.d.sync += [self.o.payload.value.eq(value),
                             self.o.payload.ovf.eq(ovf)]
        return m


class PipelinedSqrt(wiring.Component):
    """Integer square root ``floor(sqrt(x))`` of an unsigned ``width``-bit ``x``.

    Digit-by-digit (restoring) square root, one stage per result bit, MSB first:
    with ``R = x - root**2``, bit ``k`` is set when ``R >= (root << (k+1)) + (1 << 2k)``.
    Mirror: ``golden.fixed_arith.isqrt(x, width)``.

    Parameters
    ----------
    width : int, 1..62

    Members
    -------
    i : In(stream.Signature(StructLayout({"x": unsigned(width)})))
    o : Out(stream.Signature(StructLayout({"root": unsigned((width + 1) // 2)})))
    """

    def __init__(self, width):
        _check_width("width", width, 1, 62)
        self.width = width
        super().__init__({
            "i": In(stream.Signature(data.StructLayout({"x": unsigned(width)}))),
            "o": Out(stream.Signature(data.StructLayout({
                "root": unsigned(self.root_width)}))),
        })

    @property
    def root_width(self):
        return (self.width + 1) // 2

    @property
    def latency(self):
        return self.root_width

    def elaborate(self, platform):
        m = Module()
        en = _pipeline(m, self.i, self.o, self.latency)
        rem, root = self.i.payload.x, Const(0, self.root_width)
        for k in reversed(range(self.root_width)):
            trial = (root << (k + 1)) | (1 << (2 * k))
            take = rem >= trial
            # the last stage's root is the output register; its remainder is unused
            rem_next = Signal(unsigned(self.width), name=f"rem_{k}")
            root_next = self.o.payload.root if k == 0 else \
                Signal(unsigned(self.root_width), name=f"root_{k}")
            with m.If(en):
                m.d.sync += root_next.eq(root | (take << k))
                if k:
                    m.d.sync += rem_next.eq(Mux(take, rem - trial, rem))
            rem, root = rem_next, root_next
        return m
