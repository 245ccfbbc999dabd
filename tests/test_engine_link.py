# amaranth: UnusedElaboratable=no
# (as in test_top.py: an engine whose Verilator library is cached is never elaborated)
"""The host link end to end through ``sim.transport.SimTransport``'s Verilator backend.

* The board's engine (``digits=1, deep=True``, its 8,192 particles, the board's maximum
  payload) loaded over the link by ``quadpf.driver.Driver``: every result equals the
  bit-accurate model's, the summaries NumPy's; frames with flipped bits, wrong lengths
  and truncated ones are rejected and leave the store as it was.
* The inter-byte timeout: a pause of ``timeout - 1`` idle cycles inside a frame is
  fine, one of ``timeout`` truncates it.
* The same scripted exchange, corrupted frames included, through Amaranth's simulator
  and Verilator: the same bytes at the same cycle counts.
* A seeded fuzz of the link (3,060 frames): bit flips and bursts anywhere in valid
  frames, garbage full of sync bytes, garbage glued around valid frames, corrupted
  frames while a run is busy, length fields too large and too small (with a correct
  CRC), unknown commands, truncations, pauses beyond and below the timeout.  A Python
  model of the receiver (``receiver_events``) predicts its faults; a corrupted stream
  holds no valid frame at any offset (checked when drawn), so it must never be
  executed: only error frames come back, the engine rejects nothing, and a shadow of
  the store, the measurement and the evaluation count is compared after every case
  (STATUS) and, through full runs against the model, after every 60.

The Verilator builds (two engines, about 40 s each; a change to ``hdl`` or to the
lane's graph rebuilds) are cached under ``~/.cache/quadpf/verilator``; the tests
that need one are marked slow.
"""
from collections import Counter
from dataclasses import dataclass, field

import numpy as np
import pytest
from common import MODEL, NOISE, P_LAYOUT, assert_results_equal, batch, numpy_summary

from hdl.top import BOARD_LANE, DEFAULT_CAPACITY, DEFAULT_MAX_PAYLOAD, ParticleEngine
from hdl.wire import (
    OVERHEAD,
    SYNC,
    CountLayout,
    LoadHeaderLayout,
    ReadArgsLayout,
    RunArgsLayout,
    pack_record,
    pack_records,
    record_bytes,
    result_layout,
)
from quadpf import protocol as p
from quadpf.driver import Driver, Status, Summary
from sim.transport import SimTransport

TIMEOUT = 64
FAULTS = (p.STATUS_BAD_CRC, p.STATUS_BAD_LENGTH, p.STATUS_TRUNCATED)
R_LAYOUT = result_layout(MODEL.graph)
PB = record_bytes(P_LAYOUT)
SMALL_CAPACITY, SMALL_MAXP = 256, 256


def board_like_engine(capacity, max_payload, freeze_idle):
    """The board's datapath configuration (``hdl.top.BOARD_LANE``) with a short
    inter-byte timeout."""
    return ParticleEngine(MODEL.graph, 1, capacity, max_payload, TIMEOUT, freeze_idle=freeze_idle, **BOARD_LANE)


def small_engine():
    """The engine of the comparison and the fuzz (one Verilator build for both)."""
    return board_like_engine(SMALL_CAPACITY, SMALL_MAXP, freeze_idle=True)


# -- frames -------------------------------------------------------------------------------------
def rows(regs, idx):
    return {k: np.asarray(v)[idx] for k, v in regs.items()}


def load_payload(start, regs):
    n = len(regs["kind"])
    return pack_record(LoadHeaderLayout, {"start": start}) + pack_records(P_LAYOUT, regs, n)


def run_payload(count):
    return pack_record(RunArgsLayout, {"count": count})


def read_payload(start, count):
    return pack_record(ReadArgsLayout, {"start": start, "count": count})


def meas_payload(drv, mregs):
    return pack_records(drv.m_layout, {k: int(mregs[k]) for k in drv.m_layout.members}, 1)


def results_bytes(res, start, count):
    ll, r, flags = (np.asarray(x)[start:start + count] for x in res)
    return pack_records(R_LAYOUT, {"ll": ll, "r": r, "flags": flags.astype(np.int64)}, count)


def frame_at(data, i, max_payload):
    """Whether a frame the receiver takes (sync, len <= max_payload, the CRC) starts at
    ``data[i]`` and ends within ``data``."""
    if data[i] != SYNC or len(data) - i < OVERHEAD:
        return False
    length = int.from_bytes(data[i + 2:i + 4], "little")
    end = i + length + OVERHEAD
    if length > max_payload or end > len(data):
        return False
    return p.crc16(bytes(data[i + 1:end - 2])) == int.from_bytes(data[end - 2:end], "little")


def valid_alignments(data, max_payload):
    """The offsets at which a valid frame starts, whatever the receiver's state there: a
    corrupted stream must have none (a CRC collision), or it would be a request."""
    return [i for i in range(len(data)) if frame_at(data, i, max_payload)]


def receiver_events(data, max_payload):
    """The receiver (``hdl.framing.FrameReceiver``) on ``data`` sent back to back from
    its hunting state, the line idle for longer than the timeout afterwards: its faults
    ``(offset, status)`` in order, up to and with ``(offset, None)`` for the first frame
    it takes (what follows a taken frame depends on how long the engine holds it)."""
    events, i, n = [], 0, len(data)
    while i < n:
        if data[i] != SYNC:
            i += 1
            continue
        if n - i < 4:
            events.append((i, p.STATUS_TRUNCATED))
            break
        length = int.from_bytes(data[i + 2:i + 4], "little")
        if length > max_payload:
            events.append((i, p.STATUS_BAD_LENGTH))  # the rest is skipped until the line idles
            break
        end = i + length + OVERHEAD
        if end > n:
            events.append((i, p.STATUS_TRUNCATED))
            break
        if frame_at(data, i, max_payload):
            events.append((i, None))
            break
        events.append((i, p.STATUS_BAD_CRC))
        i = end
    return events


def is_subsequence(sub, seq):
    it = iter(seq)
    return all(any(x == y for y in it) for x in sub)


# -- raw exchanges ----------------------------------------------------------------------------
def exchange_raw(t, segments, gap=0):
    """Send ``segments`` (each one write, its bytes back to back; between two of them the
    line idles ``gap + t.turnaround`` cycles, ``gap`` an int or one per pause), settle as
    the driver does after a rejected frame, wait until the line has been quiet for longer
    than any request takes to execute, then return every response frame that came: all
    well formed, nothing left over."""
    r0 = t.received
    gaps = [gap] * len(segments) if isinstance(gap, int) else [0, *gap]
    for k, seg in enumerate(segments):
        if k:
            t.idle(gaps[k])
        t.write(seg)  # (after turnaround idle cycles)
        if k < len(segments) - 1:
            t.idle(len(seg) + t.turnaround)  # sent: the gap starts after its last byte
    t.settle()
    # a good frame is answered once it is executed: a LOAD of max_payload bytes takes
    # about as many cycles, longer than settle() waits
    quiet, seen = 2 * (t.engine.max_payload + t.engine.timeout), None
    while seen != t.received:
        seen = t.received
        t.idle(quiet)
    got = t.read(t.received - r0)
    assert len(got) == t.received - r0
    return decode_responses(got)


def decode_responses(data):
    dec = p.FrameDecoder()
    try:
        frames = dec.feed(data)
    except p.ProtocolError as e:
        raise AssertionError(f"malformed response bytes {data.hex()}: {e}") from None
    assert dec.pending == 0, f"malformed response bytes {data.hex()} ({dec.pending} left over)"
    return frames


def assert_error_frames(frames):
    for f in frames:
        assert f.cmd == p.ERROR_CMD and len(f.payload) == 1 and f.payload[0] in FAULTS, f


def expected_faults(segments, max_payload):
    """The receiver's faults for ``segments`` (each sent back to back, the line idle
    longer than the timeout after each), which must hold no valid frame at any offset."""
    faults = []
    for seg in segments:
        assert not valid_alignments(seg, max_payload), seg.hex()
        ev = receiver_events(seg, max_payload)
        assert all(code is not None for _, code in ev), (seg.hex(), ev)
        faults += [code for _, code in ev]
    return faults


def exchange_corrupted(drv, segments, gap=0, before=None):
    """Send a corrupted stream: it must be answered by error frames or nothing, the
    receiver's faults as the model says (every one counted; emitted in order, the first
    always, both of two, a fault while another still waits being dropped), nothing
    taken or rejected by the engine, and STATUS answered afterwards.  ``before``: the
    STATUS before the stream (default: asked now).  Returns (STATUS after, faults)."""
    faults = expected_faults(segments, drv.max_payload)
    before = drv.status() if before is None else before
    frames = exchange_raw(drv.transport, segments, gap)
    after = drv.wait()
    assert_error_frames(frames)
    emitted = [f.payload[0] for f in frames]
    assert is_subsequence(emitted, faults) and emitted[:1] == faults[:1], (emitted, faults)
    if len(faults) <= 2:
        assert emitted == faults, (emitted, faults)
    assert after.rx_errors - before.rx_errors == len(faults), (emitted, faults)
    assert (after.rejected, after.rx_dropped, after.stored, after.line_errors) == \
        (before.rejected, before.rx_dropped, before.stored, 0)
    assert not after.busy
    return after, len(faults)


def flip_bits(frame, bits):
    out = bytearray(frame)
    for b in bits:
        out[b // 8] ^= 1 << (b % 8)
    return bytes(out)


# -- 1. the board's engine, 8,192 particles -----------------------------------------------------
@pytest.mark.slow
def test_board_engine_8192_particles_end_to_end():
    """Load the board's 8,192 particles in 97 frames of up to 85 records, run them all,
    read every result back (33 reads): the model's numbers bit for bit, NumPy's summaries.  Then
    corrupted, truncated, over-long and wrongly sized frames are rejected as the model
    of the receiver says and change nothing: the same results again, and the good frame
    itself is taken afterwards."""
    cap = DEFAULT_CAPACITY
    assert cap == 8192
    t = SimTransport(board_like_engine(cap, DEFAULT_MAX_PAYLOAD, freeze_idle=False),
                     simulator="verilator")
    drv = Driver(t, noise=NOISE, cache=False)
    st = drv.status()
    assert (st.capacity, st.lanes, st.max_payload, st.stored, st.busy) == \
        (cap, 1, DEFAULT_MAX_PAYLOAD, 0, False)
    assert st.latency == t.engine.latency
    assert (drv.max_load, drv.max_read) == (85, 255)

    regs, mregs = batch(cap, cap)
    assert drv.load_particles(regs) == cap
    drv.set_measurement(mregs)
    st = drv.run(cap)
    assert (st.busy, st.stored, st.evaluations) == (False, cap, cap)
    want = MODEL.evaluate_regs(regs, mregs)
    got = drv.read_results(0, cap)
    assert_results_equal(got, want)
    assert len(set(want[0].tolist())) > cap // 2  # the numbers vary
    summary = drv.read_summary()
    max_ll, count, flag_count = numpy_summary(regs["kind"], want[0], want[2])
    assert (summary.run_count, summary.evaluations) == (cap, cap)
    assert np.array_equal(summary.max_ll, max_ll) and np.array_equal(summary.count, count)
    assert np.array_equal(summary.flag_count, flag_count)
    assert count[15] > 0 and count[:3].min() > 0 and count.sum() == cap

    # corrupted frames: each rejected as the receiver's model says
    other, other_m = batch(4097, drv.max_load)
    start = 1000
    good = p.encode_frame(p.CMD_LOAD_PARTICLES, load_payload(start, other))
    assert len(good) == DEFAULT_MAX_PAYLOAD + OVERHEAD  # the largest request
    n = len(good)
    meas = p.encode_frame(p.CMD_SET_MEASUREMENT, meas_payload(drv, other_m))
    run = p.encode_frame(p.CMD_RUN, run_payload(17))
    corrupted = [
        flip_bits(good, [8 * 500 + 3]),                      # one payload bit
        flip_bits(good, [8 * 40 + 1, 8 * 1200 + 7, 8 * 2000]),  # three payload bits
        flip_bits(good, [8]),                                # the cmd
        flip_bits(good, [0, 5]),                             # the sync byte
        flip_bits(good, [8 * 3 + 3]),                        # len: 2044 + 2048, too long
        flip_bits(good, [8 * 2 + 5]),                        # len: 2044 - 32, shorter
        flip_bits(good, [8 * 2]),                            # len: 2045, one too long
        flip_bits(good, [8 * (n - 1) + 4, 8 * (n - 2)]),     # the CRC
        flip_bits(good, range(8 * 700 + 3, 8 * 700 + 20)),   # a 17-bit burst
        good[:-1], good[:4], good[:1],                       # truncated
        p.encode_frame(p.CMD_LOAD_PARTICLES, load_payload(start, other) + bytes(1)),  # len 2045
        flip_bits(meas, [8 * 30 + 6]), flip_bits(run, [8 * 4]),  # count 17 -> 16
        bytes([SYNC, 0x02, 0xFF, 0xFF]) + bytes(300),          # len 65535
        bytes([SYNC]) * 40,                                    # sync bytes only
    ]
    before = drv.status()
    faults = sum(exchange_corrupted(drv, [c])[1] for c in corrupted)
    after = drv.status()
    assert faults >= len(corrupted) - 1  # (the sync byte flipped: nothing to answer)
    assert after.rx_errors - before.rx_errors == faults
    assert (after.stored, after.evaluations) == (cap, cap)
    # frames with a correct CRC and a length wrong for their command: the engine's BAD_LENGTH
    wrong = [(p.CMD_LOAD_PARTICLES, load_payload(start, other)[:4 + 3 * PB + 7]),
             (p.CMD_LOAD_PARTICLES, load_payload(start, other)[:4 + PB - 1]),
             (p.CMD_SET_MEASUREMENT, meas_payload(drv, other_m)[:-1]),
             (p.CMD_RUN, run_payload(17) + bytes(1)),
             (p.CMD_READ_RESULTS, read_payload(0, 4)[:7]),
             (p.CMD_STATUS, bytes(1))]
    before = drv.status()
    for cmd, payload in wrong:
        frames = exchange_raw(t, [p.encode_frame(cmd, payload)])
        assert [p.encode_frame(*f) for f in frames] == [p.encode_response(cmd, p.STATUS_BAD_LENGTH)]
    after = drv.status()
    assert after.rejected - before.rejected == len(wrong)
    assert (after.rx_errors, after.stored, after.evaluations) == \
        (before.rx_errors, cap, cap)

    # the store and the measurement are as they were
    st = drv.run(cap)
    assert st.evaluations == 2 * cap
    assert_results_equal(drv.read_results(0, cap), want)
    summary = drv.read_summary()
    assert np.array_equal(summary.max_ll, max_ll) and np.array_equal(summary.count, count)
    # the good frame is taken
    frames = exchange_raw(t, [good])
    assert [p.encode_frame(*f) for f in frames] == \
        [p.encode_response(p.CMD_LOAD_PARTICLES, p.STATUS_OK, pack_record(CountLayout, {"stored": cap}))]
    new = {k: np.r_[regs[k][:start], other[k], regs[k][start + len(other[k]):]] for k in regs}
    drv.run(cap)
    assert_results_equal(drv.read_results(0, cap), MODEL.evaluate_regs(new, mregs))
    t.close()


@pytest.mark.slow
def test_inter_byte_timeout_boundary():
    """A pause of ``timeout - 1`` idle cycles inside a frame is fine, one of ``timeout``
    truncates it (``hdl.framing.FrameReceiver``'s contract), wherever the frame is cut;
    the rest of a truncated frame is garbage to the receiver."""
    t = SimTransport(small_engine(), simulator="verilator")
    drv = Driver(t, noise=NOISE, cache=False)
    regs, _ = batch(21, 2)
    frame = p.encode_frame(p.CMD_LOAD_PARTICLES, load_payload(0, regs))
    ok = p.encode_response(p.CMD_LOAD_PARTICLES, p.STATUS_OK, pack_record(CountLayout, {"stored": 2}))
    pause = TIMEOUT - 1 - t.turnaround  # idle cycles: pause + turnaround
    for cut in (1, 2, 3, 4, 5, 50, len(frame) - 2, len(frame) - 1):
        segs = [frame[:cut], frame[cut:]]
        assert [p.encode_frame(*f) for f in exchange_raw(t, segs, pause)] == [ok], cut
        before = drv.status()
        after, faults = exchange_corrupted(drv, segs, pause + 1, before)
        assert faults >= 1 and after.stored == 2
    st = drv.status()
    assert (st.rejected, st.rx_dropped, st.evaluations) == (0, 0, 0)
    t.close()


# -- 2. Amaranth and Verilator: the same bytes at the same cycles ----------------------------------
class Recorder:
    """A transport that logs every write, read and settle with the cycle count."""

    def __init__(self, transport):
        self.t, self.log = transport, []

    def write(self, data):
        self.log.append(("write", bytes(data), self.t.cycles))
        self.t.write(data)

    def read(self, n):
        data = self.t.read(n)
        self.log.append(("read", data, self.t.cycles))
        return data

    def idle(self, cycles):
        self.t.idle(cycles)
        self.log.append(("idle", cycles, self.t.cycles))

    def settle(self):
        self.t.settle()
        self.log.append(("settle", None, self.t.cycles))

    def discard_input(self):
        self.t.discard_input()

    def __getattr__(self, name):
        return getattr(self.t, name)


def scripted_exchange(simulator):
    """A short session on the small engine: load, measure, run, read, corrupted and
    malformed frames (one while the run is busy), then a second run; the log."""
    t = Recorder(SimTransport(small_engine(), simulator=simulator, idle_cycles=600))
    drv = Driver(t, noise=NOISE, cache=False)
    regs, mregs = batch(7, 12)
    drv.load_particles(regs)
    drv.set_measurement(mregs)
    drv.run(12)
    res = drv.read_results(0, 12)
    drv.read_summary()
    other, other_m = batch(8, 2)
    good = p.encode_frame(p.CMD_LOAD_PARTICLES, load_payload(3, other))
    corrupted = [
        [flip_bits(good, [8 * 20 + 1, 8 * 21 + 6])],                 # bad CRC
        [good[:30]],                                                  # truncated
        [bytes([SYNC, 0x02, 0x01, 0x01]) + bytes(20)],                # len 257: too long
        [bytes([0x13, SYNC, 0x05, 0x02, 0x00, 1, 2, 3, 4, SYNC, SYNC])],  # garbage
        [good[:25], good[25:]],                                       # a gap: truncated
    ]
    faults = sum(exchange_corrupted(drv, segs, gap=TIMEOUT + 5)[1] for segs in corrupted)
    frames = exchange_raw(t, [p.encode_frame(p.CMD_RUN, run_payload(12) + b"\x00")])
    assert frames == [p.Frame(0x84, bytes([p.STATUS_BAD_LENGTH]))]
    before = drv.status()
    drv.run(12, wait=False)  # a corrupted frame while the run is busy
    faults += exchange_corrupted(drv, [flip_bits(good, [8 * 40 + 2])], before=before)[1]
    drv.load_particles(other, 12)
    drv.set_measurement(other_m)
    drv.run(14)
    res2 = drv.read_results(0, 14)
    st = drv.status()
    t.close()
    regs2 = {k: np.r_[regs[k], other[k]] for k in regs}
    return t.log, t.cycles, st, faults, [(res, regs, mregs), (res2, regs2, other_m)]


@pytest.mark.slow
def test_amaranth_and_verilator_give_the_same_bytes_and_cycles():
    """Every byte written and read, at the same cycle counts, and the same STATUS at
    the end; the results are the model's in both."""
    log_a, cycles_a, st_a, faults_a, runs_a = scripted_exchange("amaranth")
    log_v, cycles_v, st_v, faults_v, runs_v = scripted_exchange("verilator")
    for res, regs, mregs in runs_a + runs_v:
        assert_results_equal(res, MODEL.evaluate_regs(regs, mregs))
    for k, (a, v) in enumerate(zip(log_a, log_v)):
        assert a == v, f"step {k}: amaranth {a} != verilator {v}"
    assert len(log_a) == len(log_v) > 100
    assert cycles_a == cycles_v
    assert st_a == st_v
    assert (st_a.evaluations, st_a.stored, st_a.rx_errors, st_a.rejected, st_a.rx_dropped) == \
        (38, 14, faults_a, 1, 0)
    assert faults_a == faults_v >= 6


# -- 3. the fuzz ----------------------------------------------------------------------------------
@dataclass
class Shadow:
    """What the engine must hold: the store (rows below ``stored``), the measurement,
    the evaluations, the last run's count, results and kinds."""
    regs: dict
    meas: dict
    stored: int = 0
    evaluations: int = 0
    last_count: int = 0
    last: tuple = ()
    last_kind: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))

    def load(self, start, recs):
        k = len(recs["kind"])
        for name in self.regs:
            self.regs[name][start:start + k] = recs[name]
        self.stored = max(self.stored, start + k)

    def run(self, count):
        sub = {k: v[:count] for k, v in self.regs.items()}
        self.last = MODEL.evaluate_regs(sub, self.meas)
        self.last_kind = sub["kind"].copy()
        self.last_count = count
        self.evaluations += count


@dataclass
class Request:
    cmd: int
    payload: bytes
    apply: object = None  # shadow -> the expected response (bytes, or a check)

    @property
    def frame(self):
        return p.encode_frame(self.cmd, self.payload)


REQUESTS = [p.CMD_STATUS, p.CMD_LOAD_PARTICLES, p.CMD_SET_MEASUREMENT, p.CMD_RUN,
            p.CMD_READ_RESULTS, p.CMD_READ_SUMMARY]
REQUEST_WEIGHTS = [0.1, 0.45, 0.15, 0.1, 0.1, 0.1]


class Fuzz:
    """The seeded fuzz: ``run`` plays every category's cases in a shuffled order and
    checks each (see the module docstring); ``tally`` and ``sub`` count them."""
    CATEGORIES = {  # category: cases
        "flip": 660, "burst": 420, "garbage": 400, "glued": 300, "busy": 300,
        "too_long": 200, "wrong_length": 300, "truncated": 180, "gap": 120, "unknown_cmd": 60,
        "slow_frame": 120,
    }
    CORRUPTIONS = ("flip", "burst", "garbage", "truncated", "too_long", "gap")
    REGIONS = ("sync", "cmd", "len", "payload", "crc", "any")

    def __init__(self, drv, seed):
        self.drv, self.t = drv, drv.transport
        self.rng = np.random.default_rng(seed)
        self.cap, self.mp = drv.capacity, drv.max_payload
        self.pool, m0 = batch(seed, 600)            # records to load
        self.meas_pool = [m0] + [batch(seed + k, 1)[1] for k in (1, 2, 3)]
        self.shadow = Shadow({k: np.zeros(self.cap, np.int64) for k in self.pool}, m0)
        self.tally, self.sub, self.redraws, self.frames = Counter(), Counter(), 0, 0

    # -- requests --------------------------------------------------------------------------
    def records(self, k):
        return rows(self.pool, self.rng.integers(0, len(self.pool["kind"]), k))

    def request(self, cmd=None, glue=False):
        """A valid request (corrupted ones would change the state if executed: other
        records, another measurement); ``apply`` its effect on the shadow for a glued
        one (executed), which returns the expected response payload or a check of it."""
        rng, sh = self.rng, self.shadow
        if cmd is None:
            cmd = int(rng.choice(REQUESTS, p=REQUEST_WEIGHTS))
        if cmd == p.CMD_LOAD_PARTICLES:
            k = int(rng.integers(1, self.drv.max_load + 1))
            hi = min(sh.stored, self.cap - k) if glue else self.cap - k  # glued: no holes
            start = int(rng.integers(0, hi + 1))
            recs = self.records(k)

            def apply(sh):
                sh.load(start, recs)
                return bytes([p.STATUS_OK]) + pack_record(CountLayout, {"stored": sh.stored})
            return Request(cmd, load_payload(start, recs), apply)
        if cmd == p.CMD_SET_MEASUREMENT:
            choices = [m for m in self.meas_pool if glue or m is not sh.meas]
            m = choices[int(rng.integers(0, len(choices)))]

            def apply(sh):
                sh.meas = m
                return bytes([p.STATUS_OK])
            return Request(cmd, meas_payload(self.drv, m), apply)
        if cmd == p.CMD_RUN:
            count = int(rng.integers(1, sh.stored + 1))

            def apply(sh):
                sh.run(count)
                return bytes([p.STATUS_OK])
            return Request(cmd, run_payload(count), apply)
        if cmd == p.CMD_READ_RESULTS:
            count = int(rng.integers(1, min(self.drv.max_read, sh.last_count) + 1))
            start = int(rng.integers(0, sh.last_count - count + 1))
            return Request(cmd, read_payload(start, count),
                           lambda sh: bytes([p.STATUS_OK]) + results_bytes(sh.last, start, count))
        if cmd == p.CMD_READ_SUMMARY:
            def summary_check(sh):
                def ok(payload):
                    s = Summary.parse(payload[1:])
                    max_ll, count, fcnt = numpy_summary(sh.last_kind, sh.last[0], sh.last[2])
                    return (payload[0] == p.STATUS_OK and s.run_count == sh.last_count
                            and s.evaluations == sh.evaluations
                            and np.array_equal(s.max_ll, max_ll) and np.array_equal(s.count, count)
                            and np.array_equal(s.flag_count, fcnt))
                return ok
            return Request(cmd, b"", summary_check)

        def status_check(sh):
            def ok(payload):
                st = Status.parse(payload[1:])
                return payload[0] == p.STATUS_OK and (st.stored, st.evaluations) == \
                    (sh.stored, sh.evaluations)
            return ok
        return Request(p.CMD_STATUS, b"", status_check)

    def garbage_bytes(self, n, sync_share):
        """n random bytes, about ``sync_share`` of them 0xA5 (none at 0)."""
        rng = self.rng
        g = rng.integers(0, 256, n, dtype=np.uint8)
        if sync_share:
            g[rng.random(n) < sync_share] = SYNC
        else:
            g[g == SYNC] = 0x5A
        return g.tobytes()

    # -- corruptions: each returns (segments, sub-category) ---------------------------------
    def flip(self):
        """2..8 distinct bits flipped within one region of a valid frame."""
        rng = self.rng
        region = self.REGIONS[int(rng.integers(0, len(self.REGIONS)))]
        cmd = p.CMD_LOAD_PARTICLES if region == "payload" and rng.random() < 0.6 else None
        while True:
            frame = self.request(cmd).frame
            n = len(frame)
            lo, hi = {"sync": (0, 1), "cmd": (1, 2), "len": (2, 4), "payload": (4, n - 2),
                      "crc": (n - 2, n), "any": (0, n)}[region]
            if hi > lo:
                break
        nbits = int(min(rng.integers(2, 9), 8 * (hi - lo)))
        bits = rng.choice(np.arange(8 * lo, 8 * hi), nbits, replace=False)
        return [flip_bits(frame, bits.tolist())], region

    def burst(self):
        """A burst: b contiguous bits (the first and the last flipped, random between), or
        k bytes overwritten by random ones, anywhere in a valid frame."""
        rng = self.rng
        frame = self.request().frame
        n = len(frame)
        if rng.random() < 0.6:
            b = int(rng.integers(2, min(33, 8 * n) + 1))
            s = int(rng.integers(0, 8 * n - b + 1))
            pattern = rng.integers(0, 2, b)
            pattern[0] = pattern[-1] = 1
            kind, out = "bits", flip_bits(frame, [s + j for j in range(b) if pattern[j]])
        else:
            k = int(rng.integers(1, min(8, n) + 1))
            s = int(rng.integers(0, n - k + 1))
            out = bytearray(frame)
            out[s:s + k] = rng.integers(0, 256, k, dtype=np.uint8).tobytes()
            kind, out, s = "bytes", bytes(out), 8 * s
            if out == frame:
                return self.burst()
        region = "sync" if s < 8 else "cmd" if s < 16 else "len" if s < 32 else \
            "crc" if s >= 8 * (n - 2) else "payload"
        return [out], f"{kind}@{region}"

    def garbage(self):
        """Random bytes with many 0xA5, or pseudo frames (a sync byte, a cmd, a length the
        receiver takes, about that many random bytes, no valid CRC) among random bytes."""
        rng = self.rng
        if rng.random() < 0.5:
            return [self.garbage_bytes(int(rng.integers(1, 301)), rng.uniform(0.05, 0.4))], "random"
        out = bytearray()
        for _ in range(int(rng.integers(1, 6))):
            out += self.garbage_bytes(int(rng.integers(0, 8)), 0.2)
            length = int(rng.integers(0, 48))
            out += bytes([SYNC, int(rng.integers(0, 256))]) + length.to_bytes(2, "little")
            out += self.garbage_bytes(length + int(rng.integers(0, 4)), 0.1)
        return [bytes(out)], "pseudo_frames"

    def truncated(self):
        frame = self.request().frame
        cut = int(self.rng.integers(1, len(frame)))
        return [frame[:cut]], ("header" if cut < 4 else "payload" if cut < len(frame) - 2
                               else "crc")

    def too_long(self):
        """A length above the maximum payload: BAD_LENGTH at once, the rest skipped."""
        rng = self.rng
        cmd = int(rng.integers(0, 256))
        u = rng.random()
        if u < 0.5:  # just above, the whole payload and a correct CRC
            length = self.mp + int(rng.integers(1, 65))
            return [p.encode_frame(cmd, self.garbage_bytes(length, 0.1))], "above_crc_ok"
        if u < 0.98:  # any length above, some bytes after the header
            length = int(rng.integers(self.mp + 1, 1 << 16))
            return [bytes([SYNC, cmd]) + length.to_bytes(2, "little")
                    + self.garbage_bytes(int(rng.integers(0, 301)), 0.1)], "header_and_some"
        # the longest frame the format has, all of it
        return [p.encode_frame(cmd, self.garbage_bytes(65535, 0.02))], "65535_crc_ok"

    def gap(self):
        """A valid frame with the line idle longer than the timeout inside it: truncated,
        then its rest is garbage."""
        frame = self.request().frame
        cut = int(self.rng.integers(1, len(frame)))
        return [frame[:cut], frame[cut:]], "timeout"

    # -- the cases ---------------------------------------------------------------------------
    def corrupted_case(self, cat, make):
        busy = cat == "busy"
        while True:
            segs, sub = make()
            if any(valid_alignments(s, self.mp) for s in segs):
                self.redraws += 1  # a CRC collision: a valid frame after all
                continue
            if not busy or sum(map(len, segs)) <= self.busy_window - 4:
                break
        self.sub[f"{cat}:{make.__name__ + ':' if busy else ''}{sub}"] += 1
        before = self.status
        if busy:  # a run of the whole store, then the corrupted frame before it ends
            self.drv.run(self.shadow.stored, wait=False)
            self.shadow.run(self.shadow.stored)
        gap = TIMEOUT + int(self.rng.integers(4, 64))
        self.status, _ = exchange_corrupted(self.drv, segs, gap, before)
        self.frames += len(segs) if cat != "gap" else 1
        self.check_status(self.status)

    def engine_reject_case(self, cat):
        """A frame with a correct CRC that the engine rejects: a length wrong for its
        command (shorter or longer, the shorter maybe followed by the rest of the real
        frame), or an unknown command."""
        rng, mp = self.rng, self.mp
        tail = b""
        if cat == "unknown_cmd":
            cmd = int(rng.choice([c for c in range(256) if c not in p.CMD_NAMES]))
            payload = self.garbage_bytes(int(rng.integers(0, 40)), 0.1)
            want = p.encode_response(cmd if cmd < 0x7F else p.ERROR_CMD, p.STATUS_UNKNOWN_CMD)
            sub = "request" if cmd < 0x7F else "above_0x7e"
        else:
            req = self.request()
            cmd = req.cmd
            need = {p.CMD_STATUS: {0}, p.CMD_READ_SUMMARY: {0}, p.CMD_RUN: {4},
                    p.CMD_READ_RESULTS: {8}, p.CMD_SET_MEASUREMENT: {self.drv.meas_bytes},
                    p.CMD_LOAD_PARTICLES: {4 + k * PB for k in range(1, self.drv.max_load + 1)}}[cmd]
            while True:
                u = rng.random()
                if u < 0.4 and len(req.payload):  # shorter: the first bytes of the payload
                    length, sub = int(rng.integers(0, len(req.payload))), "short"
                elif u < 0.7:  # longer, up to the maximum payload
                    length, sub = int(rng.integers(len(req.payload) + 1, mp + 1)), "long"
                else:  # any length the receiver takes
                    length, sub = int(rng.integers(0, mp + 1)), "any"
                if length not in need:
                    break
            payload = (req.payload + self.garbage_bytes(mp, 0.05))[:length]
            if sub == "short" and rng.random() < 0.5:  # the rest of the real frame follows
                tail, sub = req.frame[4 + length:], "short+rest"
            want = p.encode_response(cmd, p.STATUS_BAD_LENGTH)
        frame = p.encode_frame(cmd, payload)
        if valid_alignments(frame + tail, mp) != [0]:
            self.redraws += 1
            return self.engine_reject_case(cat)
        self.sub[f"{cat}:{sub}"] += 1
        before = self.status
        frames = exchange_raw(self.t, [frame + tail])
        after = self.status = self.drv.wait()
        self.frames += 1
        assert frames and p.encode_frame(*frames[0]) == want, (frame.hex(), frames)
        assert_error_frames(frames[1:])  # (the rest: garbage)
        assert after.rejected - before.rejected == 1
        if not tail:
            assert len(frames) == 1 and after.rx_errors == before.rx_errors
            assert after.rx_dropped == before.rx_dropped
        self.check_status(after)

    def glued_case(self):
        """Garbage, a valid frame, garbage: the frame is executed, once, exactly when the
        receiver's model is hunting where it starts (always when the garbage before has
        no sync byte); the garbage only causes error frames."""
        rng, mp = self.rng, self.mp
        sync_before = rng.random() < 0.4
        while True:
            req = self.request(glue=True)
            if not sync_before:
                before_g = self.garbage_bytes(int(rng.integers(1, 65)), 0)
            elif rng.random() < 0.5:  # sync bytes anywhere: mostly a length too long
                before_g = self.garbage_bytes(int(rng.integers(1, 65)), 0.15)
            else:  # pseudo frames of short lengths, then the frame (or into the frame)
                before_g = bytearray()
                for _ in range(int(rng.integers(1, 4))):
                    length = int(rng.integers(0, 16))
                    before_g += self.garbage_bytes(int(rng.integers(0, 6)), 0)
                    before_g += bytes([SYNC, int(rng.integers(0, 256))]) + length.to_bytes(2, "little")
                    before_g += self.garbage_bytes(length + int(rng.integers(0, 5)), 0)
                before_g = bytes(before_g)
            after_g = self.garbage_bytes(int(rng.integers(0, 65)), rng.uniform(0, 0.3))
            data = before_g + req.frame + after_g
            if valid_alignments(data, mp) == [len(before_g)]:
                break
            self.redraws += 1
        ev = receiver_events(data, mp)
        executed = (len(before_g), None) in ev
        assert executed or sync_before
        pre_faults = [code for _, code in ev if code is not None]
        self.sub[f"glued:{'sync_before' if sync_before else 'plain_before'}:"
                 f"{'executed' if executed else 'swallowed'}"] += 1
        if executed and pre_faults:
            self.sub["glued:executed_after_faults"] += 1
        before = self.status
        frames = exchange_raw(self.t, [data])
        self.frames += 1
        errors = [f for f in frames if f.cmd == p.ERROR_CMD]
        others = [f for f in frames if f.cmd != p.ERROR_CMD]
        assert_error_frames(errors)
        if executed:
            want = req.apply(self.shadow)
            assert len(others) == 1 and others[0].cmd == req.cmd | p.RESPONSE_FLAG, \
                (data.hex(), frames)
            if callable(want):
                assert want(others[0].payload), (req.cmd, others[0])
            else:
                assert others[0].payload == want, req.cmd
            first = [f.payload[0] for f in frames[:frames.index(others[0])]]
            assert is_subsequence(first, pre_faults) and first[:1] == pre_faults[:1]
        else:
            assert others == []
        after = self.status = self.drv.wait()
        assert after.rejected == before.rejected
        if executed:
            assert after.rx_errors - before.rx_errors >= len(pre_faults)
            assert after.rx_dropped - before.rx_dropped <= len(after_g)
        else:
            assert after.rx_errors - before.rx_errors == len(pre_faults)
            assert after.rx_dropped == before.rx_dropped
        self.check_status(after)

    def slow_frame_case(self):
        """A valid frame in 2..4 pieces with pauses shorter than the timeout (up to
        ``timeout - 1`` idle cycles): executed, the only response its own."""
        rng = self.rng
        req = self.request(glue=True)
        frame = req.frame
        cuts = sorted(rng.choice(np.arange(1, len(frame)), int(rng.integers(1, 4)), replace=False))
        segs = [frame[a:b] for a, b in zip([0, *cuts], [*cuts, len(frame)])]
        gaps = rng.integers(0, TIMEOUT - self.t.turnaround, len(segs) - 1)
        gaps[int(rng.integers(0, len(gaps)))] = TIMEOUT - 1 - self.t.turnaround  # the longest
        self.sub[f"slow_frame:{len(segs)}_pieces"] += 1
        before = self.status
        frames = exchange_raw(self.t, segs, gaps.tolist())
        self.frames += 1
        want = req.apply(self.shadow)
        assert len(frames) == 1 and frames[0].cmd == req.cmd | p.RESPONSE_FLAG, (segs, frames)
        assert want(frames[0].payload) if callable(want) else frames[0].payload == want
        after = self.status = self.drv.wait()
        assert (after.rx_errors, after.rejected, after.rx_dropped) == \
            (before.rx_errors, before.rejected, before.rx_dropped)
        self.check_status(after)

    # -- checks ------------------------------------------------------------------------------
    def check_status(self, st):
        sh = self.shadow
        assert (st.busy, st.stored, st.evaluations, st.line_errors) == \
            (False, sh.stored, sh.evaluations, 0)

    def full_check(self):
        """A run of the whole store with the measurement as it is, every result read
        back: the model's on the shadow (store and measurement), NumPy's summaries."""
        sh, drv = self.shadow, self.drv
        n = sh.stored
        st = drv.run(n)
        sh.run(n)
        self.check_status(st)
        assert_results_equal(drv.read_results(0, n), sh.last)
        s = drv.read_summary()
        max_ll, count, fcnt = numpy_summary(sh.last_kind, sh.last[0], sh.last[2])
        assert (s.run_count, s.evaluations) == (n, sh.evaluations)
        assert np.array_equal(s.max_ll, max_ll) and np.array_equal(s.count, count)
        assert np.array_equal(s.flag_count, fcnt)
        self.status = drv.status()
        self.checks += 1

    def run(self):
        drv, sh, t = self.drv, self.shadow, self.t
        self.checks = 0
        # the store: all but the last 16 rows, so a corrupted LOAD could raise `stored`
        first = rows(self.pool, np.arange(self.cap - 16))
        drv.load_particles(first)
        sh.load(0, first)
        drv.set_measurement(sh.meas)
        # a run of the store is still busy this long after its RUN response
        self.busy_window = sh.stored + t.engine.latency - 40
        drv.run(sh.stored, wait=False)
        sh.run(sh.stored)
        t.idle(self.busy_window)
        assert drv.status().busy
        self.status = drv.wait()
        self.full_check()

        plan = [c for c, n in self.CATEGORIES.items() for _ in range(n)]
        self.rng.shuffle(plan)
        for i, cat in enumerate(plan):
            self.tally[cat] += 1
            if cat in self.CORRUPTIONS:
                self.corrupted_case(cat, getattr(self, cat))
            elif cat == "busy":
                make = [self.flip, self.burst, self.garbage, self.truncated,
                        self.too_long][self.tally[cat] % 5]
                self.corrupted_case(cat, make)
            elif cat == "glued":
                self.glued_case()
            elif cat == "slow_frame":
                self.slow_frame_case()
            else:
                self.engine_reject_case(cat)
            if i % 60 == 59:
                self.full_check()
        self.full_check()
        return self.status


@pytest.mark.slow
def test_link_fuzz():
    """3,060 seeded cases, every category well represented (pytest -s prints the
    tally); after each one the link answers STATUS and nothing corrupted was executed."""
    t = SimTransport(small_engine(), simulator="verilator")
    drv = Driver(t, noise=NOISE, cache=False)
    fuzz = Fuzz(drv, seed=11)
    st = fuzz.run()
    t.close()
    print(f"\nlink fuzz: {fuzz.frames} frames in {sum(fuzz.tally.values())} cases, "
          f"{t.cycles} cycles, {fuzz.checks} full runs checked, {fuzz.redraws} draws "
          f"holding a valid frame redrawn; STATUS at the end: rx_errors {st.rx_errors}, "
          f"rejected {st.rejected}, rx_dropped {st.rx_dropped}, evaluations {st.evaluations}")
    for cat, n in sorted(fuzz.tally.items()):
        subs = ", ".join(f"{k.split(':', 1)[1]} {v}" for k, v in sorted(fuzz.sub.items())
                         if k.startswith(cat + ":"))
        print(f"  {cat:<13} {n:>4}" + (f"  ({subs})" if subs else ""))
    assert fuzz.frames >= 1000
    for cat, n in Fuzz.CATEGORIES.items():
        assert fuzz.tally[cat] == n >= 60
    for region in Fuzz.REGIONS:
        assert fuzz.sub[f"flip:{region}"] >= 30
    for sub in ("short", "short+rest", "long"):
        assert fuzz.sub[f"wrong_length:{sub}"] >= 15
    for make in ("flip", "burst", "garbage", "truncated", "too_long"):
        assert sum(v for k, v in fuzz.sub.items() if k.startswith(f"busy:{make}:")) == 60
    assert fuzz.sub["glued:sync_before:executed"] >= 30
    assert fuzz.sub["glued:sync_before:swallowed"] >= 30
    assert fuzz.sub["glued:executed_after_faults"] >= 15
