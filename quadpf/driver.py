"""The host's driver of the board (``hdl/top.py``'s protocol over ``quadpf/protocol.py``
frames) and its two byte transports.

``Driver(transport)`` speaks the commands (``status``, ``load_particles``,
``set_measurement``, ``run``, ``read_results``, ``read_summary``) and serves as a
likelihood backend of the golden filter: ``log_lik`` and ``evaluate_regs`` have the
signatures of ``golden.fixed.datapath.FixedModel``'s and return the board's numbers (batches
larger than the board's store are split; loads and reads are cut to its maximum
payload).  ``log_lik_sum`` (the resample-move's history re-evaluation) is the host's
bit-equal NumPy model, as in the ``rtl`` backend.

Transports: ``SerialTransport(port, baud)`` over pyserial; ``SimTransport(engine)``
runs ``hdl.top.ParticleEngine`` in Amaranth's simulator, the request bytes fed straight
into its ``rx`` stream (or, with ``uart_divisor``, through a UART pair and the
engine's UART, ``hdl.top.SerialEngine``).

Errors: the board's non-OK answers raise :class:`BoardError` (naming the command and
the status); a silent, garbled or unexpected response raises :class:`LinkError`.  Both
are ``OSError`` subclasses (:class:`DriverError`).
"""
from collections import deque
from typing import NamedTuple

import numpy as np

from . import protocol as P

__all__ = ["DriverError", "LinkError", "BoardError", "Status", "Summary", "pack_records",
           "unpack_records", "SerialTransport", "SimTransport", "Driver"]


class DriverError(OSError):
    """A failure talking to the board."""


class LinkError(DriverError):
    """No response, a garbled one, or one that does not fit the request."""


class BoardError(DriverError):
    """The board answered a request with a non-OK status (``cmd``, ``status``)."""

    def __init__(self, cmd, status, detail=""):
        self.cmd, self.status = cmd, status
        name = P.CMD_NAMES.get(cmd, f"command {cmd:#04x}")
        sname = P.STATUS_NAMES.get(status, f"status {status}")
        super().__init__(f"{name}: the board answered {sname}" + (f" ({detail})" if detail else ""))


# -- records ------------------------------------------------------------------------------
def _fields(layout):
    return [(name, f.offset, f.width, f.shape.signed) for name, f in layout]


def pack_records(layout, columns, n=None):
    """Records of ``layout`` (an Amaranth ``StructLayout``) packed as the board expects:
    the layout's bits as a little-endian integer of ``ceil(size / 8)`` bytes each.

    ``columns`` maps every field to an integer array (n,) or a Python int (one
    record); values must fit the field (signed fields two's complement)."""
    nbytes = -(-layout.size // 8)
    cols = {}
    for name, _, width, signed in _fields(layout):
        if name not in columns:
            raise ValueError(f"record field {name!r} is missing")
        v = np.atleast_1d(np.asarray(columns[name]))
        if not np.issubdtype(v.dtype, np.integer):
            raise ValueError(f"record field {name!r} must be integers, not {v.dtype}")
        lo, hi = (-(1 << (width - 1)), (1 << (width - 1)) - 1) if signed else (0, (1 << width) - 1)
        if v.size and (v.min() < lo or v.max() > hi):
            raise ValueError(f"record field {name!r} has values outside [{lo}, {hi}] "
                             f"({'s' if signed else 'u'}{width})")
        cols[name] = v.astype(np.int64)
    sizes = {v.shape for v in cols.values()}
    if len(sizes) != 1 or len(next(iter(sizes))) != 1:
        raise ValueError(f"record fields must be 1-D arrays of one length, not {sorted(sizes)}")
    rows = next(iter(sizes))[0]
    if n is not None and rows != n:
        raise ValueError(f"expected {n} records, got {rows}")
    bits = np.zeros((rows, nbytes * 8), dtype=np.uint8)
    for name, offset, width, _ in _fields(layout):
        u = cols[name] & ((1 << width) - 1)
        bits[:, offset:offset + width] = (u[:, None] >> np.arange(width)) & 1
    return np.packbits(bits, axis=1, bitorder="little").tobytes()


def unpack_records(layout, data, n):
    """The inverse of :func:`pack_records`: a dict of int64 arrays (n,)."""
    nbytes = -(-layout.size // 8)
    if len(data) != n * nbytes:
        raise ValueError(f"{len(data)} bytes are not {n} records of {nbytes} bytes")
    raw = np.frombuffer(bytes(data), dtype=np.uint8).reshape(n, nbytes)
    bits = np.unpackbits(raw, axis=1, bitorder="little").astype(np.int64)
    out = {}
    for name, offset, width, signed in _fields(layout):
        v = (bits[:, offset:offset + width] << np.arange(width)).sum(axis=1)
        if signed:
            v = np.where(v >= 1 << (width - 1), v - (1 << width), v)
        out[name] = v.astype(np.int64)
    return out


# -- responses ------------------------------------------------------------------------------
class Status(NamedTuple):
    """The STATUS record (``hdl/top.py``)."""
    version: int
    lanes: int
    features: int
    particle_bytes: int
    meas_bytes: int
    result_bytes: int
    max_payload: int
    capacity: int
    stored: int
    latency: int
    busy: bool
    graph_id: int
    evaluations: int
    rx_errors: int
    rx_dropped: int
    rejected: int
    line_errors: int

    @classmethod
    def parse(cls, data):
        if len(data) != 40:
            raise LinkError(f"STATUS: {len(data)} data bytes, expected 40")
        u = lambda a, b: int.from_bytes(data[a:b], "little")  # noqa: E731
        return cls(data[0], data[1], data[2], data[3], data[4], data[5], u(6, 8), u(8, 12),
                   u(12, 16), u(16, 18), bool(data[18]), u(20, 24), u(24, 32), u(32, 34),
                   u(34, 36), u(36, 38), u(38, 40))


class Summary(NamedTuple):
    """READ_SUMMARY: the last run's per-kind figures (index = kind code 0..15)."""
    run_count: int
    evaluations: int
    max_ll: np.ndarray      # (16,) int64, ll units (2**-10); -2**23 where count is 0
    count: np.ndarray       # (16,) particles of each kind
    flag_count: np.ndarray  # (16, 4): particles with flag bit 0..3 set

    @classmethod
    def parse(cls, data):
        if len(data) != 12 + 16 * 24:
            raise LinkError(f"READ_SUMMARY: {len(data)} data bytes, expected {12 + 16 * 24}")
        recs = np.frombuffer(bytes(data[12:]), dtype="<u4").reshape(16, 6).astype(np.int64)
        max_ll = np.where(recs[:, 0] >= 1 << 31, recs[:, 0] - (1 << 32), recs[:, 0])
        return cls(int.from_bytes(data[0:4], "little"), int.from_bytes(data[4:12], "little"),
                   max_ll, recs[:, 1].copy(), recs[:, 2:6].copy())


# -- transports -----------------------------------------------------------------------------
class SerialTransport:
    """A serial port (pyserial): ``read(n)`` waits up to ``timeout`` seconds.

    ``settle`` (seconds) must exceed the board's inter-byte timeout (``hdl.top``'s
    ``DEFAULT_TIMEOUT_S``, 20 ms)."""

    def __init__(self, port, baud=115200, timeout=2.0, settle=0.05):
        import serial
        self.port, self.baud, self.timeout, self.settle_s = port, baud, timeout, settle
        self.name = f"serial port {port} ({baud} baud)"
        try:
            self._ser = serial.Serial(port, baud, timeout=timeout, write_timeout=timeout)
        except (serial.SerialException, ValueError, OSError) as e:
            raise LinkError(f"cannot open serial port {port!r} at {baud} baud: {e}") from None

    def write(self, data):
        import serial
        try:
            self._ser.write(data)
            self._ser.flush()
        except (serial.SerialException, OSError) as e:
            raise LinkError(f"{self.name}: write failed: {e}") from None

    def read(self, n):
        """Up to ``n`` bytes; fewer (maybe none) when the timeout expires."""
        import serial
        try:
            return self._ser.read(n)
        except (serial.SerialException, OSError) as e:
            raise LinkError(f"{self.name}: read failed: {e}") from None

    def discard_input(self):
        self._ser.reset_input_buffer()

    def settle(self):
        """Stay quiet longer than the board's inter-byte timeout (after an over-long
        frame, whose rest the board skips until the line idles), then drop the input."""
        import time
        time.sleep(self.settle_s)
        self.discard_input()

    def close(self):
        self._ser.close()


def _host_uart(engine, divisor):
    """Simulation only: the host's UART pair around ``hdl.top.SerialEngine``, so the
    testbench still sees byte streams (``rx`` to the board, ``tx`` from it)."""
    from amaranth.hdl import Module
    from amaranth.lib import stream, wiring
    from amaranth.lib.wiring import In, Out, connect, flipped

    from hdl.top import SerialEngine
    from hdl.uart import UARTRx, UARTTx

    class HostUart(wiring.Component):
        rx: In(stream.Signature(8))
        tx: Out(stream.Signature(8))

        def elaborate(self, platform):
            m = Module()
            m.submodules.host_tx = htx = UARTTx(divisor)
            m.submodules.host_rx = hrx = UARTRx(divisor)
            m.submodules.board = board = SerialEngine(engine, divisor)
            connect(m, flipped(self.rx), htx.i)
            connect(m, hrx.o, flipped(self.tx))
            m.d.comb += [board.rx_pin.eq(htx.tx), hrx.rx.eq(board.tx_pin)]
            return m
    return HostUart()


class SimTransport:
    """``hdl.top.ParticleEngine`` in Amaranth's simulator behind a byte transport.

    Written bytes go into the engine's ``rx`` stream (one per cycle, as it is always
    ready) or, with ``uart_divisor``, through a UART at that many cycles per bit;
    ``read(n)`` runs the clock until ``n`` response bytes are in or ``idle_cycles``
    cycles have passed without one.  ``cycles`` counts the simulated clock cycles,
    ``sent`` and ``received`` the bytes.
    """

    def __init__(self, engine, *, uart_divisor=None, idle_cycles=None, turnaround=2,
                 vcd=None):
        from amaranth.sim import Simulator
        self.engine = engine
        self.dut = engine if uart_divisor is None else _host_uart(engine, uart_divisor)
        byte_cycles = 1 if uart_divisor is None else 10 * uart_divisor
        if idle_cycles is None:
            idle_cycles = 4 * engine.timeout + 64 * byte_cycles + 4 * engine.latency + 1000
        self.idle_cycles, self.turnaround = idle_cycles, turnaround
        self.name = "simulated engine" + (f" (UART, divisor {uart_divisor})" if uart_divisor
                                          else "")
        self._out, self._in = deque(), deque()
        self._quiet = 0          # cycles to hold the line idle before sending
        self.cycles = self.sent = self.received = 0
        self._rx_payload = self.dut.rx.payload
        self._tx_payload = self.dut.tx.payload
        sim = Simulator(self.dut)
        sim.add_clock(1e-8)
        sim.add_testbench(self._bench)
        self.sim = sim
        self._vcd = None
        if vcd:
            self._vcd = sim.write_vcd(str(vcd))
            self._vcd.__enter__()

    async def _bench(self, ctx):
        dut = self.dut
        ctx.set(dut.tx.ready, 1)
        valid = False
        while True:
            want = bool(self._out) and self._quiet == 0
            if want != valid:
                ctx.set(dut.rx.valid, want)
                valid = want
            if want:
                ctx.set(self._rx_payload, self._out[0])
            sent = want and ctx.get(dut.rx.ready)
            got = ctx.get(dut.tx.valid)
            if got:
                self._in.append(ctx.get(self._tx_payload))
            await ctx.tick()
            self.cycles += 1
            if self._quiet:
                self._quiet -= 1
            if sent:
                self._out.popleft()
                self.sent += 1
            if got:
                self.received += 1

    def _step(self):
        start = self.cycles
        while self.cycles == start:
            self.sim.advance()

    def write(self, data):
        if not self._out:
            self._quiet = self.turnaround
        self._out.extend(bytes(data))

    def read(self, n):
        idle = 0
        while len(self._in) < n and idle < self.idle_cycles:
            before = len(self._in)
            self._step()
            idle = 0 if len(self._in) > before else idle + 1
        k = min(n, len(self._in))
        return bytes(self._in.popleft() for _ in range(k))

    def idle(self, cycles):
        """Run ``cycles`` clock cycles (sending what is queued)."""
        for _ in range(cycles):
            self._step()

    def settle(self):
        """Send what is queued, then stay quiet until the engine's receiver has timed
        out (after an over-long frame, whose end it skips to)."""
        for _ in range(len(self._out) * self.idle_cycles):
            if not self._out:
                break
            self._step()
        self.idle(2 * self.engine.timeout + 16)

    def discard_input(self):
        self._in.clear()

    def close(self):
        if self._vcd is not None:
            self._vcd.__exit__(None, None, None)
            self._vcd = None


# -- the driver -------------------------------------------------------------------------------
class Driver:
    """The board's commands and a likelihood backend on top of them.

    Parameters
    ----------
    transport : SerialTransport, SimTransport or alike
        ``write(bytes)``, ``read(n) -> bytes`` (fewer on a timeout), ``discard_input()``.
    noise, steps, general :
        The lane the board was built with (``golden.fixed.datapath.build_lane``); checked
        against the board's graph id when ``check`` is true.
    cache : bool
        Remember the particle records on the board and send only those that changed.
    poll_limit : int
        STATUS polls after a RUN before giving up on its completion.
    """
    name = "board"

    def __init__(self, transport, noise=None, steps=None, general=False, *, check=True,
                 cache=True, poll_limit=10000):
        from golden.fixed.datapath import build_lane
        from golden.fixed.formats import BISECTION_STEPS
        from golden.model.prior import Noise
        from hdl.lane import meas_layout, particle_layout, result_layout
        from hdl.top import graph_id
        self.transport = transport
        self.noise = noise if noise is not None else Noise()
        self.steps = steps if steps is not None else BISECTION_STEPS
        self.general = bool(general)
        self.graph = build_lane(self.noise, self.steps, self.general)
        self.p_layout = particle_layout(self.graph)
        self.m_layout = meas_layout(self.graph)
        self.r_layout = result_layout(self.graph)
        self.particle_bytes = -(-self.p_layout.size // 8)
        self.meas_bytes = -(-self.m_layout.size // 8)
        self.result_bytes = -(-self.r_layout.size // 8)
        self.poll_limit = poll_limit
        self.cache = cache
        self.frames = 0  # requests sent
        st = self.status()
        if check:
            mine = graph_id(self.graph)
            sizes = (self.particle_bytes, self.meas_bytes, self.result_bytes)
            theirs = (st.particle_bytes, st.meas_bytes, st.result_bytes)
            if st.graph_id != mine or sizes != theirs:
                raise LinkError(
                    f"{transport_name(transport)}: the board's datapath (graph id "
                    f"{st.graph_id:#010x}, records {theirs}) is not this driver's "
                    f"({mine:#010x}, {sizes}; general={self.general}): build the board "
                    f"and the driver from the same lane")
        self.capacity, self.lanes, self.max_payload = st.capacity, st.lanes, st.max_payload
        self.max_load = (self.max_payload - 4) // self.particle_bytes
        self.max_read = (self.max_payload - 1) // self.result_bytes
        if self.max_load < 1 or self.max_read < 1:
            raise LinkError(f"the board's max_payload ({self.max_payload}) is too small")
        self._evaluations = st.evaluations
        self.invalidate()

    # -- framing --------------------------------------------------------------------------
    def _read_exact(self, n, cmd):
        data = bytearray()
        while len(data) < n:
            chunk = self.transport.read(n - len(data))
            if not chunk:
                raise LinkError(f"{transport_name(self.transport)}: no response to "
                                f"{_cmd_name(cmd)} ({len(data)} of {n} bytes received)")
            data += chunk
        return bytes(data)

    def receive(self, cmd):
        """One response frame (the request ``cmd`` is for the messages): ``(rcmd, payload)``."""
        head = self._read_exact(4, cmd)
        if head[0] != P.SYNC:
            self.transport.discard_input()
            raise LinkError(f"{transport_name(self.transport)}: response to {_cmd_name(cmd)} "
                            f"starts with {head[0]:#04x}, not the sync byte")
        length = int.from_bytes(head[2:4], "little")
        rest = self._read_exact(length + 2, cmd)
        try:
            return P.decode_frame(head + rest)
        except P.ProtocolError as e:
            raise LinkError(f"{transport_name(self.transport)}: response to "
                            f"{_cmd_name(cmd)}: {e}") from None

    def request(self, cmd, payload=b""):
        """Send one request; ``(status, data)`` of its response (no status check)."""
        return self._request(cmd, payload)[:2]

    def _request(self, cmd, payload):
        self.transport.write(P.encode_frame(cmd, payload))
        self.frames += 1
        frame = self.receive(cmd)
        try:
            status, data = P.parse_response(frame, cmd)
        except P.ProtocolError as e:
            raise LinkError(f"{transport_name(self.transport)}: {_cmd_name(cmd)}: {e}") from None
        if frame.cmd == P.ERROR_CMD and status == P.STATUS_OK:
            raise LinkError(f"{_cmd_name(cmd)}: error response with status OK")
        return status, data, frame.cmd

    def call(self, cmd, payload=b"", expect=None):
        """``request``, raising :class:`BoardError` unless the status is OK; the data."""
        status, data, rcmd = self._request(cmd, payload)
        if status != P.STATUS_OK:
            if cmd == P.CMD_LOAD_PARTICLES:
                self.invalidate()
            if rcmd == P.ERROR_CMD and status == P.STATUS_BAD_LENGTH:
                self.transport.settle()  # the board skips the rest until the line idles
            raise BoardError(cmd, status, f"the receiver rejected the {len(payload)}-byte "
                             f"frame" if rcmd == P.ERROR_CMD else "")
        if expect is not None and len(data) != expect:
            raise LinkError(f"{_cmd_name(cmd)}: {len(data)} data bytes, expected {expect}")
        return data

    # -- the commands ---------------------------------------------------------------------------
    def status(self):
        return Status.parse(self.call(P.CMD_STATUS))

    def invalidate(self):
        """Forget what the board's particle store holds (the next load sends all)."""
        self._board_records = None

    def load_particles(self, regs, start=0):
        """Store particles (a dict of int arrays, ``golden.fixed.datapath.prepare_particles``'s
        registers) at ``start``..; returns the board's stored count."""
        n = _rows(regs, self.p_layout)
        if start < 0 or start + n > self.capacity:
            raise ValueError(f"particles {start}..{start + n - 1} do not fit the board's "
                             f"{self.capacity}")
        data = pack_records(self.p_layout, regs, n)
        return self._load_bytes(data, start, n, force=True)

    def _load_bytes(self, data, start, n, force):
        pb = self.particle_bytes
        recs = np.frombuffer(data, dtype=np.uint8).reshape(n, pb)
        if self.cache and self._board_records is None:
            self._board_records = np.zeros((self.capacity, pb), np.uint8)
            self._board_known = np.zeros(self.capacity, bool)
        if self.cache and not force:
            have = self._board_records[start:start + n]
            changed = ~(self._board_known[start:start + n] & np.all(have == recs, axis=1))
        else:
            changed = np.ones(n, bool)
        stored = None
        i = 0
        while i < n:
            if not changed[i]:
                i += 1
                continue
            j = i
            while j < n and j - i < self.max_load and changed[j]:
                j += 1
            payload = (start + i).to_bytes(4, "little") + data[i * pb:j * pb]
            stored = int.from_bytes(self.call(P.CMD_LOAD_PARTICLES, payload, expect=4),
                                    "little")
            if self.cache:
                self._board_records[start + i:start + j] = recs[i:j]
                self._board_known[start + i:start + j] = True
            i = j
        return stored

    def set_measurement(self, meas_regs):
        """Set the measurement registers (``golden.fixed.datapath.prepare_measurement``)."""
        missing = [k for k in self.m_layout.members if k not in meas_regs]
        if missing:
            raise ValueError(f"measurement registers {missing} are missing")
        cols = {k: int(meas_regs[k]) for k in self.m_layout.members}
        self.call(P.CMD_SET_MEASUREMENT, pack_records(self.m_layout, cols, 1), expect=0)

    def run(self, count, wait=True):
        """Evaluate particles 0..count-1; with ``wait``, poll STATUS until done."""
        self.call(P.CMD_RUN, int(count).to_bytes(4, "little"), expect=0)
        if wait:
            return self.wait()

    def wait(self):
        """Poll STATUS until the board is not busy; its last STATUS."""
        for _ in range(self.poll_limit):
            st = self.status()
            if not st.busy:
                self._evaluations = st.evaluations
                return st
        raise LinkError(f"{transport_name(self.transport)}: still busy after "
                        f"{self.poll_limit} STATUS polls")

    def read_results(self, start, count):
        """Results of particles start..start+count-1 of the last run: (ll, r, flags)."""
        parts = []
        for s in range(start, start + count, self.max_read):
            k = min(self.max_read, start + count - s)
            data = self.call(P.CMD_READ_RESULTS, s.to_bytes(4, "little") + k.to_bytes(4, "little"),
                             expect=k * self.result_bytes)
            parts.append(data)
        out = unpack_records(self.r_layout, b"".join(parts), count)
        return out["ll"], out["r"], out["flags"].astype(np.uint8)

    def read_summary(self):
        return Summary.parse(self.call(P.CMD_READ_SUMMARY))

    # -- the likelihood backend -------------------------------------------------------------
    def evaluate_regs(self, particle, meas_regs):
        """``FixedModel.evaluate_regs`` on the board: integer registers in, (ll, r, flags)."""
        n = _rows(particle, self.p_layout)
        if n == 0:
            return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.uint8)
        data = pack_records(self.p_layout, particle, n)
        if self.cache and self._board_records is not None:
            st = self.status()  # a board reset since the last call loses the store
            if st.evaluations != self._evaluations or st.busy:
                self.invalidate()
        self.set_measurement(meas_regs)
        pb = self.particle_bytes
        outs = []
        for s in range(0, n, self.capacity):
            k = min(self.capacity, n - s)
            self._load_bytes(data[s * pb:(s + k) * pb], 0, k, force=False)
            self.run(k)
            outs.append(self.read_results(0, k))
        return tuple(np.concatenate([o[i] for o in outs]) for i in range(3))

    def log_lik(self, kind, R_e, p_e, l, delta, c, meas, const):
        """``golden.model.likelihood.log_lik`` through the board: (log L, flags)."""
        from golden.fixed.datapath import prepare_measurement, prepare_particles
        from golden.fixed.formats import FORMATS
        regs = prepare_particles(kind, R_e, p_e, l, delta, c, self.general)
        ll, _, flags = self.evaluate_regs(regs, prepare_measurement(meas, const))
        return FORMATS["ll"].real(ll), flags

    def log_lik_sum(self, kind, R_e, p_e, l, delta, c, batch, const):
        """The resample-move's history sum: the host's bit-equal model (``FixedModel``)."""
        if not hasattr(self, "_host_model"):
            from golden.fixed.datapath import FixedModel
            self._host_model = FixedModel(self.noise, self.steps, self.general)
        return self._host_model.log_lik_sum(kind, R_e, p_e, l, delta, c, batch, const)

    def close(self):
        self.transport.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def transport_name(transport):
    return getattr(transport, "name", type(transport).__name__)


def _cmd_name(cmd):
    return P.CMD_NAMES.get(cmd, f"command {cmd:#04x}")


def _rows(regs, layout):
    for name in layout.members:
        if name not in regs:
            raise ValueError(f"particle register {name!r} is missing")
    shapes = {np.shape(regs[name]) for name in layout.members}
    if len(shapes) != 1 or len(next(iter(shapes))) != 1:
        raise ValueError(f"particle registers must be 1-D arrays of one length, not "
                         f"{sorted(shapes)}")
    return next(iter(shapes))[0]
