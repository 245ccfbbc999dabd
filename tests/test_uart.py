# amaranth: UnusedElaboratable=no
# (components whose constructor rejects its parameters are never elaborated)
"""hdl/uart.py: the transmitter's exact waveform, TX->RX loopback with random gaps and
consumer stalls, and the receiver's error handling (bad stop bit, overrun, glitches)
on a bit-banged ``rx`` line.  Divisors are 4..8 cycles per bit to keep runs short."""
import random

import pytest
from amaranth.back import rtlil
from amaranth.hdl import Module
from amaranth.lib import stream
from amaranth.lib.wiring import In, Out
from streams import simulate, stream_get, stream_put

from hdl.uart import UARTRx, UARTTx, uart_divisor

# --- helpers ---------------------------------------------------------------------------


def frame_bits(byte, stop=1):
    """The 10 line levels of one 8N1 character."""
    return [0] + [(byte >> k) & 1 for k in range(8)] + [stop]


async def drive_bits(ctx, pin, bits, lengths):
    for bit, n in zip(bits, lengths):
        ctx.set(pin, bit)
        await ctx.tick().repeat(n)


def pulse_counter(signals, counts):
    """A background testbench counting the cycles each signal is high."""
    async def monitor(ctx):
        async for _, _, *values in ctx.tick().sample(*signals):
            for k, v in enumerate(values):
                counts[k] += int(v)
    return monitor


def rx_sim(divisor, drive, n_bytes, max_cycles):
    """Bit-bang ``rx`` with ``drive(ctx, rx)`` while a consumer takes ``n_bytes`` as soon
    as they come; returns (bytes received, [framing_error pulses, overrun pulses])."""
    dut = UARTRx(divisor)
    got, counts = [], [0, 0]

    async def consumer(ctx):
        for _ in range(n_bytes):
            got.append(await stream_get(ctx, dut.o))

    async def driver(ctx):
        await drive(ctx, dut.rx)
        await ctx.tick().repeat(3 * divisor)  # let the last stop bit be sampled

    simulate(dut, driver, consumer, cycles=max_cycles,
             background=[pulse_counter([dut.framing_error, dut.overrun], counts)])
    return got, counts


# --- parameters and signatures ---------------------------------------------------------

def test_divisor_checked():
    for bad in (3, 0, -8):
        with pytest.raises(ValueError, match="divisor must be at least 4"):
            UARTRx(bad)
        with pytest.raises(ValueError, match="divisor must be at least 4"):
            UARTTx(bad)
    for bad in (8.0, True, "8"):
        with pytest.raises(TypeError, match="divisor"):
            UARTRx(bad)
        with pytest.raises(TypeError, match="divisor"):
            UARTTx(bad)


def test_uart_divisor():
    assert uart_divisor(25_000_000, 115_200) == 217
    assert uart_divisor(12_000_000, 115_200) == 104
    assert uart_divisor(8, 2) == 4
    with pytest.raises(ValueError, match="too slow"):
        uart_divisor(1_000_000, 300_000)
    with pytest.raises(ValueError, match=r"2.04 % off"):
        uart_divisor(10_000_000, 1_400_000)
    with pytest.raises(ValueError, match="positive"):
        uart_divisor(0, 9600)


def test_signatures():
    rx, tx = UARTRx(4), UARTTx(4)
    assert rx.signature.members["rx"] == In(1, init=1)
    assert rx.signature.members["o"] == Out(stream.Signature(8))
    assert rx.signature.members["framing_error"] == Out(1)
    assert rx.signature.members["overrun"] == Out(1)
    assert tx.signature.members["i"] == In(stream.Signature(8))
    assert tx.signature.members["tx"] == Out(1, init=1)
    for dut in (rx, tx):
        assert "module" in rtlil.convert(dut)


# --- transmitter -----------------------------------------------------------------------

@pytest.mark.parametrize("divisor", [4, 5])
def test_tx_exact_waveform(divisor):
    """Back-to-back bytes: 10 * divisor cycles each, from the cycle after acceptance."""
    dut = UARTTx(divisor)
    data = [0x00, 0xFF, 0x55, 0xA5, 0x01, 0x80]
    n_cycles = 10 * divisor * (len(data) + 1)
    trace, ready_trace, accepted = [], [], []

    async def tb(ctx):
        assert ctx.get(dut.tx) == 1
        ctx.set(dut.i.valid, 1)  # always offered: every byte as soon as it can go
        ctx.set(dut.i.payload, data[0])
        for cycle in range(n_cycles):
            trace.append(ctx.get(dut.tx))
            ready_trace.append(ctx.get(dut.i.ready))
            transfer = ctx.get(dut.i.valid) and ctx.get(dut.i.ready)
            await ctx.tick()
            if transfer:
                accepted.append(cycle)
                if len(accepted) < len(data):
                    ctx.set(dut.i.payload, data[len(accepted)])
                else:
                    ctx.set(dut.i.valid, 0)

    simulate(dut, tb, cycles=n_cycles + 5)
    period = 10 * divisor
    assert accepted == [k * period for k in range(len(data))]
    expected = [b for byte in data for b in frame_bits(byte) for _ in range(divisor)]
    assert trace[0] == 1 and trace[1:1 + len(expected)] == expected
    assert set(trace[1 + len(expected):]) == {1}  # idle high afterwards
    # ready only in the last cycle of each stop bit while busy, then idle
    busy = len(data) * period
    assert [c for c in range(1, busy) if ready_trace[c]] == accepted[1:]
    assert set(ready_trace[busy:]) == {1}


# --- loopback --------------------------------------------------------------------------

@pytest.mark.parametrize("divisor,seed", [(4, 0), (5, 1), (7, 2)])
def test_loopback_random_gaps_and_stalls(divisor, seed):
    rng = random.Random(seed)
    data = [0x00, 0xFF, 0xA5, 0x5A] + [rng.randrange(256) for _ in range(36)]
    gaps = [rng.choice([0, 0, rng.randrange(1, 3 * divisor)]) for _ in data]
    # the consumer keeps up: it stalls for less than a byte time (10 * divisor)
    stalls = [rng.choice([0, rng.randrange(1, 8 * divisor)]) for _ in data]

    m = Module()
    m.submodules.tx = tx = UARTTx(divisor)
    m.submodules.rx = rx = UARTRx(divisor)
    m.d.comb += rx.rx.eq(tx.tx)
    got, counts = [], [0, 0]

    async def producer(ctx):
        for byte, gap in zip(data, gaps):
            if gap:
                await ctx.tick().repeat(gap)
            await stream_put(ctx, tx.i, byte)

    async def consumer(ctx):
        for stall in stalls:
            if stall:
                await ctx.tick().repeat(stall)
            got.append(await stream_get(ctx, rx.o))

    simulate(m, producer, consumer, cycles=sum(gaps) + 10 * divisor * (len(data) + 2) + 8 * divisor,
             background=[pulse_counter([rx.framing_error, rx.overrun], counts)])
    assert got == data
    assert counts == [0, 0]


# --- receiver on a bit-banged line -----------------------------------------------------

def test_rx_latency():
    """``o.valid`` rises 9 * divisor + divisor // 2 + 3 cycles after ``rx`` falls."""
    for divisor in (4, 5, 8):
        dut = UARTRx(divisor)
        measured = []

        async def tb(ctx):
            await ctx.tick().repeat(3)
            bits = frame_bits(0x96)
            for n, bit in enumerate(b for b in bits for _ in range(divisor)):
                ctx.set(dut.rx, bit)
                if ctx.get(dut.o.valid) and not measured:
                    measured.append(n)
                await ctx.tick()
            for n in range(len(bits) * divisor, 12 * divisor):
                if ctx.get(dut.o.valid) and not measured:
                    measured.append(n)
                await ctx.tick()
            assert ctx.get(dut.o.payload) == 0x96

        simulate(dut, tb, cycles=15 * divisor)
        assert measured == [9 * divisor + divisor // 2 + 3]


def test_rx_bad_stop_bit_flagged_and_dropped():
    d = 6

    async def drive(ctx, rx):
        for byte, stop in [(0x55, 1), (0x3C, 0), (0xA7, 1), (0x00, 0), (0x81, 1)]:
            bits = frame_bits(byte, stop)
            await drive_bits(ctx, rx, bits, [d] * len(bits))
            if not stop:  # the line recovers after a while
                await drive_bits(ctx, rx, [1], [2 * d])

    got, counts = rx_sim(d, drive, 3, 80 * d)
    assert got == [0x55, 0xA7, 0x81]
    assert counts == [2, 0]  # two framing errors, no overrun


def test_rx_break_gives_one_error():
    d = 4

    async def drive(ctx, rx):
        await drive_bits(ctx, rx, [0, 1], [40 * d, 2 * d])  # a long break, then idle
        await drive_bits(ctx, rx, frame_bits(0x42), [d] * 10)

    got, counts = rx_sim(d, drive, 1, 60 * d)
    assert got == [0x42] and counts == [1, 0]


def test_rx_overrun_keeps_first_byte_drops_new():
    d = 4
    dut = UARTRx(d)
    counts = [0, 0]
    got = []

    async def tb(ctx):
        for byte in (0x11, 0x22, 0x33):  # nobody takes them
            await drive_bits(ctx, dut.rx, frame_bits(byte), [d] * 10)
        await ctx.tick().repeat(3 * d)
        assert ctx.get(dut.o.valid) and ctx.get(dut.o.payload) == 0x11
        got.append(await stream_get(ctx, dut.o))
        await drive_bits(ctx, dut.rx, frame_bits(0x44), [d] * 10)
        got.append(await stream_get(ctx, dut.o))

    simulate(dut, tb, cycles=60 * d, background=[pulse_counter([dut.framing_error, dut.overrun], counts)])
    assert got == [0x11, 0x44]
    assert counts == [0, 2]


def test_rx_ignores_short_glitch_and_tolerates_edge_jitter():
    d = 8
    rng = random.Random(3)
    data = [rng.randrange(256) for _ in range(12)]

    async def drive(ctx, rx):
        await drive_bits(ctx, rx, [1, 0, 1], [4, d // 2 - 1, 2 * d])  # a glitch
        for byte in data:
            lengths, drift = [], 0
            for _ in range(10):  # every edge moves by up to +-1 cycle
                e = rng.choice([e for e in (-1, 0, 1) if abs(drift + e) <= 1])
                drift += e
                lengths.append(d + e)
            await drive_bits(ctx, rx, frame_bits(byte), lengths)

    got, counts = rx_sim(d, drive, len(data), 12 * d * (len(data) + 2))
    assert got == data and counts == [0, 0]
