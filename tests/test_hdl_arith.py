# amaranth: UnusedElaboratable=no
# (components whose constructor rejects its parameters are never elaborated)
"""hdl/arith.py against its exact NumPy mirror, the datapath's own semantics
(golden/fixed/dataflow.py: ``mul_int``, ``div_int``, ``sqrt_int``, ``cast_int``), bit for bit.

Each component is simulated with a seeded random batch of operands (edge cases
included) pushed through its input stream with random gaps on ``i.valid`` and random
stalls on ``o.ready``; outputs are collected in order and compared with the mirror.
A separate stall-free, back-to-back run checks ``latency`` and II = 1.  The mirror
itself is checked against Python's arbitrary-precision integers, and against the
graph evaluator's one-operation graphs.
"""
import math
import random

import numpy as np
import pytest
from amaranth.back import rtlil
from amaranth.hdl import signed, unsigned
from amaranth.lib import data, stream
from amaranth.lib.wiring import In, Out
from streams import simulate, stream_get, stream_put

from golden.fixed import dataflow as df
from golden.fixed.dataflow import Fmt
from hdl.arith import (
    PipelinedDivider,
    PipelinedSqrt,
    SatMul,
    divider_iterated,
    divider_stages,
    enabled,
    sqrt_iterated,
    sqrt_stages,
)

# --- stream helpers ------------------------------------------------------------------


def _fields(payload, names):
    return {n: int(payload[n]) for n in names}


def run_random(dut, inputs, out_names, *, seed, gap=0.3, stall=0.3):
    """Push ``inputs`` (dicts) with random input gaps and output stalls; outputs in order."""
    rng = random.Random(seed)
    gaps = [rng.randrange(3) if rng.random() < gap else 0 for _ in inputs]
    stalls = [rng.randrange(4) if rng.random() < stall else 0 for _ in inputs]
    outputs = []

    async def producer(ctx):
        for payload, g in zip(inputs, gaps):
            if g:
                await ctx.tick().repeat(g)
            await stream_put(ctx, dut.i, payload)

    async def consumer(ctx):
        for s in stalls:
            if s:
                await ctx.tick().repeat(s)
            outputs.append(_fields(await stream_get(ctx, dut.o), out_names))

    simulate(dut, producer, consumer, cycles=sum(gaps) + sum(stalls) + 2 * len(inputs) + dut.latency + 50)
    return outputs


def run_back_to_back(dut, inputs, out_names):
    """Stall-free run, one input per cycle: (input transfer cycles, output cycles, outputs)."""
    in_cycles, out_cycles, outputs = [], [], []

    async def tb(ctx):
        ctx.set(dut.o.ready, 1)
        cycle = 0
        while len(outputs) < len(inputs):
            j = len(in_cycles)
            ctx.set(dut.i.valid, j < len(inputs))
            if j < len(inputs):
                ctx.set(dut.i.payload, inputs[j])
            *_, iv, ir, ov, op = await ctx.tick().sample(
                dut.i.valid, dut.i.ready, dut.o.valid, dut.o.payload)
            if iv and ir:
                in_cycles.append(cycle)
            if ov:
                out_cycles.append(cycle)
                outputs.append(_fields(op, out_names))
            cycle += 1

    simulate(dut, tb, cycles=len(inputs) + dut.latency + 50)
    return in_cycles, out_cycles, outputs


def check_latency_and_ii(dut, inputs, out_names, expected):
    in_c, out_c, outputs = run_back_to_back(dut, inputs, out_names)
    assert in_c == list(range(len(inputs)))  # never stalled: ready every cycle
    assert [o - i for i, o in zip(in_c, out_c)] == [dut.latency] * len(inputs)
    assert out_c == list(range(dut.latency, dut.latency + len(inputs)))  # II = 1
    assert outputs == expected


def check_single_latency(dut, payload):
    """Cycles from one accepted input to its output being valid, into an idle pipeline."""
    measured = []

    async def tb(ctx):
        ctx.set(dut.o.ready, 1)
        await ctx.tick().repeat(2)
        await stream_put(ctx, dut.i, payload)
        n = 1
        while not ctx.get(dut.o.valid):
            await ctx.tick()
            n += 1
        measured.append(n)

    simulate(dut, tb, cycles=dut.latency + 50)
    assert measured == [dut.latency]


def converted(dut):
    """``dut`` after converting it to RTLIL (which also marks it used for Amaranth)."""
    assert "module" in rtlil.convert(dut)
    return dut


# --- the mirror: each component is one dataflow operation on integer formats -----------

def signed_range(width):
    return Fmt(width, 0).lo, Fmt(width, 0).hi


def mirror_mul(a, b, aw, bw, shift, ow):
    """``SatMul(aw, bw, shift, ow)``: the dataflow's mul of (aw, shift) by (bw, 0) at (ow, 0)."""
    return df.mul_int(a, Fmt(aw, shift), b, Fmt(bw, 0), Fmt(ow, 0))


def mirror_div(num, den, nw, dw, frac, ow):
    """``PipelinedDivider(nw, dw, frac, ow)``: the dataflow's div of (nw, 0) by (dw, 0) at (ow, frac)."""
    return df.div_int(num, Fmt(nw, 0), den, Fmt(dw, 0), Fmt(ow, frac))


def sqrt_fmts(width):
    return Fmt(width, 0, signed=False), Fmt((width + 1) // 2, 0, signed=False)


def mirror_sqrt(x, width):
    """``PipelinedSqrt(width)``: the dataflow's sqrt of unsigned (width, 0) at ((width+1)//2, 0)."""
    root, clipped = df.sqrt_int(x, *sqrt_fmts(width))
    assert not clipped.any()  # the root always fits
    return root


def signed_edges(width):
    lo, hi = signed_range(width)
    return [0, 1, -1, 2, -2, hi, lo, hi - 1, lo + 1]


def rand_signed(rng, width, n):
    lo, hi = signed_range(width)
    return rng.integers(lo, hi + 1, n, dtype=np.int64)


def boundary_targets(out_width):
    """Results on and next to the saturation limits of a signed ``out_width`` output."""
    lo, hi = signed_range(out_width)
    return [hi - 1, hi, hi + 1, lo - 1, lo, lo + 1]


def _expected(value, ovf):
    return [{"value": int(v), "ovf": int(f)} for v, f in zip(value, ovf)]


# --- SatMul --------------------------------------------------------------------------

MUL_CASES = [(18, 18, 15, 18), (8, 6, 0, 12), (12, 12, 4, 30)]


def mul_operands(aw, bw, shift, ow, seed, n_random=300):
    rng = np.random.default_rng(seed)
    ea, eb = signed_edges(aw), signed_edges(bw)
    a = [x for x in ea for _ in eb] + list(rand_signed(rng, aw, n_random))
    b = [y for _ in ea for y in eb] + list(rand_signed(rng, bw, n_random))
    # small operands too, where the rounding bit matters
    a += list(rng.integers(-8, 9, 30))
    b += list(rand_signed(rng, bw, 30))
    # products that round onto and next to the saturation limits
    (alo, ahi), (blo, bhi) = signed_range(aw), signed_range(bw)
    for t in boundary_targets(ow):
        for x in [ahi, alo, *(int(v) for v in rand_signed(rng, aw, 4))]:
            if x == 0:
                continue
            for y in (((t << shift) // x) + dy for dy in (-1, 0, 1)):
                if blo <= y <= bhi:
                    a.append(x)
                    b.append(y)
    return np.array(a, dtype=np.int64), np.array(b, dtype=np.int64)


@pytest.mark.parametrize("aw,bw,shift,ow", MUL_CASES)
def test_satmul_random_stream(aw, bw, shift, ow):
    dut = SatMul(aw, bw, shift, ow)
    a, b = mul_operands(aw, bw, shift, ow, seed=aw * 100 + shift)
    value, ovf = mirror_mul(a, b, aw, bw, shift, ow)
    if ow < aw + bw - shift:
        assert ovf.any() and not ovf.all()  # the batch exercises saturation
    inputs = [{"a": int(x), "b": int(y)} for x, y in zip(a, b)]
    outputs = run_random(dut, inputs, ("value", "ovf"), seed=shift + ow)
    assert outputs == _expected(value, ovf)


def test_satmul_exhaustive_small():
    dut = SatMul(5, 4, 2, 5)
    a, b = (g.ravel() for g in np.meshgrid(np.arange(-16, 16), np.arange(-8, 8)))
    value, ovf = mirror_mul(a, b, 5, 4, 2, 5)
    inputs = [{"a": int(x), "b": int(y)} for x, y in zip(a, b)]
    assert run_random(dut, inputs, ("value", "ovf"), seed=5) == _expected(value, ovf)


def test_satmul_latency():
    dut = SatMul(18, 18, 15, 18)
    assert dut.latency == 3
    a, b = mul_operands(18, 18, 15, 18, seed=1, n_random=10)
    inputs = [{"a": int(x), "b": int(y)} for x, y in zip(a[:40], b[:40])]
    check_latency_and_ii(dut, inputs, ("value", "ovf"), _expected(*mirror_mul(a[:40], b[:40], 18, 18, 15, 18)))
    check_single_latency(SatMul(18, 18, 15, 18), {"a": 3, "b": -5})


def test_satmul_signature():
    dut = converted(SatMul(18, 17, 15, 20))
    assert set(dut.signature.members) == {"i", "o"}
    assert dut.signature.members["i"] == In(stream.Signature(
        data.StructLayout({"a": signed(18), "b": signed(17)})))
    assert dut.signature.members["o"] == Out(stream.Signature(
        data.StructLayout({"value": signed(20), "ovf": unsigned(1)})))
    assert dut.i.payload.a.shape() == signed(18)
    assert dut.o.payload.value.shape() == signed(20)
    assert len(dut.o.payload.ovf) == 1


def test_satmul_parameter_errors():
    with pytest.raises(TypeError, match="a_width"):
        SatMul(18.0, 18, 0, 18)
    with pytest.raises(ValueError, match="shift"):
        SatMul(8, 8, 16, 18)
    with pytest.raises(ValueError, match="out_width"):
        SatMul(8, 8, 0, 1)


# --- PipelinedDivider ----------------------------------------------------------------

DIV_CASES = [(16, 12, 8, 16), (10, 8, 4, 16)]


def div_operands(nw, dw, frac, ow, seed, n_random=300):
    rng = np.random.default_rng(seed)
    en, ed = signed_edges(nw), signed_edges(dw)
    num = [x for x in en for _ in ed] + list(rand_signed(rng, nw, n_random))
    den = [y for _ in en for y in ed] + list(rand_signed(rng, dw, n_random // 2)) \
        + list(rng.integers(-40, 41, n_random - n_random // 2))  # small: saturation, 0
    # quotients on and next to the saturation limits
    (nlo, nhi), (dlo, dhi) = signed_range(nw), signed_range(dw)
    for t in boundary_targets(ow):
        for y in [1, -1, dhi, dlo, *(int(v) for v in rand_signed(rng, dw, 4))]:
            if y == 0:
                continue
            for x in (((t * y) >> frac) + dx for dx in (-1, 0, 1)):
                if nlo <= x <= nhi:
                    num.append(x)
                    den.append(y)
    return np.array(num, dtype=np.int64), np.array(den, dtype=np.int64)


@pytest.mark.parametrize("nw,dw,frac,ow", DIV_CASES)
def test_divider_random_stream(nw, dw, frac, ow):
    dut = PipelinedDivider(nw, dw, frac, ow)
    num, den = div_operands(nw, dw, frac, ow, seed=nw + frac)
    value, ovf = mirror_div(num, den, nw, dw, frac, ow)
    assert (den == 0).any() and ovf.any() and not ovf.all()
    inputs = [{"num": int(x), "den": int(y)} for x, y in zip(num, den)]
    outputs = run_random(dut, inputs, ("value", "ovf"), seed=nw)
    assert outputs == _expected(value, ovf)


@pytest.mark.parametrize("nw,dw,frac,ow", [(6, 4, 3, 5), (5, 4, 2, 8)])
def test_divider_exhaustive_small(nw, dw, frac, ow):
    dut = PipelinedDivider(nw, dw, frac, ow)
    (nlo, nhi), (dlo, dhi) = signed_range(nw), signed_range(dw)
    num, den = (g.ravel() for g in np.meshgrid(np.arange(nlo, nhi + 1), np.arange(dlo, dhi + 1)))
    value, ovf = mirror_div(num, den, nw, dw, frac, ow)
    inputs = [{"num": int(x), "den": int(y)} for x, y in zip(num, den)]
    assert run_random(dut, inputs, ("value", "ovf"), seed=nw) == _expected(value, ovf)


def test_divider_latency():
    dut = PipelinedDivider(16, 12, 8, 16)
    assert dut.quotient_bits == 16 and dut.latency == 18
    assert dut.quotient_bits == df.quotient_bits(Fmt(16, 0), Fmt(12, 0), Fmt(16, 8))
    assert converted(PipelinedDivider(10, 8, 4, 16)).latency == 14 + 2
    num, den = div_operands(16, 12, 8, 16, seed=2, n_random=10)
    num, den = num[-30:], den[-30:]
    inputs = [{"num": int(x), "den": int(y)} for x, y in zip(num, den)]
    check_latency_and_ii(dut, inputs, ("value", "ovf"), _expected(*mirror_div(num, den, 16, 12, 8, 16)))
    check_single_latency(PipelinedDivider(16, 12, 8, 16), {"num": 100, "den": -7})


def test_divider_signature():
    dut = converted(PipelinedDivider(16, 12, 8, 20))
    assert dut.signature.members["i"] == In(stream.Signature(
        data.StructLayout({"num": signed(16), "den": signed(12)})))
    assert dut.signature.members["o"] == Out(stream.Signature(
        data.StructLayout({"value": signed(20), "ovf": unsigned(1)})))
    assert dut.i.payload.den.shape() == signed(12)


def test_divider_parameter_errors():
    with pytest.raises(TypeError, match="frac_bits"):
        PipelinedDivider(16, 12, None, 16)
    with pytest.raises(ValueError, match="frac_bits"):
        PipelinedDivider(40, 12, 30, 16)
    with pytest.raises(ValueError, match="den_width"):
        PipelinedDivider(16, 1, 0, 16)


# --- PipelinedSqrt -------------------------------------------------------------------

def sqrt_operands(width, seed, n_random=300):
    rng = np.random.default_rng(seed)
    top = (1 << width) - 1
    r = rng.integers(0, math.isqrt(top) + 1, 40)
    x = [0, 1, 2, 3, 4, 5, 8, 9, top, top - 1, top // 2] + list(r * r) \
        + list(np.maximum(r * r - 1, 0)) + list(rng.integers(0, top + 1, n_random))
    return np.array(x, dtype=np.int64)


@pytest.mark.parametrize("width", [17, 16])
def test_sqrt_random_stream(width):
    dut = PipelinedSqrt(width)
    x = sqrt_operands(width, seed=width)
    expected = [{"root": int(r)} for r in mirror_sqrt(x, width)]
    outputs = run_random(dut, [{"x": int(v)} for v in x], ("root",), seed=width)
    assert outputs == expected


def test_sqrt_latency():
    dut = PipelinedSqrt(17)
    assert dut.latency == 9 and dut.root_width == df.root_bits(*sqrt_fmts(17))
    x = sqrt_operands(17, seed=3, n_random=10)[:40]
    check_latency_and_ii(dut, [{"x": int(v)} for v in x], ("root",),
                         [{"root": int(r)} for r in mirror_sqrt(x, 17)])
    check_single_latency(PipelinedSqrt(17), {"x": 1000})
    check_single_latency(PipelinedSqrt(1), {"x": 1})


def test_sqrt_exhaustive_small():
    x = np.arange(1 << 8)
    out = run_random(PipelinedSqrt(8), [{"x": int(v)} for v in x], ("root",), seed=8)
    assert [o["root"] for o in out] == [math.isqrt(int(v)) for v in x]


def test_sqrt_signature():
    dut = converted(PipelinedSqrt(17))
    assert dut.signature.members["i"] == In(stream.Signature(
        data.StructLayout({"x": unsigned(17)})))
    assert dut.signature.members["o"] == Out(stream.Signature(
        data.StructLayout({"root": unsigned(9)})))
    with pytest.raises(ValueError, match="width"):
        PipelinedSqrt(0)
    with pytest.raises(TypeError, match="width"):
        PipelinedSqrt(True)


# --- divider_iterated, sqrt_iterated (a unit doing ii stages in turn) -----------------

def _iterated_bench(ii, digits, seed, cycles=360, stall=0.3):
    """Random dividers and roots, each unrolled (``divider_stages``, ``sqrt_stages``) and
    iterated at ``ii`` beside it on the same operands: new operands every cycle (so the
    cycles between a unit's phases carry other values), ``en`` low 30% of the cycles, each
    iterated one at a random phase. Returns (mismatches, results compared); every
    unrolled result is also checked against Python's integers."""
    from amaranth.hdl import Module, Mux, Signal
    rnd = random.Random(seed)
    m, en = Module(), Signal()
    phase = Signal(range(ii))
    with m.If(en):
        m.d.sync += phase.eq(Mux(phase == ii - 1, 0, phase + 1))
    sync = enabled(m, en)
    divs, roots = [], []
    for i in range(10):
        wn, wd, shift = rnd.randint(2, 9), rnd.randint(2, 7), rnd.randint(0, 4)
        nb = wn + shift  # quotient bits below, at and above the dividend's
        qbits = rnd.choice([nb, max(1, nb - rnd.randint(1, 4)), nb + rnd.randint(1, 3), rnd.randint(1, nb)])
        w, p = rnd.randint(2, qbits + 2), rnd.randrange(ii)
        num = Signal(signed(wn) if rnd.random() < 0.85 else unsigned(wn), name=f"num{i}")
        den = Signal(signed(wd) if rnd.random() < 0.8 else unsigned(wd), name=f"den{i}")
        lo, hi = -(1 << (w - 1)), (1 << (w - 1)) - 1
        want = divider_stages(m, sync, num, den, shift, qbits, lo, hi, digits, f"s{i}")
        got = divider_iterated(m, sync, num, den, shift, qbits, lo, hi, digits, ii, phase == p, f"i{i}")
        divs.append((num, den, shift, qbits, w, p, want, got))
    for i in range(8):
        rb = rnd.randint(1, 9)  # inputs narrower than 2 rb, as wide and wider (all ones)
        x = Signal(rnd.choice([2 * rb, 2 * rb + 1, 2 * rb - 1, 2 * rb + 3, max(1, 2 * rb - 4)]), name=f"x{i}")
        p = rnd.randrange(ii)
        roots.append((x, rb, p, sqrt_stages(m, sync, x, rb, digits, f"ss{i}"),
                      sqrt_iterated(m, sync, x, rb, digits, ii, phase == p, f"si{i}")))
    log = []

    async def bench(ctx):
        n = 0  # enabled cycles so far
        for _ in range(cycles):
            e = rnd.random() >= stall
            ctx.set(en, e)
            ins = []
            for num, den, *_ in divs:
                a = rnd.randrange(1 << len(num)) - ((1 << len(num) - 1) if num.shape().signed else 0)
                sd = den.shape().signed
                lo_d, hi_d = -(1 << len(den) - 1) if sd else 0, (1 << len(den) - sd) - 1
                b = rnd.choice([0, 1, max(lo_d, -1), lo_d, hi_d, rnd.randint(lo_d, hi_d)])
                ctx.set(num, a), ctx.set(den, b)
                ins.append((a, b))
            for x, *_ in roots:
                v = rnd.choice([rnd.randrange(1 << len(x)), max(0, (1 << len(x)) - 1 - rnd.randrange(3))])
                ctx.set(x, v)
                ins.append(v)
            outs = [(ctx.get(w[0]), ctx.get(w[1]), ctx.get(g[0]), ctx.get(g[1])) for *_, w, g in divs]
            outs += [(ctx.get(w), ctx.get(g)) for *_, w, g in roots]
            log.append((n, e, ins, outs))
            await ctx.tick()
            n += e
    simulate(m, bench)
    operands = {n: ins for n, e, ins, _ in log if e}  # those of the n-th enabled cycle
    bad = compared = 0
    for n, _, _, outs in log:
        for i, (num, den, shift, qbits, w, p, *_) in enumerate(divs):
            j = n - 1 - -(-qbits // digits)  # the enabled cycle the operands were read in
            if j not in operands:
                continue
            a, b = operands[j][i]
            if b and abs(a << shift) // abs(b) >= 1 << qbits:  # more than the quotient's bits
                ref = _py_sat((1 if (a < 0) == (b < 0) else -1) << w, w)
            else:
                ref = _py_div(a, b, shift, w)
            v1, f1, v2, f2 = outs[i]
            bad += (v1, f1) != ref
            if j % ii == (p - 1) % ii:  # an operand the iterated one took
                compared += 1
                bad += (v2, f2) != (v1, f1)
        for k, (x, rb, p, *_) in enumerate(roots):
            j = n - -(-rb // digits)
            if j not in operands:
                continue
            v1, v2 = outs[len(divs) + k]
            bad += v1 != min(math.isqrt(operands[j][len(divs) + k]), (1 << rb) - 1)
            if j % ii == p:
                compared += 1
                bad += v2 != v1
    return bad, compared


@pytest.mark.parametrize("ii, digits", [(2, 1), (3, 1), (4, 2), (5, 3), (7, 2), (3, 4)])
def test_iterated_units_equal_the_stages(ii, digits):
    """At ii > 1 a divider's or a square root's unit does ii stages in turn: for dividends,
    divisors and quotient widths of every relation (signs, unsigned divisors with their
    top bit set, zero divisors, quotients too
    large, quotient bits below and above the dividend's, padded to digits) and roots of
    inputs past 2 root_bits (all ones), with stalls, the same results in the same cycle as
    the unrolled stages, which equal Python's integers."""
    for seed in (1, 2):
        bad, compared = _iterated_bench(ii, digits, seed=100 * ii + 10 * digits + seed)
        assert bad == 0 and compared > 600


# --- the mirror (the dataflow's semantics) against Python integers ------------------

def _py_round_shift(x, s):
    return x if s == 0 else (x + (1 << (s - 1))) >> s  # Python >> is floor


def _py_sat(x, w):
    lo, hi = -(1 << (w - 1)), (1 << (w - 1)) - 1
    return min(max(x, lo), hi), not lo <= x <= hi


def _big_ints(rng, n, bits):
    x = rng.integers(-(1 << bits), 1 << bits, n, dtype=np.int64)
    return np.concatenate([x, [0, 1, -1, 2, -2, (1 << bits) - 1, -(1 << bits)]]).astype(np.int64)


def test_golden_saturate():
    """A cast between integer formats saturates (and flags) exactly."""
    rng = np.random.default_rng(10)
    x = _big_ints(rng, 500, 62)
    x = np.concatenate([x, [np.iinfo(np.int64).max, np.iinfo(np.int64).min]])
    for w in (1, 2, 8, 18, 33, 63, 64):
        v, f = df.cast_int(x, Fmt(64, 0), Fmt(w, 0))
        assert v.dtype == np.int64 and f.dtype == bool
        assert [(int(a), bool(b)) for a, b in zip(v, f)] == [_py_sat(int(a), w) for a in x]


def test_golden_round_shift():
    """A cast that drops fraction bits rounds half up, and cannot overflow int64."""
    rng = np.random.default_rng(11)
    x = np.concatenate([_big_ints(rng, 500, 62), [np.iinfo(np.int64).max, np.iinfo(np.int64).min]])
    for s in (0, 1, 2, 7, 15, 31, 62):
        v, f = df.cast_int(x, Fmt(64, s), Fmt(64, 0))
        assert not f.any()
        assert [int(r) for r in v] == [_py_round_shift(int(a), s) for a in x]
    # half up, not half away from zero
    v, _ = df.cast_int(np.array([-3, -2, -1, 1, 2, 3]), Fmt(8, 1), Fmt(8, 0))
    assert list(v) == [-1, -1, 0, 1, 1, 2]


def test_golden_mul():
    rng = np.random.default_rng(12)
    a, b = _big_ints(rng, 400, 30), _big_ints(rng, 400, 30)[::-1].copy()
    for s, w in ((0, 64), (15, 18), (30, 32), (3, 8)):
        v, f = df.mul_int(a, Fmt(31, s), b, Fmt(31, 0), Fmt(w, 0))
        exp = [_py_sat(_py_round_shift(int(x) * int(y), s), w) for x, y in zip(a, b)]
        assert [(int(p), bool(q)) for p, q in zip(v, f)] == exp
    # products beyond int64 are computed with Python integers, exactly
    a, b = _big_ints(rng, 200, 40), _big_ints(rng, 200, 40)[::-1].copy()
    for s, w in ((0, 64), (20, 64), (50, 40)):
        v, f = df.mul_int(a, Fmt(41, s), b, Fmt(41, 0), Fmt(w, 0))
        assert v.dtype == np.int64
        exp = [_py_sat(_py_round_shift(int(x) * int(y), s), w) for x, y in zip(a, b)]
        assert [(int(p), bool(q)) for p, q in zip(v, f)] == exp


def _py_div(n, d, frac, w):
    lo, hi = -(1 << (w - 1)), (1 << (w - 1)) - 1
    if d == 0:
        return (hi if n >= 0 else lo), True
    N = n << frac
    q = abs(N) // abs(d)
    return _py_sat(q if (N < 0) == (d < 0) else -q, w)


def test_golden_div():
    rng = np.random.default_rng(13)
    num = _big_ints(rng, 400, 20)
    den = np.concatenate([_big_ints(rng, 200, 20), rng.integers(-5, 6, num.size - 207)])
    den = rng.permutation(den)
    assert (den == 0).any()
    for frac, w in ((0, 64), (16, 24), (30, 40), (8, 8), (50, 64)):  # 50: beyond int64
        v, f = df.div_int(num, Fmt(21, 0), den, Fmt(21, 0), Fmt(w, frac))
        exp = [_py_div(int(n), int(d), frac, w) for n, d in zip(num, den)]
        assert [(int(p), bool(q)) for p, q in zip(v, f)] == exp
    i8 = Fmt(8, 0)
    assert df.div_int(-7, i8, 2, i8, i8)[0] == -3  # truncation toward zero
    assert df.div_int(0, i8, 0, i8, Fmt(8, 4))[0] == 127 and df.div_int(-1, i8, 0, i8, Fmt(8, 4))[0] == -128
    # the fractions of the operands count: (a * 2**-fa) / (b * 2**-fb) at fo
    assert df.div_int(3 << 4, Fmt(12, 4), 2 << 2, Fmt(8, 2), Fmt(16, 8))[0] == int(1.5 * 2**8)


def test_golden_isqrt():
    rng = np.random.default_rng(14)
    for w in (1, 2, 17, 32, 52, 53, 62):
        top = (1 << w) - 1
        r = rng.integers(0, math.isqrt(top) + 1, 300, dtype=np.int64)
        x = np.concatenate([rng.integers(0, top, 300, dtype=np.int64, endpoint=True),
                            r * r, np.maximum(r * r - 1, 0), np.minimum(r * r + 1, top),
                            [0, top, top - 1 if top else 0]]).astype(np.int64)
        assert [int(v) for v in mirror_sqrt(x, w)] == [math.isqrt(int(a)) for a in x]
    # beyond int64 (Python integers), a negative input counts as 0, and the fractions
    big = np.array([(1 << 80) - 1, 1 << 80, 3 ** 50], dtype=object)
    assert list(df.isqrt_exact(big)) == [math.isqrt(int(v)) for v in big]
    assert list(df.sqrt_int(np.array([-5, 0, 4]), Fmt(8, 0), Fmt(4, 0, signed=False))[0]) == [0, 0, 2]
    assert df.sqrt_int(np.array([2 << 8]), Fmt(16, 8), Fmt(16, 8))[0][0] == math.isqrt(2 << 16)


@pytest.mark.parametrize("op,fmts", [
    ("mul", (Fmt(18, 15), Fmt(18, 0), Fmt(18, 0))),
    ("mul", (Fmt(12, 4), Fmt(12, 0), Fmt(14, 0))),
    ("div", (Fmt(16, 0), Fmt(12, 0), Fmt(16, 8))),
    ("div", (Fmt(10, 0), Fmt(8, 0), Fmt(16, 4))),
    ("sqrt", (Fmt(17, 0, signed=False), Fmt(9, 0, signed=False))),
])
def test_mirror_is_the_graph_evaluator(op, fmts):
    """A one-operation graph evaluated by the datapath's evaluator gives the mirror's
    values and flags (its overflow is the operation's clip bit)."""
    rng = np.random.default_rng(15)
    g = df.Graph()
    ins = [g.input(f"x{i}", f) for i, f in enumerate(fmts[:-1])]
    node = getattr(g, op)(*ins, fmts[-1], name=op)
    g.output("y", node)
    xs = [np.concatenate([rng.integers(f.lo, f.hi + 1, 500), [f.lo, f.hi, 0]]) for f in fmts[:-1]]
    if op == "div":
        xs[1][:60] = 0
    out, ovf = df.evaluate(g, {f"x{i}": x for i, x in enumerate(xs)}, {})
    mirror = {"mul": df.mul_int, "div": df.div_int, "sqrt": df.sqrt_int}[op]
    v, clipped = mirror(*(z for pair in zip(xs, fmts[:-1]) for z in pair), fmts[-1])
    assert np.array_equal(out["y"], v) and np.array_equal(ovf, clipped)
    if op != "sqrt":
        assert clipped.any() and not clipped.all()


@pytest.mark.parametrize("call,exc,match", [
    (lambda: Fmt(0, 0), ValueError, "width"),
    (lambda: Fmt(257, 0), ValueError, "width"),
    (lambda: df.div_int([1], Fmt(8, 4), [1], Fmt(8, 0), Fmt(8, 2)), ValueError, "fraction"),
    (lambda: df.sqrt_int([1], Fmt(8, 5), Fmt(8, 2)), ValueError, "frac"),
    (lambda: df.Graph().div(df.Graph().input("a", Fmt(8, 4)), df.Graph().input("b", Fmt(8, 0)),
                            Fmt(8, 2)), ValueError, "fraction"),
    (lambda: df.Graph().sqrt(df.Graph().input("a", Fmt(8, 5)), Fmt(8, 2)), ValueError, "frac"),
])
def test_golden_format_errors(call, exc, match):
    """Formats are checked when an operation is built (the evaluator never sees a bad one)."""
    with pytest.raises(exc, match=match):
        call()


def test_golden_input_outside_its_format_is_an_error():
    g = df.Graph()
    g.output("y", g.sqrt(g.input("x", Fmt(8, 0, signed=False)), Fmt(4, 0, signed=False)))
    with pytest.raises(ValueError, match="outside u8.0"):
        df.evaluate(g, {"x": np.array([1, 256])}, {})
    with pytest.raises(ValueError, match="outside u8.0"):
        df.evaluate(g, {"x": np.array([-1])}, {})
