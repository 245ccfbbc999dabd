# amaranth: UnusedElaboratable=no
# (engines whose constructor rejects its parameters, and the board top, are never elaborated)
"""hdl/top.py: the particle engine over its byte streams, driven by quadpf.driver.

A small engine (64 particles, max_payload 256) is simulated with the request bytes fed
straight into its ``rx`` stream.  Its results equal the bit-accurate model's bit for
bit and its summaries NumPy's; malformed, corrupted and truncated frames, bad
arguments and commands while busy are answered with the right status and change
nothing.
"""
import json

import numpy as np
import pytest
from amaranth.lib import stream, wiring
from amaranth.lib.wiring import In, Out
from common import CONST, MODEL, NOISE, P_LAYOUT, assert_results_equal, batch, batch_and_meas, numpy_summary

from golden.fixed.host import prepare_measurement
from golden.fixed.lane import build_lane
from golden.fixed.model import FixedModel
from golden.model.likelihood import Measurement
from golden.model.prior import Noise
from hdl.board import load_board
from hdl.build import REPORT_KEYS
from hdl.lane import Lanes, meas_layout
from hdl.top import (
    DEFAULT_CAPACITY,
    DEFAULT_LANES,
    N_KINDS,
    STATUS_BYTES,
    SUMMARY_BYTES,
    BoardTop,
    ParticleEngine,
    graph_id,
    make_top,
)
from hdl.wire import pack_records
from quadpf import protocol as p
from quadpf.driver import Driver
from sim.transport import SimTransport

CAPACITY, MAXP, TIMEOUT = 64, 256, 64


def make_driver(lanes=1, freeze_idle=True, capacity=CAPACITY, max_payload=MAXP):
    engine = ParticleEngine(MODEL.graph, lanes, capacity, max_payload, TIMEOUT,
                            freeze_idle=freeze_idle)
    return Driver(SimTransport(engine), noise=NOISE)


def moved(meas, rng):
    """The measurement a little later: the tool moved by a millimetre, the force changed."""
    return Measurement(meas.R_m, meas.p_m + rng.normal(0, 0.001, 3),
                       meas.force * rng.uniform(0.8, 1.2), meas.torque)


def run_and_read(drv, n):
    drv.run(n)
    return drv.read_results(0, n)


def exchange(drv, raw, cmd=p.CMD_STATUS):
    """Send raw bytes; (response cmd, status) of the one response."""
    drv.transport.write(raw)
    frame = drv.receive(cmd)
    return frame.cmd, frame.payload[0]


@pytest.fixture(scope="module")
def board():
    """One small engine (lanes 1) shared by the protocol tests; each loads what it uses."""
    return make_driver()


# -- interface ------------------------------------------------------------------------------
def test_signature_and_parameters():
    eng = ParticleEngine(MODEL.graph, 2, 64, 256, 64)
    assert eng.signature.members["rx"] == In(stream.Signature(8))
    assert eng.signature.members["tx"] == Out(stream.Signature(8))
    assert eng.signature.members["line_errors"] == In(1)
    assert eng.signature.members["busy"] == Out(1)
    assert isinstance(eng, wiring.Component)
    assert eng.latency == Lanes(MODEL.graph, 2).latency
    assert (eng.particle_bytes, eng.result_bytes) == (24, 8)  # 191 and 58 bits
    assert eng.meas_bytes == -(-meas_layout(MODEL.graph).size // 8)
    assert eng.max_read == (256 - 1) // 8
    with pytest.raises(ValueError, match="power of two"):
        ParticleEngine(MODEL.graph, 3, 63)
    with pytest.raises(ValueError, match="multiple of lanes"):
        ParticleEngine(MODEL.graph, 2, 63)
    with pytest.raises(ValueError, match="max_payload"):
        ParticleEngine(MODEL.graph, 1, 64, max_payload=27)  # a record needs 4 + 24
    with pytest.raises(ValueError, match="max_payload"):  # the measurement must fit
        ParticleEngine(MODEL.graph, 1, 64, max_payload=eng.meas_bytes - 1)
    with pytest.raises(TypeError, match="capacity"):
        ParticleEngine(MODEL.graph, 1, 64.0)


def test_graph_id_tells_lanes_apart():
    assert graph_id(MODEL.graph) == graph_id(FixedModel(NOISE, general=False).graph)
    # the noise model is run-time data (the constants, the loadable cone table): one lane
    assert graph_id(MODEL.graph) == graph_id(FixedModel(Noise(friction=0.5), general=False).graph)
    assert graph_id(MODEL.graph) != graph_id(FixedModel(NOISE, general=True).graph)
    assert graph_id(FixedModel(NOISE).graph) != graph_id(build_lane(steps=20))


@pytest.mark.parametrize("lanes", [None, 1, 2])
def test_board_top_report_fields(lanes):
    board = load_board("ulx3s-85f")
    top = make_top(board) if lanes is None else make_top(board, lanes=lanes)
    lanes = lanes or DEFAULT_LANES
    fields = top.report_fields()
    assert not set(fields) & set(REPORT_KEYS)
    json.dumps(fields, allow_nan=False)
    assert fields["lanes"] == lanes and fields["initiation_interval"] == 1 and fields["operation_chain"] == 0
    assert fields["particle_capacity"] == DEFAULT_CAPACITY
    assert fields["latency_cycles"] == Lanes(MODEL.graph, digits=1, deep=True).latency
    assert fields["clock_hz"] == board.sync_hz
    assert fields["likelihood_evaluations_per_second"] == lanes * board.sync_hz  # II 1
    assert fields["datapath_particles_at_100hz"] == min(DEFAULT_CAPACITY, int(lanes * board.sync_hz / 100))
    # at 115,200 baud a step's frames without a particle (161 bytes) take 14 ms of the 10
    assert fields["link_particles_at_100hz"] == fields["link_particles_at_100hz_stored"] == 0
    assert top.divisor == round(board.sync_hz / 115200)
    assert top.engine.general is False
    assert (fields["general"], fields["general_evaluations_per_second"], fields["bisection_steps"]) == \
        (False, 0.0, 0)


def test_board_top_reports_its_initiation_interval():
    """A top whose lanes share multipliers (ii 2, chained) reports a beat every 2 cycles:
    half the evaluations a second, and the chained lane's latency."""
    board = load_board("ulx3s-85f")
    fields = BoardTop(board, lanes=2, chain=2, ii=2).report_fields()
    assert fields["initiation_interval"] == 2 and fields["operation_chain"] == 2
    assert fields["likelihood_evaluations_per_second"] == board.sync_hz  # 2 lanes / II 2
    assert fields["latency_cycles"] == Lanes(MODEL.graph, digits=1, deep=True, chain=2, ii=2).latency


def test_make_top_with_a_noise_model():
    """noise=: only checked (the noise model is run-time data): the same design; a noise
    model outside the formats' ranges is refused."""
    from golden.fixed.host import DatapathInputError
    from golden.scenes.demo import PRIOR
    board = load_board("ulx3s-85f")
    top = make_top(board, noise=PRIOR.noise)
    assert top.engine.graph_id == graph_id(build_lane(general=False)) == make_top(board).engine.graph_id
    with pytest.raises(DatapathInputError, match="distance = 0.05 is outside"):
        make_top(board, noise=Noise(distance=0.05))


def test_bitstream_prior_option(tmp_path, capsys, monkeypatch):
    """quadpf.bitstream --prior reads the file's noise and passes it to the factory; a
    bad prior file is a located error and nothing is built."""
    from golden.scenes.demo import PRIOR
    from hdl import build as hb
    from quadpf import bitstream
    from quadpf.io import write_prior
    path = tmp_path / "prior.json"
    write_prior(path, PRIOR)
    seen = {}
    monkeypatch.setattr(hb, "build", lambda *a, top_options=None, **k: seen.update(top_options))
    assert bitstream.main(["--board", "ulx3s-85f", "--top", "hdl.top:make_top", "--prior",
                           str(path), "--out", str(tmp_path / "out")]) == 0
    assert seen["noise"] == PRIOR.noise
    path.write_text('{"probe_length": [0.1, 0.2],')
    assert bitstream.main(["--prior", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "--prior: " in err and "prior.json:1:" in err and not (tmp_path / "out").exists()
    seen.clear()
    assert bitstream.main(["--lanes", "2", "--out", str(tmp_path / "out")]) == 0
    assert seen == {"lanes": 2}
    with pytest.raises(SystemExit):
        bitstream.main(["--lanes", "3", "--out", str(tmp_path / "out")])
    assert "--lanes must be a power of two, 1 to 16, not 3" in capsys.readouterr().err


# -- end to end ------------------------------------------------------------------------------
@pytest.mark.parametrize("lanes, freeze_idle", [(1, False), (2, True)])
def test_end_to_end_equals_model(lanes, freeze_idle):
    """Load mixed kinds (no contact included), measure, run, read back: the model's
    numbers bit for bit and NumPy's summaries; a second, shorter run with another
    measurement replaces them.  lanes 2 with an odd count pads the last beat."""
    drv = make_driver(lanes, freeze_idle)
    st = drv.status()
    assert (st.version, st.lanes, st.capacity, st.stored, st.busy) == (2, lanes, CAPACITY, 0,
                                                                        False)
    assert st.latency == Lanes(MODEL.graph, lanes).latency
    assert st.max_payload == MAXP and st.features == 0

    n = 61
    regs, mregs, meas = batch_and_meas(10 + lanes, n)
    assert drv.load_particles(regs) == n
    evaluations = 0
    for k, count in enumerate([n, 33]):
        if k:
            mregs = prepare_measurement(moved(meas, np.random.default_rng(k)), CONST)
        drv.set_measurement(mregs)
        st = drv.run(count)
        evaluations += count
        assert (st.busy, st.stored, st.evaluations) == (False, n, evaluations)
        sub = {name: v[:count] for name, v in regs.items()}
        want = MODEL.evaluate_regs(sub, mregs)
        got = drv.read_results(0, count)
        assert_results_equal(got, want)
        assert len(set(want[0].tolist())) > count // 2  # the numbers vary
        s = drv.read_summary()
        assert (s.run_count, s.evaluations) == (count, evaluations)
        max_ll, cnt, fcnt = numpy_summary(sub["kind"], want[0], want[2])
        assert np.array_equal(s.count, cnt) and np.array_equal(s.max_ll, max_ll)
        assert np.array_equal(s.flag_count, fcnt)
        assert cnt[15] > 0 and cnt[:3].min() > 0
    # a read in the middle, across the lanes
    assert_results_equal(drv.read_results(5, 7), [w[5:12] for w in want])


def test_flags_are_counted():
    """The tool 15 mm off: most particles beyond the residue clamp, FAR; the summary
    counts them per kind."""
    drv = make_driver()
    regs, _, meas = batch_and_meas(3, 40)
    far = prepare_measurement(Measurement(meas.R_m, meas.p_m + [0.015, 0, 0], meas.force,
                                          meas.torque), CONST)
    drv.load_particles(regs)
    drv.set_measurement(far)
    want = MODEL.evaluate_regs(regs, far)
    assert_results_equal(run_and_read(drv, 40), want)
    assert 10 < np.count_nonzero(want[2] & 4) < 40 - 3
    _, _, fcnt = numpy_summary(regs["kind"], want[0], want[2])
    assert np.array_equal(drv.read_summary().flag_count, fcnt)


# -- rejected frames --------------------------------------------------------------------------
def load_frame(start, regs):
    n = len(regs["kind"])
    payload = start.to_bytes(4, "little") + pack_records(P_LAYOUT, regs, n)
    return p.encode_frame(p.CMD_LOAD_PARTICLES, payload)


def test_corrupted_and_malformed_frames_change_nothing(board):
    drv = board
    n = 20
    regs, mregs = batch(30, n)
    drv.load_particles(regs)
    drv.set_measurement(mregs)
    baseline = run_and_read(drv, n)
    assert_results_equal(baseline, MODEL.evaluate_regs(regs, mregs))
    before = drv.status()

    other, other_m = batch(31, 3)
    good = load_frame(0, other)
    # a flipped bit in the payload: BAD_CRC, from the receiver
    bad = bytearray(good)
    bad[20] ^= 0x08
    assert exchange(drv, bytes(bad), p.CMD_LOAD_PARTICLES) == (p.ERROR_CMD, p.STATUS_BAD_CRC)
    # ... and in the cmd byte
    bad = bytearray(good)
    bad[1] ^= 0x01
    assert exchange(drv, bytes(bad)) == (p.ERROR_CMD, p.STATUS_BAD_CRC)
    # a payload that is not a whole number of records: BAD_LENGTH, from the engine
    short = p.encode_frame(p.CMD_LOAD_PARTICLES, good[4:-2][:4 + 40 + 7])
    assert exchange(drv, short, p.CMD_LOAD_PARTICLES) == (0x82, p.STATUS_BAD_LENGTH)
    assert exchange(drv, p.encode_frame(p.CMD_LOAD_PARTICLES, good[4:8]),
                    p.CMD_LOAD_PARTICLES) == (0x82, p.STATUS_BAD_LENGTH)
    # truncated: the line goes idle inside the frame
    assert exchange(drv, good[:30], p.CMD_LOAD_PARTICLES) == (p.ERROR_CMD, p.STATUS_TRUNCATED)
    # len above max_payload: BAD_LENGTH at once; the rest is skipped until the line idles
    huge = p.encode_frame(p.CMD_LOAD_PARTICLES, bytes(4) + bytes(MAXP))
    assert exchange(drv, huge, p.CMD_LOAD_PARTICLES) == (p.ERROR_CMD, p.STATUS_BAD_LENGTH)
    drv.transport.settle()
    # the measurement: corrupted, wrong length
    meas = p.encode_frame(p.CMD_SET_MEASUREMENT, pack_records(drv.m_layout, other_m, 1))
    bad = bytearray(meas)
    bad[50] ^= 0x80
    assert exchange(drv, bytes(bad), p.CMD_SET_MEASUREMENT) == (p.ERROR_CMD, p.STATUS_BAD_CRC)
    assert exchange(drv, p.encode_frame(p.CMD_SET_MEASUREMENT, meas[4:-3]),
                    p.CMD_SET_MEASUREMENT) == (0x83, p.STATUS_BAD_LENGTH)
    # beyond the capacity: BAD_ARGUMENT (and a start that would wrap 32 bits)
    for start in (CAPACITY - 2, 2**32 - 1):
        frame = load_frame(start, other)
        assert exchange(drv, frame, p.CMD_LOAD_PARTICLES) == (0x82, p.STATUS_BAD_ARGUMENT)

    after = drv.status()
    assert after.stored == before.stored == n
    assert after.rx_errors - before.rx_errors == 5   # 3 bad CRCs, truncated, too long
    assert after.rejected - before.rejected == 5     # 3 bad lengths, 2 bad arguments
    assert_results_equal(run_and_read(drv, n), baseline)
    # the good frame itself is accepted after all that
    assert exchange(drv, good, p.CMD_LOAD_PARTICLES) == (0x82, p.STATUS_OK)
    want = MODEL.evaluate_regs({k: np.r_[other[k], regs[k][3:]] for k in regs}, mregs)
    drv.invalidate()
    assert_results_equal(run_and_read(drv, n), want)


def test_bad_commands_and_arguments(board):
    drv = board
    regs, mregs = batch(40, 10)
    drv.load_particles(regs)
    drv.set_measurement(mregs)
    drv.run(10)
    before = drv.status()
    cases = [
        (0x10, b"", 0x90, p.STATUS_UNKNOWN_CMD),
        (0x7F, b"", p.ERROR_CMD, p.STATUS_UNKNOWN_CMD),
        (0x00, b"\x01", 0x80, p.STATUS_UNKNOWN_CMD),
        (p.CMD_STATUS, b"\x00", 0x81, p.STATUS_BAD_LENGTH),
        (p.CMD_READ_SUMMARY, b"\x00\x00", 0x86, p.STATUS_BAD_LENGTH),
        (p.CMD_RUN, b"\x01\x00\x00", 0x84, p.STATUS_BAD_LENGTH),
        (p.CMD_RUN, (0).to_bytes(4, "little"), 0x84, p.STATUS_BAD_ARGUMENT),
        (p.CMD_RUN, (before.stored + 1).to_bytes(4, "little"), 0x84, p.STATUS_BAD_ARGUMENT),
        (p.CMD_RUN, (2**32 - 1).to_bytes(4, "little"), 0x84, p.STATUS_BAD_ARGUMENT),
        (p.CMD_READ_RESULTS, bytes(4), 0x85, p.STATUS_BAD_LENGTH),
        (p.CMD_READ_RESULTS, _rr(0, 0), 0x85, p.STATUS_BAD_ARGUMENT),
        (p.CMD_READ_RESULTS, _rr(0, 11), 0x85, p.STATUS_BAD_ARGUMENT),  # the run had 10
        (p.CMD_READ_RESULTS, _rr(9, 2), 0x85, p.STATUS_BAD_ARGUMENT),
        (p.CMD_READ_RESULTS, _rr(2**32 - 1, 1), 0x85, p.STATUS_BAD_ARGUMENT),
    ]
    for cmd, payload, rcmd, status in cases:
        assert exchange(drv, p.encode_frame(cmd, payload), min(cmd, 0x7E)) == (rcmd, status), \
            (cmd, payload)
    # more records than one response holds
    big = make_driver(capacity=64, max_payload=90)  # (90 - 1) // 8 = 11 results a read
    big.load_particles({k: v[:1].repeat(12) for k, v in regs.items()})
    big.run(12)
    assert exchange(big, p.encode_frame(p.CMD_READ_RESULTS, _rr(0, 12)),
                    p.CMD_READ_RESULTS) == (0x85, p.STATUS_BAD_ARGUMENT)
    assert exchange(big, p.encode_frame(p.CMD_READ_RESULTS, _rr(1, 11)),
                    p.CMD_READ_RESULTS)[1] == p.STATUS_OK
    after = drv.status()
    assert after.rejected - before.rejected == len(cases)
    assert after.rx_errors == before.rx_errors
    assert after.stored == before.stored >= 10
    # STATUS and READ_SUMMARY have the documented sizes
    assert len(drv.call(p.CMD_STATUS)) == STATUS_BYTES
    assert len(drv.call(p.CMD_READ_SUMMARY)) == SUMMARY_BYTES


def _rr(start, count):
    return start.to_bytes(4, "little") + count.to_bytes(4, "little")


def test_commands_while_busy(board):
    drv = board
    n = CAPACITY
    regs, mregs = batch(50, n)
    drv.load_particles(regs)
    drv.set_measurement(mregs)
    baseline = run_and_read(drv, n)
    other, other_m = batch(51, 1)
    probes = [
        (p.CMD_LOAD_PARTICLES, load_frame(0, other)),
        (p.CMD_SET_MEASUREMENT, p.encode_frame(p.CMD_SET_MEASUREMENT,
                                               pack_records(drv.m_layout, other_m, 1))),
        (p.CMD_RUN, p.encode_frame(p.CMD_RUN, n.to_bytes(4, "little"))),
        (p.CMD_READ_RESULTS, p.encode_frame(p.CMD_READ_RESULTS, _rr(0, 4))),
        (p.CMD_READ_SUMMARY, p.encode_frame(p.CMD_READ_SUMMARY)),
    ]
    drv.run(n, wait=False)
    st = drv.status()
    assert st.busy and st.stored == n  # STATUS is answered while busy
    drv.wait()
    for cmd, frame in probes:  # each right after a RUN: a run of 64 takes ~150 cycles
        drv.run(n, wait=False)
        assert exchange(drv, frame, cmd) == (cmd | 0x80, p.STATUS_BUSY), p.CMD_NAMES[cmd]
        assert drv.wait().busy is False
    assert_results_equal(drv.read_results(0, n), baseline)
    assert_results_equal(run_and_read(drv, n), baseline)
    # a run of n particles takes n + latency cycles and a few (II = 1); the RUN response
    # (a byte each two cycles) and the STATUS request take about 35 cycles
    t = drv.transport
    latency = drv.status().latency
    drv.run(n, wait=False)
    t.idle(n + latency - 50)
    assert drv.status().busy
    drv.wait()
    drv.run(n, wait=False)
    t.idle(n + latency)
    assert not drv.status().busy


def test_busy_falls_only_with_the_summary_final(monkeypatch):
    """The host reads READ_SUMMARY as soon as STATUS says not busy, so busy falls only
    once the pipelined summaries are final: in a run whose last particle holds its kind's
    largest ll, the records at the cycle busy falls are already READ_SUMMARY's."""
    import hdl.top
    from hdl import wire as W

    watched = []

    class Watched(hdl.top.Summaries):
        def __init__(self, *args):
            super().__init__(*args)
            watched.append(self)

    monkeypatch.setattr(hdl.top, "Summaries", Watched)
    lanes, n = 2, 41  # an odd count: the last beat is padded
    engine = ParticleEngine(MODEL.graph, lanes, CAPACITY, MAXP, TIMEOUT, freeze_idle=True)
    transport = SimTransport(engine)
    summ, = watched
    assert summ.latency == 4  # (3 + log2 lanes)
    at_fall = []

    async def monitor(ctx):
        was = False
        while True:
            await ctx.tick()
            busy = ctx.get(engine.busy)
            if was and not busy:
                at_fall.append(ctx.get(summ.records.as_value()))
            was = busy

    transport.sim.add_testbench(monitor, background=True)
    drv = Driver(transport, noise=NOISE)
    regs, mregs, _ = batch_and_meas(60, n)
    ll = MODEL.evaluate_regs(regs, mregs)[0]
    kind = regs["kind"]
    k = int(np.bincount(kind[kind < 3]).argmax())
    members = np.flatnonzero(kind == k)
    top = members[np.argmax(ll[members])]
    assert np.sum(ll[members] == ll[top]) == 1  # a maximum only the last particle reaches
    order = np.r_[np.delete(np.arange(n), top), top]
    drv.load_particles({name: v[order] for name, v in regs.items()})
    drv.set_measurement(mregs)
    drv.run(n)
    s = drv.read_summary()
    assert s.max_ll[k] == ll[top] and s.count[k] == members.size
    size = W.SummaryKindLayout.size
    rec = W.unpack_words(W.SummaryKindLayout,
                         [at_fall[-1] >> (size * j) for j in range(N_KINDS)])
    assert len(at_fall) == 1
    assert np.array_equal(rec["max_ll"], s.max_ll) and np.array_equal(rec["count"], s.count)
    assert np.array_equal(rec["flag_count"], s.flag_count)


def test_a_steps_link_traffic_is_what_the_report_counts():
    """hdl.wire.step_link_bytes (report.json's link figures) is the traffic of one
    evaluation through the driver: the least, a STATUS poll more per busy poll."""
    from hdl.wire import OVERHEAD, STATUS_BYTES, step_link_bytes
    drv = make_driver()
    n = 40
    regs, mregs = batch(11, n)
    t = drv.transport
    before = t.sent + t.received
    drv.evaluate_regs(regs, mregs)
    used = t.sent + t.received - before
    least = step_link_bytes(MODEL.graph, n, MAXP)
    poll = 2 * OVERHEAD + 1 + STATUS_BYTES
    assert least <= used and (used - least) % poll == 0, (used, least)
    before = t.sent + t.received  # the same particles again: only the results travel
    drv.evaluate_regs(regs, mregs)
    again = t.sent + t.received - before
    least = step_link_bytes(MODEL.graph, n, MAXP, send_particles=False)
    assert least <= again and (again - least) % poll == 0, (again, least)
