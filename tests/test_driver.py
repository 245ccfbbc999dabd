# amaranth: UnusedElaboratable=no
"""quadpf/driver.py: the likelihood backend over the simulated board (sim.transport)
(batches larger than the store, payload-sized loads and reads, the particle cache),
the UART path, and its errors."""
import numpy as np
import pytest
from cases import surface_batch
from common import CLOSED, CONST, MODEL, NOISE

from golden.fixed.host import prepare_measurement, prepare_particles
from golden.fixed.model import FixedModel
from golden.model.backend import Geometry
from golden.model.likelihood import Constants, Measurement
from golden.model.prior import Noise
from hdl.top import ParticleEngine
from hdl.wire import pack_records
from quadpf import protocol as p
from quadpf.driver import BoardError, Driver, DriverError, LinkError, SerialTransport
from sim.transport import SimTransport


def geometry(seed, n):
    rng = np.random.default_rng(seed)
    code, *geo, meas = surface_batch(rng, n, CLOSED)
    code = np.where(np.arange(n) % 5 == 1, -1, code)
    return (code, *geo), meas


def sim_driver(capacity=32, max_payload=128, lanes=1, **kw):
    engine = ParticleEngine(MODEL.graph, lanes, capacity, max_payload, 64, freeze_idle=True)
    return Driver(SimTransport(engine), noise=NOISE, **kw)


# -- records: the codec is hdl.wire's (tests/test_wire.py) ----------------------------------


# -- the backend ------------------------------------------------------------------------------
def test_log_lik_equals_fixed_model_across_chunks():
    """40 particles through a 16-particle board with 5 records per load frame and 15
    results per read: three runs, many frames; the numbers are the model's."""
    drv = sim_driver(capacity=16)
    assert (drv.capacity, drv.max_load, drv.max_read) == (16, 5, 15)
    geo, meas = geometry(1, 40)
    want_ll, want_flags = MODEL.log_lik(Geometry(*geo), meas, CONST)
    ll, flags = drv.log_lik(Geometry(*geo), meas, CONST)
    assert ll.dtype == np.float64 and flags.dtype == np.uint8
    assert np.array_equal(ll, want_ll) and np.array_equal(flags, want_flags)
    assert len(set(ll.tolist())) > 20
    assert drv.status().evaluations == 40
    regs = prepare_particles(*geo, general=False)
    mregs = prepare_measurement(meas, CONST)
    empty = drv.evaluate_regs({k: v[:0] for k, v in regs.items()}, mregs)
    assert [x.size for x in empty] == [0, 0, 0]
    got = drv.evaluate_regs({k: v[32:] for k, v in regs.items()}, mregs)  # on the board
    want = MODEL.evaluate_regs({k: v[32:] for k, v in regs.items()}, mregs)
    assert all(np.array_equal(a, b) for a, b in zip(got, want))


def test_an_engine_with_shared_multipliers_gives_the_model_numbers():
    """The engine around lanes that take a beat every 2 cycles (two products a
    multiplier, chained, deep; the sequencer waits on their ready): two lanes, an odd
    run, the model's numbers, and STATUS counts them."""
    engine = ParticleEngine(MODEL.graph, 2, 32, 128, 64, freeze_idle=True, digits=1, deep=True, chain=2, ii=2)
    drv = Driver(SimTransport(engine), noise=NOISE)
    geo, meas = geometry(3, 27)
    want = MODEL.log_lik(Geometry(*geo), meas, CONST)
    got = drv.log_lik(Geometry(*geo), meas, CONST)
    assert all(np.array_equal(a, b) for a, b in zip(got, want))
    assert drv.status().evaluations == 27


def test_unchanged_particles_are_not_sent_again():
    drv = sim_driver(capacity=32, max_payload=256)
    geo, meas = geometry(2, 30)
    t = drv.transport
    drv.log_lik(Geometry(*geo), meas, CONST)
    first = t.sent
    pb = drv.particle_bytes
    assert first > 30 * pb
    rng = np.random.default_rng(3)
    later = Measurement(meas.R_m, meas.p_m + rng.normal(0, 0.001, 3), meas.force, meas.torque)
    ll, flags = drv.log_lik(Geometry(*geo), later, CONST)
    assert t.sent - first < 400  # STATUS, the measurement, RUN, polls and reads only
    assert np.array_equal(ll, MODEL.log_lik(Geometry(*geo), later, CONST)[0])
    # one particle changes: one record goes
    code, R_e, p_e, l, delta, c = geo
    c = c.copy()
    c[7] += 0.001
    before = t.sent
    ll, _ = drv.log_lik(Geometry(code, R_e, p_e, l, delta, c), later, CONST)
    assert pb < t.sent - before < pb + 400
    assert np.array_equal(ll, MODEL.log_lik(Geometry(code, R_e, p_e, l, delta, c), later, CONST)[0])
    # with the cache off, everything is sent
    drv.cache = False
    before = t.sent
    drv.log_lik(Geometry(code, R_e, p_e, l, delta, c), later, CONST)
    assert t.sent - before > 30 * pb


def test_log_lik_sum_is_the_host_model():
    drv = sim_driver()
    (code, *geo), meas = geometry(4, 8)

    class Batch:  # two measurements of the history, weighted
        weight = np.array([0.25, 0.75])
        R_m = np.stack([meas.R_m] * 2)
        p_m = np.stack([meas.p_m, meas.p_m + 0.001])
        force = np.stack([meas.force] * 2)
        torque = np.stack([meas.torque] * 2)
    got = drv.log_lik_sum(Geometry(code, *geo), Batch, CONST)
    assert np.array_equal(got, MODEL.log_lik_sum(Geometry(code, *geo), Batch, CONST))


def test_through_the_uart():
    """The same exchange with the bytes through UARTTx -> UARTRx on both sides
    (``hdl.top.SerialEngine``, the board's own wrapper), 4 cycles per bit."""
    engine = ParticleEngine(MODEL.graph, 1, 8, 96, timeout=400, freeze_idle=True)
    t = SimTransport(engine, uart_divisor=4)
    drv = Driver(t, noise=NOISE)
    assert drv.capacity == 8 and drv.status().line_errors == 0
    geo, meas = geometry(5, 2)
    ll, flags = drv.log_lik(Geometry(*geo), meas, CONST)
    want = MODEL.log_lik(Geometry(*geo), meas, CONST)
    assert np.array_equal(ll, want[0]) and np.array_equal(flags, want[1])
    assert t.cycles > 40 * t.received  # 10 bits of 4 cycles per byte, at least


# -- errors -------------------------------------------------------------------------------------
def test_board_errors_name_the_command_and_status():
    drv = sim_driver()
    (code, *geo), meas = geometry(6, 6)
    regs = prepare_particles(code, *geo, general=False)
    payload = (31).to_bytes(4, "little") + pack_records(drv.p_layout, regs, 6)[:2 * drv.particle_bytes]
    with pytest.raises(BoardError, match="LOAD_PARTICLES: the board answered BAD_ARGUMENT") as e:
        drv.call(p.CMD_LOAD_PARTICLES, payload)
    assert (e.value.cmd, e.value.status) == (p.CMD_LOAD_PARTICLES, p.STATUS_BAD_ARGUMENT)
    payload = bytes(4) + pack_records(drv.p_layout, regs, 6)  # 148 bytes, 128 fit
    with pytest.raises(BoardError, match="BAD_LENGTH .the receiver rejected the 148-byte"):
        drv.call(p.CMD_LOAD_PARTICLES, payload)
    assert isinstance(e.value, DriverError) and isinstance(e.value, OSError)
    with pytest.raises(BoardError, match="RUN: the board answered BAD_ARGUMENT"):
        drv.run(1)  # nothing stored
    with pytest.raises(BoardError, match="READ_RESULTS: the board answered BAD_ARGUMENT"):
        drv.read_results(0, 1)  # no run yet
    with pytest.raises(ValueError, match="do not fit"):
        drv.load_particles(regs, start=30)
    with pytest.raises(ValueError, match="'ff'"):
        drv.set_measurement({k: v for k, v in prepare_measurement(meas, CONST).items()
                             if k != "ff"})


def test_a_different_datapath_is_refused():
    """Another lane (the bisection's steps) is refused; another noise model is not (data)."""
    engine = ParticleEngine(MODEL.graph, 1, 8, 128, 64, freeze_idle=True)
    with pytest.raises(LinkError, match="graph id"):
        Driver(SimTransport(engine), noise=NOISE, general=True, steps=20)


class _Silent:
    name = "silent line"

    def write(self, data):
        pass

    def read(self, n):
        return b""

    def discard_input(self):
        pass


class _Garbage(_Silent):
    def read(self, n):
        return b"\x00" * n


def test_no_or_garbled_response_is_a_link_error():
    with pytest.raises(LinkError, match="silent line: no response to STATUS"):
        Driver(_Silent())
    with pytest.raises(LinkError, match="not the sync byte"):
        Driver(_Garbage())


def test_serial_port_that_does_not_exist():
    with pytest.raises(LinkError, match="/dev/quadpf-no-such-port") as e:
        SerialTransport("/dev/quadpf-no-such-port", 115200, timeout=0.1)
    assert "cannot open serial port" in str(e.value)


# -- the noise model is run-time data ---------------------------------------------------------
def test_one_board_serves_two_noise_models():
    """Two priors of different sigmas, friction and force (so another cone table) on one
    simulated board, and back: each time the numbers of that noise model's bit-accurate
    model; a noise model outside the formats' ranges is refused before anything is sent."""
    from golden.fixed.host import DatapathInputError
    engine = ParticleEngine(MODEL.graph, 1, 32, 128, 64, freeze_idle=True)
    sharp = Noise(distance=0.0005)
    wide = Noise(distance=0.0025, force=1.0, torque=0.05, friction=0.15)
    drv = Driver(SimTransport(engine), noise=sharp)
    geo, meas = geometry(3, 24)
    got = {}
    for name, noise in (("sharp", sharp), ("wide", wide), ("sharp again", sharp)):
        drv.set_noise(noise)
        const = Constants.from_noise(noise)
        want = FixedModel(noise, general=False).log_lik(Geometry(*geo), meas, const)
        got[name] = drv.log_lik(Geometry(*geo), meas, const)
        assert all(np.array_equal(a, b) for a, b in zip(got[name], want)), name
    assert not np.array_equal(got["sharp"][0], got["wide"][0])
    assert np.array_equal(got["sharp"][0], got["sharp again"][0])
    frames = drv.frames
    with pytest.raises(DatapathInputError, match="distance = 1e-05 is outside"):
        drv.set_noise(Noise(distance=1e-5))
    assert drv.frames == frames and drv.noise == sharp


def test_set_table_frames_are_checked():
    """SET_TABLE: a length that is not 4 + 3k, or entries beyond the table's 512, are
    rejected (and change nothing); a partial write lands at its start."""
    from golden.fixed.host import cone_table
    from hdl.wire import LoadHeaderLayout, pack_record
    drv = sim_driver()
    entry = lambda values: pack_records(_table_layout(), {"value": np.asarray(values)}, len(values))  # noqa: E731
    head = lambda start: pack_record(LoadHeaderLayout, {"start": start})  # noqa: E731
    assert drv.request(p.CMD_SET_TABLE, head(0) + entry([1, 2])[:5])[0] == p.STATUS_BAD_LENGTH
    assert drv.request(p.CMD_SET_TABLE, head(0))[0] == p.STATUS_BAD_LENGTH
    assert drv.request(p.CMD_SET_TABLE, head(511) + entry([1, 2]))[0] == p.STATUS_BAD_ARGUMENT
    # the numbers still those of the driver's noise model
    geo, meas = geometry(4, 12)
    want = MODEL.log_lik(Geometry(*geo), meas, CONST)
    assert all(np.array_equal(a, b) for a, b in zip(drv.log_lik(Geometry(*geo), meas, CONST), want))
    # the whole table replaced by zeros: the cone normaliser's term leaves log L
    zeros = np.zeros(512, np.int64)
    for s in range(0, 512, 40):
        assert drv.request(p.CMD_SET_TABLE, head(s) + entry(zeros[s:s + 40]))[0] == p.STATUS_OK
    ll, _ = drv.log_lik(Geometry(*geo), meas, CONST)
    table = cone_table(NOISE)
    assert not np.array_equal(ll, want[0]) and np.isfinite(ll).all()
    drv.set_noise(NOISE)
    assert np.array_equal(drv.log_lik(Geometry(*geo), meas, CONST)[0], want[0])
    assert table.size == 512


def _table_layout():
    from hdl.wire import table_entry_layout
    return table_entry_layout(MODEL.graph)
