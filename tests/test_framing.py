# amaranth: UnusedElaboratable=no
# (components whose constructor rejects its parameters are never elaborated)
"""hdl/framing.py against quadpf/protocol.py.

``FrameReceiver`` is fed frames encoded by the protocol module, byte by byte, with random
input gaps (below the timeout) and a consumer that stalls at random before reading the
payload through the read port and accepting the frame.  Each *exchange* is a burst of
bytes followed by a quiet spell (longer than the timeout), like a host waiting for its
response; the frames and error codes that come out during it are compared with what the
protocol says.  One test runs the bytes through ``UARTTx -> UARTRx`` first.
``FrameTransmitter``'s output is decoded by ``protocol.FrameDecoder``.
"""
import random

import pytest
from amaranth.back import rtlil
from amaranth.hdl import Module, Value
from amaranth.lib import stream, wiring
from amaranth.lib.wiring import In, Out
from common import random_frames
from streams import simulate, stream_get, stream_put

from hdl.framing import CRC16, FRAME_HEADER, FrameReceiver, FrameTransmitter
from hdl.uart import UARTRx, UARTTx
from quadpf import protocol as p

MAXP, TIMEOUT = 16, 24
BAD_CRC, BAD_LENGTH, TRUNCATED = p.STATUS_BAD_CRC, p.STATUS_BAD_LENGTH, p.STATUS_TRUNCATED


# --- helpers ---------------------------------------------------------------------------

def stream_rules(streams, violations):
    """A background testbench: once ``valid`` is high, it and the payload hold until the
    transfer (the lib.stream rule).  (``async for``: a background testbench left waiting
    in ``until()`` or ``repeat()`` when the simulation ends raises when collected.)"""
    async def checker(ctx):
        held = [None] * len(streams)
        signals = [x for s in streams for x in (s.valid, s.ready, Value.cast(s.payload))]
        async for _, _, *values in ctx.tick().sample(*signals):
            for k, s in enumerate(streams):
                valid, ready, payload = values[3 * k:3 * k + 3]
                if held[k] is not None and (not valid or payload != held[k]):
                    violations.append((s, held[k], valid, payload))
                held[k] = payload if valid and not ready else None
    return checker


def run_exchanges(exchanges, *, seed, dut=None, top=None, source=None, settle=None,
                  max_gap=4, max_stall=6):
    """Send each exchange's bytes to ``source`` (default ``dut.i``), then stay quiet for
    ``settle`` cycles and until nothing is pending.  An exchange is bytes, or a tuple of
    bytes and ints (idle cycles) sent in turn; bytes get random gaps up to ``max_gap``.
    Returns the outcomes of each exchange, ``("frame", cmd, payload)`` or
    ``("error", code)``, and the counters."""
    dut = dut or FrameReceiver(MAXP, TIMEOUT)
    source = source if source is not None else dut.i
    settle = settle or dut.timeout + 8
    rng_in, rng_out = random.Random(seed), random.Random(seed + 1000)
    outcomes = [[] for _ in exchanges]
    state = {"exchange": 0, "busy": False, "done": False}
    counters, violations = {}, []

    async def consumer(ctx):
        while not state["done"]:
            await ctx.tick()
            if not (ctx.get(dut.frame.valid) or ctx.get(dut.error.valid)):
                continue
            state["busy"] = True
            stall = rng_out.choice([0, rng_out.randrange(1, max_stall + 1)])
            if stall:
                await ctx.tick().repeat(stall)
            if ctx.get(dut.error.valid):
                code = await stream_get(ctx, dut.error)
                outcomes[state["exchange"]].append(("error", code))
            else:
                cmd, length = ctx.get(dut.frame.payload.cmd), ctx.get(dut.frame.payload.len)
                data = bytearray()
                for addr in range(length):  # 1-cycle read latency
                    ctx.set(dut.rd_addr, addr)
                    await ctx.tick()
                    data.append(ctx.get(dut.rd_data))
                await stream_get(ctx, dut.frame)
                outcomes[state["exchange"]].append(("frame", cmd, bytes(data)))
            state["busy"] = False

    async def sender(ctx):
        for k, exchange in enumerate(exchanges):
            state["exchange"] = k
            for part in (exchange if isinstance(exchange, tuple) else (exchange,)):
                if isinstance(part, int):  # idle cycles
                    await ctx.tick().repeat(part)
                    continue
                for byte in part:
                    gap = rng_in.choice([0, 0, rng_in.randrange(max_gap + 1)])
                    if gap:
                        await ctx.tick().repeat(gap)
                    await stream_put(ctx, source, byte)
            quiet = 0
            while quiet < settle or state["busy"] or ctx.get(dut.frame.valid) \
                    or ctx.get(dut.error.valid):
                await ctx.tick()
                quiet += 1
                assert quiet < settle + 10 * MAXP + 100, "receiver still busy"
        counters.update(errors=ctx.get(dut.errors), dropped=ctx.get(dut.dropped))
        state["done"] = True

    budget = sum(sum(x if isinstance(x, int) else len(x) * (max_gap + 1)
                     for x in (e if isinstance(e, tuple) else (e,))) for e in exchanges)
    budget *= 40 if top is not None else 1
    simulate(top if top is not None else dut, sender, consumer,
             cycles=budget + len(exchanges) * (settle + 10 * MAXP + 100),
             background=[stream_rules([dut.frame, dut.error], violations)])
    assert violations == []
    return outcomes, counters


def frame_outcome(cmd, payload):
    return [("frame", cmd, bytes(payload))]


def error_outcome(code):
    return [("error", code)]


# --- CRC16 -----------------------------------------------------------------------------

def test_crc16_component_matches_protocol():
    dut = CRC16()
    rng = random.Random(0)
    data = b"123456789" + rng.randbytes(40)

    async def tb(ctx):
        assert ctx.get(dut.crc) == 0xFFFF
        ctx.set(dut.en, 1)
        for n, byte in enumerate(data):
            ctx.set(dut.data, byte)
            await ctx.tick()
            assert ctx.get(dut.crc) == p.crc16(data[:n + 1])
            if n == 8:
                assert ctx.get(dut.crc) == 0x29B1
        ctx.set(dut.en, 0)
        await ctx.tick().repeat(2)  # holds without en
        assert ctx.get(dut.crc) == p.crc16(data)
        ctx.set(dut.clear, 1)
        await ctx.tick()
        assert ctx.get(dut.crc) == 0xFFFF
        ctx.set(dut.en, 1)  # clear and en: a new CRC starting with this byte
        ctx.set(dut.data, 0x31)
        await ctx.tick()
        assert ctx.get(dut.crc) == p.crc16(b"1")

    simulate(dut, tb, cycles=100)


# --- FrameReceiver ---------------------------------------------------------------------

def test_receiver_accepts_good_frames():
    rng = random.Random(1)
    frames = random_frames(rng, 30, MAXP)
    outcomes, counters = run_exchanges([p.encode_frame(c, d) for c, d in frames], seed=1)
    assert outcomes == [frame_outcome(c, d) for c, d in frames]
    assert counters == {"errors": 0, "dropped": 0}


def test_receiver_ignores_garbage_between_frames():
    frame = p.encode_frame(p.CMD_RUN, b"\x01\x02")
    outcomes, counters = run_exchanges([b"\x00\x11\xff" + frame, b"\x5a\x00", frame], seed=2)
    assert outcomes == [frame_outcome(p.CMD_RUN, b"\x01\x02"), [],
                        frame_outcome(p.CMD_RUN, b"\x01\x02")]
    assert counters["errors"] == 0


def expected_for_flip(bad, true_len):
    """What the receiver must say about ``bad``: the frame of ``true_len`` payload bytes
    with one bit flipped, and no 0xA5 but its sync byte."""
    if bad[0] != p.SYNC:
        return []  # never synchronised: the bytes are ignored
    claimed = bad[2] | bad[3] << 8
    if claimed > MAXP:
        return error_outcome(BAD_LENGTH)
    if claimed > true_len:
        return error_outcome(TRUNCATED)  # waits for bytes that never come
    return error_outcome(BAD_CRC)  # a shorter len: the CRC is read from the wrong bytes


def test_receiver_rejects_every_single_bit_flip():
    payload = bytes([0x10, 0x20, 0x30])
    frame = p.encode_frame(p.CMD_SET_MEASUREMENT, payload)
    assert frame[1:].count(p.SYNC) == 0  # flips cannot create a false sync elsewhere
    flips = []
    for pos in range(len(frame)):
        for bit in range(8):
            bad = bytearray(frame)
            bad[pos] ^= 1 << bit
            flips.append(bytes(bad))
    expected = [expected_for_flip(bad, len(payload)) for bad in flips]
    codes = {o[0][1] for o in expected if o}
    assert codes == {BAD_CRC, BAD_LENGTH, TRUNCATED}  # the short frame covers all three
    outcomes, counters = run_exchanges(flips + [frame], seed=3, max_gap=2, max_stall=3)
    for bad, got, want in zip(flips, outcomes, expected):
        assert got == want, f"frame {bad.hex()}"
    assert outcomes[-1] == frame_outcome(p.CMD_SET_MEASUREMENT, payload)
    assert counters["errors"] == sum(len(o) for o in expected)


def test_receiver_wrong_length_and_truncation():
    payload = b"\x01\x02\x03\x04\x05"
    frame = p.encode_frame(p.CMD_LOAD_PARTICLES, payload)
    longer, shorter = bytearray(frame), bytearray(frame)
    longer[2] += 1
    shorter[2] -= 1
    cuts = [frame[:k] for k in range(1, len(frame))]
    exchanges = [bytes(longer), bytes(shorter), frame] + cuts + [frame]
    expected = [error_outcome(TRUNCATED), error_outcome(BAD_CRC),
                frame_outcome(p.CMD_LOAD_PARTICLES, payload)] \
        + [error_outcome(TRUNCATED)] * len(cuts) \
        + [frame_outcome(p.CMD_LOAD_PARTICLES, payload)]
    outcomes, counters = run_exchanges(exchanges, seed=4)
    assert outcomes == expected
    assert counters["errors"] == 2 + len(cuts)


def test_receiver_too_long_then_skips_until_idle():
    good = p.encode_frame(p.CMD_STATUS, b"\x07")
    big = p.encode_frame(p.CMD_LOAD_PARTICLES, bytes(MAXP + 1))
    header_only = bytes([p.SYNC, 0x02, 0xFF, 0xFF])
    exchanges = [
        big,                # BAD_LENGTH as soon as len is read
        good,               # accepted once the line has been idle
        big + good,         # a frame right behind the bad one is skipped with it
        header_only,        # len 0xFFFF, nothing after it: no TRUNCATED on top
        good,
        p.encode_frame(p.CMD_LOAD_PARTICLES, bytes(MAXP)),  # exactly the maximum is fine
    ]
    outcomes, counters = run_exchanges(exchanges, seed=5)
    assert outcomes == [error_outcome(BAD_LENGTH), frame_outcome(p.CMD_STATUS, b"\x07"),
                        error_outcome(BAD_LENGTH), error_outcome(BAD_LENGTH),
                        frame_outcome(p.CMD_STATUS, b"\x07"),
                        frame_outcome(p.CMD_LOAD_PARTICLES, bytes(MAXP))]
    assert counters["errors"] == 3


def test_receiver_timeout_is_exact():
    """``timeout - 1`` idle cycles between two bytes are fine, ``timeout`` are not; the
    same bound ends the skipping after ``BAD_LENGTH``."""
    payload = b"abcd"
    frame = p.encode_frame(p.CMD_RUN, payload)
    assert frame[3:].count(p.SYNC) == 0
    big = p.encode_frame(p.CMD_LOAD_PARTICLES, bytes(MAXP + 1))
    ok = frame_outcome(p.CMD_RUN, payload)
    exchanges = [(frame[:3], TIMEOUT - 1, frame[3:]), (frame[:3], TIMEOUT, frame[3:]),
                 (frame[:1], TIMEOUT - 1, frame[1:]), (frame[:1], TIMEOUT),
                 (big, TIMEOUT - 1, frame), (big, TIMEOUT, frame)]
    expected = [ok, error_outcome(TRUNCATED), ok, error_outcome(TRUNCATED),
                error_outcome(BAD_LENGTH), error_outcome(BAD_LENGTH) + ok]
    outcomes, counters = run_exchanges(exchanges, seed=10, max_gap=0)
    assert outcomes == expected
    dut = FrameReceiver(MAXP, 1)  # timeout 1: bytes must come back to back
    outcomes, _ = run_exchanges([frame, (frame[:5], 1, frame[5:])], seed=11, dut=dut,
                                max_gap=0)
    assert outcomes == [ok, error_outcome(TRUNCATED)]


def test_receiver_good_frame_right_after_bad_crc():
    rng = random.Random(6)
    frames = random_frames(rng, 8, MAXP)
    exchanges, expected = [], []
    for cmd, data in frames:
        bad = bytearray(p.encode_frame(cmd, data))
        bad[rng.choice([1, *range(4, len(bad))])] ^= 1 << rng.randrange(8)  # not sync, len
        exchanges.append(bytes(bad) + p.encode_frame(cmd ^ 0x40, data))   # no gap
        expected.append(error_outcome(BAD_CRC) + frame_outcome(cmd ^ 0x40, data))
    outcomes, counters = run_exchanges(exchanges, seed=6)
    assert outcomes == expected
    assert counters == {"errors": len(frames), "dropped": 0}


def test_receiver_drops_bytes_while_a_frame_is_pending():
    dut = FrameReceiver(MAXP, TIMEOUT)
    first, second, third = (p.encode_frame(2, b"first"), p.encode_frame(3, b"second!"),
                            p.encode_frame(4, b"\xa5"))

    async def read_payload(ctx, n):
        data = bytearray()
        for addr in range(n):
            ctx.set(dut.rd_addr, addr)
            await ctx.tick()
            data.append(ctx.get(dut.rd_data))
        return bytes(data)

    async def tb(ctx):
        for byte in first:
            await stream_put(ctx, dut.i, byte)
        await ctx.tick()
        assert ctx.get(dut.frame.valid)
        for byte in second:  # the host did not wait: all dropped
            assert ctx.get(dut.i.ready)
            await stream_put(ctx, dut.i, byte)
        await ctx.tick().repeat(TIMEOUT + 2)
        assert ctx.get(dut.dropped) == len(second) and ctx.get(dut.errors) == 0
        assert not ctx.get(dut.error.valid)
        assert (ctx.get(dut.frame.payload.cmd), ctx.get(dut.frame.payload.len)) == (2, 5)
        assert await read_payload(ctx, 5) == b"first"
        header = await stream_get(ctx, dut.frame)
        assert (header.cmd, header.len) == (2, 5)
        assert not ctx.get(dut.frame.valid)
        for byte in third:  # hunting again right after the acceptance
            await stream_put(ctx, dut.i, byte)
        await ctx.tick()
        assert ctx.get(dut.frame.valid)
        assert (ctx.get(dut.frame.payload.cmd), ctx.get(dut.frame.payload.len)) == (4, 1)
        assert await read_payload(ctx, 1) == b"\xa5"
        assert ctx.get(dut.dropped) == len(second)

    simulate(dut, tb, cycles=200)


def test_receiver_error_stream_holds_first_fault_and_counters_saturate():
    dut = FrameReceiver(MAXP, TIMEOUT, counter_width=2)
    bad_crc = bytearray(p.encode_frame(1, b"x"))
    bad_crc[4] ^= 1
    big = p.encode_frame(1, bytes(MAXP + 1))

    async def tb(ctx):
        for n, data in enumerate([bytes(bad_crc), big, bytes(bad_crc), bytes(bad_crc)]):
            for byte in data:
                await stream_put(ctx, dut.i, byte)
            await ctx.tick().repeat(TIMEOUT + 2)
            assert ctx.get(dut.errors) == min(n + 1, 3)  # saturates at 2**2 - 1
            # nobody takes the error: the first one is held, the later ones only counted
            assert ctx.get(dut.error.valid) and ctx.get(dut.error.payload) == BAD_CRC
        assert await stream_get(ctx, dut.error) == BAD_CRC
        await ctx.tick().repeat(3)
        assert not ctx.get(dut.error.valid) and not ctx.get(dut.frame.valid)

    simulate(dut, tb, cycles=400)


def test_end_to_end_through_uart():
    divisor = 4
    m = Module()
    m.submodules.tx = tx = UARTTx(divisor)
    m.submodules.rx = rx = UARTRx(divisor)
    # a byte takes 10 * divisor cycles on the line: the timeout must cover gaps on top
    m.submodules.fr = fr = FrameReceiver(MAXP, 30 * divisor)
    m.d.comb += rx.rx.eq(tx.tx)
    wiring.connect(m, rx.o, fr.i)
    rng = random.Random(7)
    payload = rng.randbytes(8)
    good = p.encode_frame(p.CMD_SET_MEASUREMENT, payload)
    bad = bytearray(good)
    bad[6] ^= 0x04
    outcomes, counters = run_exchanges([good, bytes(bad), good], seed=7, dut=fr, top=m,
                                       source=tx.i, settle=fr.timeout + 25 * divisor)
    assert outcomes == [frame_outcome(p.CMD_SET_MEASUREMENT, payload),
                        error_outcome(BAD_CRC),
                        frame_outcome(p.CMD_SET_MEASUREMENT, payload)]
    assert counters == {"errors": 1, "dropped": 0}


# --- FrameTransmitter ------------------------------------------------------------------

def run_transmitter(dut, frames, *, seed, gap=0.3, stall=0.3, n_out=None):
    rng = random.Random(seed)
    out, violations = [], []
    n_out = sum(len(d) + p.OVERHEAD for _, d in frames) if n_out is None else n_out

    def pause():
        return rng.randrange(1, 5) if rng.random() < gap else 0

    async def headers(ctx):
        for cmd, data in frames:
            if n := pause():
                await ctx.tick().repeat(n)
            await stream_put(ctx, dut.header, {"cmd": cmd, "len": len(data)})

    async def payload(ctx):
        for byte in b"".join(d for _, d in frames):
            if n := pause():
                await ctx.tick().repeat(n)
            await stream_put(ctx, dut.payload, byte)

    async def consumer(ctx):
        for _ in range(n_out):
            if rng.random() < stall:
                await ctx.tick().repeat(rng.randrange(1, 5))
            out.append(await stream_get(ctx, dut.o))

    async def transfers(ctx):
        cycle = 0
        async for _, _, valid, ready in ctx.tick().sample(dut.o.valid, dut.o.ready):
            if valid and ready:
                cycles.append(cycle)
            cycle += 1

    cycles = []
    simulate(dut, headers, payload, consumer, cycles=8 * n_out + 100,
             background=[stream_rules([dut.o], violations), transfers])
    assert violations == []
    return bytes(out), cycles


def test_transmitter_output_decodes_to_input():
    rng = random.Random(8)
    frames = random_frames(rng, 25, MAXP)
    dut = FrameTransmitter(MAXP)
    out, _ = run_transmitter(dut, frames, seed=8)
    assert out == b"".join(p.encode_frame(c, d) for c, d in frames)
    assert p.FrameDecoder(MAXP).feed(out) == frames


def test_transmitter_back_to_back_rate_and_idle():
    """Without gaps or stalls: a byte every cycle, one idle cycle between frames."""
    frames = [(1, b""), (0xA5, b"\xa5\x00\xff"), (0x86, bytes(range(MAXP)))]
    out, cycles = run_transmitter(FrameTransmitter(MAXP), frames, seed=9, gap=0, stall=0)
    assert p.FrameDecoder().feed(out) == frames
    expected, start = [], 1  # the first header is taken in cycle 0
    for _, data in frames:
        expected += range(start, start + len(data) + p.OVERHEAD)
        start += len(data) + p.OVERHEAD + 1
    assert cycles == expected


def test_transmitter_clamps_len_to_max_payload():
    dut = FrameTransmitter(4)
    out = []

    async def tb(ctx):
        ctx.set(dut.o.ready, 1)
        ctx.set(dut.payload.valid, 1)
        ctx.set(dut.payload.payload, 0x33)
        await stream_put(ctx, dut.header, {"cmd": 7, "len": 6})
        for _ in range(20):
            if ctx.get(dut.o.valid):
                out.append(ctx.get(dut.o.payload))
            await ctx.tick()
        assert ctx.get(dut.header.ready) and ctx.get(dut.payload.valid)

    simulate(dut, tb, cycles=40)
    assert bytes(out) == p.encode_frame(7, b"\x33" * 4)


# --- signatures and parameters ---------------------------------------------------------

def test_signatures_and_conversion():
    fr = FrameReceiver(16, 100)
    assert fr.signature.members == wiring.SignatureMembers({
        "i": In(stream.Signature(8)),
        "frame": Out(stream.Signature(FRAME_HEADER)),
        "rd_addr": In(range(16)),
        "rd_data": Out(8),
        "error": Out(stream.Signature(8)),
        "errors": Out(16),
        "dropped": Out(16),
    })
    assert len(fr.rd_addr) == 4 and len(fr.frame.payload.len) == 16
    ft = FrameTransmitter(16)
    assert set(ft.signature.members) == {"header", "payload", "o"}
    assert ft.signature.members["header"] == In(stream.Signature(FRAME_HEADER))
    assert ft.signature.members["o"] == Out(stream.Signature(8))
    crc = CRC16()
    assert crc.signature.members["crc"] == Out(16, init=0xFFFF)
    for dut in (fr, ft, crc, FrameReceiver(1, 1), FrameTransmitter(0), FrameTransmitter()):
        assert "module" in rtlil.convert(dut)


@pytest.mark.parametrize("call,exc,match", [
    (lambda: FrameReceiver(0, 10), ValueError, "max_payload"),
    (lambda: FrameReceiver(65536, 10), ValueError, "max_payload"),
    (lambda: FrameReceiver(16.0, 10), TypeError, "max_payload"),
    (lambda: FrameReceiver(16, 0), ValueError, "timeout"),
    (lambda: FrameReceiver(16, True), TypeError, "timeout"),
    (lambda: FrameReceiver(16, 10, counter_width=0), ValueError, "counter_width"),
    (lambda: FrameTransmitter(-1), ValueError, "max_payload"),
    (lambda: FrameTransmitter(70000), ValueError, "max_payload"),
    (lambda: FrameTransmitter("16"), TypeError, "max_payload"),
])
def test_parameter_errors(call, exc, match):
    with pytest.raises(exc, match=match):
        call()
