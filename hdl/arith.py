"""Pipelined fixed-point building blocks, bit-exact with the datapath's semantics,
``golden/fixed/dataflow.py`` (each component is one dataflow operation on integer formats).

Every component has a stream input ``i`` and a stream output ``o`` (``lib.stream``
valid/ready, payload a ``data.StructLayout``), accepts one operand set per clock
(initiation interval 1) and exposes its ``latency``: the number of clock cycles from
an accepted input to its output being valid when the output is never stalled.

Backpressure stalls the whole pipeline: a global enable ``en = ~o.valid | o.ready``
clocks every stage and is the input's ``ready``.  ``o.valid`` and ``o.payload`` are
registers, so they hold while the output is stalled, as the stream rules require.

====================  ==============================================================  =====================
component             NumPy mirror (``golden.fixed.dataflow``)                        latency
====================  ==============================================================  =====================
``SatMul``            ``mul_int(a, Fmt(wa, shift), b, Fmt(wb, 0), Fmt(w, 0))``        3
``PipelinedDivider``  ``div_int(n, Fmt(wn, 0), d, Fmt(wd, 0), Fmt(w, f))``            ``quotient_bits + 2``
``PipelinedSqrt``     ``sqrt_int(x, Fmt(w, 0, False), Fmt((w + 1) // 2, 0, False))``  ``(w + 1) // 2``
====================  ==============================================================  =====================
"""
from amaranth.hdl import Cat, Const, Module, Mux, Signal, signed, unsigned
from amaranth.lib import data, stream, wiring
from amaranth.lib.wiring import In, Out

__all__ = ["SatMul", "PipelinedDivider", "PipelinedSqrt", "divider_stages", "sqrt_stages",
           "divider_iterated", "sqrt_iterated", "enabled"]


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


def enabled(m, en):
    """``sync(*statements)``: add statements to the sync domain under the enable ``en``."""
    def sync(*stmts):
        with m.If(en):
            m.d.sync += list(stmts)
    return sync


def _magnitudes(sync, num, den, shift, name):
    """A divider's first registers: ``|num| << shift``, ``|den|``, the quotient's sign,
    ``num < 0`` and ``den == 0``."""
    r = Signal(unsigned(len(num) + shift), name=f"{name}_r", reset_less=True)
    d = Signal(unsigned(len(den)), name=f"{name}_d", reset_less=True)
    neg, num_neg, dz = (Signal(name=f"{name}_{k}", reset_less=True) for k in ("neg", "nneg", "dz"))
    # |min| = 2**(width-1) fits the unsigned register of the same width
    sync(r.eq(Mux(num < 0, -num, num) << shift), d.eq(Mux(den < 0, -den, den)),
         neg.eq((num < 0) ^ (den < 0)), num_neg.eq(num < 0), dz.eq(den == 0))
    return r, d, neg, num_neg, dz


def _signed_quotient(q, neg, num_neg, dz, big, lo, hi):
    """The magnitude q signed and saturated to [lo, hi] (``den == 0``: hi if ``num >= 0``
    else lo; ``big``: the quotient needs more bits than q), and its overflow flag."""
    signed_q = Mux(neg, -q, q)
    over, under = signed_q > hi, signed_q < lo
    value = Mux(dz, Mux(num_neg, lo, hi), Mux(big, Mux(neg, lo, hi),
                                              Mux(over, hi, Mux(under, lo, signed_q))))
    return value, dz | big | over | under


def divider_stages(m, sync, num, den, shift, quotient_bits, lo, hi, digits=1, name="div"):
    """Restoring division ``trunc((num << shift) / den)`` of signed values, unrolled:
    one stage registers the magnitudes and signs, then ``ceil(quotient_bits / digits)``
    stages resolve ``digits`` quotient bits each, MSB first. Returns the combinational
    ``(value, ovf)`` of the last stage, saturated to [lo, hi] (``den == 0``: hi if
    ``num >= 0`` else lo, flagged), for the caller's output register."""
    nb, qb, dw = len(num) + shift, quotient_bits, len(den)
    r, d, neg, num_neg, dz = _magnitudes(sync, num, den, shift, name)
    q, big = Const(0, qb), Const(0, 1)  # big: the quotient needs more than qb bits
    bits = list(reversed(range(qb)))
    for stage in range(0, qb, digits):
        ks = bits[stage:stage + digits]
        big_next = r >= (d << qb) if (stage == 0 and nb > qb) else big
        for k in ks:  # before bit k the remainder is below D << (k+1)
            diff = r - (d << k)  # one carry chain: its sign says whether to take
            take = ~diff[-1]
            r, q = Mux(take, diff[:len(r)], r), q | (take << k)
        k = ks[-1]
        # after bit k the remainder is below D << k: |den| <= 2**(dw-1) if den is signed
        r2 = Signal(unsigned(min(nb, dw - den.shape().signed + k)), name=f"{name}_r{k}", reset_less=True)
        q2 = Signal(unsigned(qb), name=f"{name}_q{k}", reset_less=True)
        d2 = Signal(unsigned(dw), name=f"{name}_d{k}", reset_less=True)
        f2 = Signal(4, name=f"{name}_flags{k}", reset_less=True)  # neg, num_neg, dz, big
        sync(r2.eq(r), q2.eq(q), d2.eq(d), f2.eq(Cat(neg, num_neg, dz, big_next)))
        r, q, d = r2, q2, d2
        neg, num_neg, dz, big = f2[0], f2[1], f2[2], f2[3]
    return _signed_quotient(q, neg, num_neg, dz, big, lo, hi)


def sqrt_stages(m, sync, x, root_bits, digits=1, name="sqrt"):
    """Digit-by-digit ``floor(sqrt(x))`` of an unsigned x: ``ceil(root_bits / digits)``
    registered stages, each setting ``digits`` root bits (MSB first: with R = x - root^2,
    bit k is set when R >= (root << (k+1)) + (1 << 2k)). Returns the last root register."""
    width = max(len(x), 2 * root_bits)
    rem, root = x, Const(0, root_bits)
    bits = list(reversed(range(root_bits)))
    for stage in range(0, root_bits, digits):
        for k in bits[stage:stage + digits]:
            diff = rem - ((root << (k + 1)) | (1 << (2 * k)))
            take = ~diff[-1]
            rem, root = Mux(take, diff[:len(rem)], rem), root | (take << k)
        k = bits[min(stage + digits, root_bits) - 1]
        rem2 = Signal(unsigned(width), name=f"{name}_rem{k}", reset_less=True)
        root2 = Signal(unsigned(root_bits), name=f"{name}_root{k}", reset_less=True)
        sync(root2.eq(root), rem2.eq(rem))
        rem, root = rem2, root2
    return root


def divider_iterated(m, sync, num, den, shift, quotient_bits, lo, hi, digits, ii, first,
                     name="div"):
    """``divider_stages``' quotient and flag (the same integers, the same latency) at
    initiation interval ``ii`` > 1, where a particle every ``ii`` cycles leaves a stage
    idle ``ii - 1`` of them: one unit does ``ii`` stages' work in turn, ``digits`` bits a
    cycle, shifting and subtracting on a remainder of the divisor's width. ``first`` is
    high in the cycles the first unit takes the magnitudes' registers (the cycle after
    the operands are read, modulo ``ii``); every unit then takes its predecessor's
    registers in that phase and iterates on its own in the other ``ii - 1`` cycles (the
    last one may have fewer stages to do: it is read in the cycle after its last)."""
    nb, dw = len(num) + shift, len(den)
    stages = -(-quotient_bits // digits)
    qb = stages * digits  # bits above quotient_bits are 0 unless big (saturated anyway)
    r, d, neg, num_neg, dz = _magnitudes(sync, num, den, shift, name)
    big = r >= (d << quotient_bits) if nb > quotient_bits else Const(0, 1)
    # the state: rem (< d), and low: the dividend's bits still to come, then the quotient's
    rem = (r >> qb)[:dw] if nb > qb else Const(0, dw)
    low = r[:qb] if nb >= qb else Cat(r, Const(0, qb - nb))
    flags = Cat(neg, num_neg, dz, big)
    for u in range(-(-stages // ii)):
        rem_u = Signal(unsigned(dw), name=f"{name}_u{u}_rem", reset_less=True)
        low_u = Signal(unsigned(qb), name=f"{name}_u{u}_low", reset_less=True)
        d_u = Signal(unsigned(dw), name=f"{name}_u{u}_d", reset_less=True)
        f_u = Signal(4, name=f"{name}_u{u}_flags", reset_less=True)
        rem_n, low_n, d_n = Mux(first, rem, rem_u), Mux(first, low, low_u), Mux(first, d, d_u)
        for _ in range(digits):
            shifted = Cat(low_n[-1], rem_n)  # rem << 1 | the next dividend bit
            diff = shifted - d_n
            take = ~diff[-1]
            rem_n, low_n = Mux(take, diff[:dw], shifted[:dw]), Cat(take, low_n[:-1])
        sync(rem_u.eq(rem_n), low_u.eq(low_n), d_u.eq(d_n), f_u.eq(Mux(first, flags, f_u)))
        rem, low, d, flags = rem_u, low_u, d_u, f_u
    neg, num_neg, dz, big = flags[0], flags[1], flags[2], flags[3]
    q = low[:quotient_bits]
    return _signed_quotient(q, neg, num_neg, dz, big, lo, hi)


def sqrt_iterated(m, sync, x, root_bits, digits, ii, first, name="sqrt"):
    """``sqrt_stages``' root (the same integers, the same latency) at initiation interval
    ``ii`` > 1: one unit does ``ii`` stages' work in turn, ``digits`` bits a cycle (two
    bits of x into the remainder, a trial subtraction of 4 root + 1). ``first`` is high
    in the cycles the first unit takes x (those x is read in, modulo ``ii``); every unit
    then takes its predecessor's registers in that phase and iterates on its own in the
    other ``ii - 1`` cycles. An x of 2**(2 root_bits) or more gives all ones, as the
    stages do (the datapath's roots never have one)."""
    stages = -(-root_bits // digits)
    rb = stages * digits
    rw = rb + 1  # the remainder is at most 2 root
    sat = (x >> (2 * root_bits)) != 0 if len(x) > 2 * root_bits else Const(0, 1)
    bits = x[:2 * rb] if len(x) >= 2 * rb else Cat(x, Const(0, 2 * rb - len(x)))
    rem, root = Const(0, rw), Const(0, rb)

    def top(v):  # x's bits still to come are the top of 2 rb bits (below them zeros)
        return Cat(Const(0, 2 * rb - len(v)), v)
    for u in range(-(-stages // ii)):
        done = min(stages, (u + 1) * ii) * digits  # root bits after this unit: trimmed widths
        rem_u = Signal(unsigned(min(rw, done + 1)), name=f"{name}_u{u}_rem", reset_less=True)
        root_u = Signal(unsigned(done), name=f"{name}_u{u}_root", reset_less=True)
        bits_u = Signal(unsigned(2 * (rb - (u * ii + 1) * digits)), name=f"{name}_u{u}_x", reset_less=True)
        sat_u = Signal(name=f"{name}_u{u}_sat", reset_less=True)
        rem_n, root_n = Mux(first, rem, rem_u).as_unsigned()[:rw], Mux(first, root, root_u).as_unsigned()[:rb]
        bits_n = Mux(first, top(bits), top(bits_u))
        for _ in range(digits):
            shifted = Cat(bits_n[-2:], rem_n)  # rem << 2 | the next two bits of x
            diff = shifted - Cat(Const(1, 2), root_n)  # minus 4 root + 1
            take = ~diff[-1]
            rem_n, root_n = Mux(take, diff[:rw], shifted[:rw]), Cat(take, root_n[:-1])
            bits_n = Cat(Const(0, 2), bits_n[:-2])
        sync(rem_u.eq(rem_n), root_u.eq(root_n), bits_u.eq(bits_n[len(bits_n) - len(bits_u):]),
             sat_u.eq(Mux(first, sat, sat_u)))
        rem, root, bits, sat = rem_u, root_u, bits_u, sat_u
    return Mux(sat, (1 << root_bits) - 1, root[:root_bits])


class SatMul(wiring.Component):
    """Rounded, saturated signed product ``sat(round_shift(a * b, shift), out_width)``.

    Stages: registered operands, registered full product (what lets Yosys map one
    MULT18X18D when both widths are <= 18), then round-half-up and saturate into the
    output register.  Mirror: ``golden.fixed.dataflow.mul_int`` (module table).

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
    Mirror: ``golden.fixed.dataflow.div_int`` (module table).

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
        lo, hi = -(1 << (self.out_width - 1)), (1 << (self.out_width - 1)) - 1
        value, ovf = divider_stages(m, enabled(m, en), self.i.payload.num, self.i.payload.den,
                                    self.frac_bits, self.quotient_bits, lo, hi, name="div")
        with m.If(en):
            m.d.sync += [self.o.payload.value.eq(value), self.o.payload.ovf.eq(ovf)]
        return m


class PipelinedSqrt(wiring.Component):
    """Integer square root ``floor(sqrt(x))`` of an unsigned ``width``-bit ``x``.

    Digit-by-digit (restoring) square root, one stage per result bit, MSB first:
    with ``R = x - root**2``, bit ``k`` is set when ``R >= (root << (k+1)) + (1 << 2k)``.
    Mirror: ``golden.fixed.dataflow.sqrt_int`` (module table).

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
        root = sqrt_stages(m, enabled(m, en), self.i.payload.x, self.root_width, name="sqrt")
        m.d.comb += self.o.payload.root.eq(root)
        return m
