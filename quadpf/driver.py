"""The host's driver of the board (the commands of ``hdl/wire.py`` over
``quadpf/protocol.py`` frames) and its serial transport.

``Driver(transport)`` speaks the commands (``status``, ``load_particles``,
``set_measurement``, ``run``, ``read_results``, ``read_summary``) and serves as a
likelihood backend of the golden filter: ``log_lik`` and ``evaluate_regs`` have the
signatures of ``golden.fixed.model.FixedModel``'s and return the board's numbers (batches
larger than the board's store are split; loads and reads are cut to its maximum
payload).  ``log_lik_sum`` (the resample-move's history re-evaluation) is the host's
bit-equal NumPy model, as in the ``rtl`` backend.

Transports: ``SerialTransport(port, baud)`` over pyserial; any object with its
``write``/``read``/``discard_input``/``settle`` will do (the simulated board is
``sim.transport.SimTransport``).  Records are packed and unpacked through the layouts of
``hdl.wire`` (``pack_records``, ``unpack_records``, re-exported here).

Errors: the board's non-OK answers raise :class:`BoardError` (naming the command and
the status); a silent, garbled or unexpected response raises :class:`LinkError`.  Both
are ``OSError`` subclasses (:class:`DriverError`).
"""
from typing import NamedTuple

import numpy as np

from golden.model.backend import BackendBase
from hdl import wire as W
from hdl.wire import pack_record, pack_records, unpack_record, unpack_records

from . import protocol as P

__all__ = ["DriverError", "LinkError", "BoardError", "Status", "Summary", "pack_records",
           "unpack_records", "SerialTransport", "Driver"]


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
        if len(data) != W.STATUS_BYTES:
            raise LinkError(f"STATUS: {len(data)} data bytes, expected {W.STATUS_BYTES}")
        rec = unpack_record(W.StatusLayout, data)
        del rec["reserved"]
        return cls(**dict(rec, busy=bool(rec["busy"])))


class Summary(NamedTuple):
    """READ_SUMMARY: the last run's per-kind figures (index = kind code 0..15)."""
    run_count: int
    evaluations: int
    max_ll: np.ndarray      # (16,) int64, ll units (2**-10); -2**23 where count is 0
    count: np.ndarray       # (16,) particles of each kind
    flag_count: np.ndarray  # (16, 4): particles with flag bit 0..3 set

    @classmethod
    def parse(cls, data):
        if len(data) != W.SUMMARY_BYTES:
            raise LinkError(f"READ_SUMMARY: {len(data)} data bytes, expected {W.SUMMARY_BYTES}")
        head = unpack_record(W.SummaryHeaderLayout, data[:W.SUMMARY_HEADER_BYTES])
        kinds = unpack_records(W.SummaryKindLayout, data[W.SUMMARY_HEADER_BYTES:], W.N_KINDS)
        return cls(head["run_count"], head["evaluations"], kinds["max_ll"], kinds["count"],
                   kinds["flag_count"])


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


# -- the driver -------------------------------------------------------------------------------
class Driver(BackendBase):
    """The board's commands and a likelihood backend on top of them.

    Parameters
    ----------
    transport : SerialTransport, sim.transport.SimTransport or alike
        ``write(bytes)``, ``read(n) -> bytes`` (fewer on a timeout), ``discard_input()``.
    noise :
        The noise model: run-time data, loaded into the board (``set_noise``: its cone
        table; its constants travel in each measurement). Default ``Noise()``.
    steps, general :
        The lane the board was built with (``golden.fixed.lane.build_lane``; general
        None: the board's, from its features); checked against the board's graph id
        when ``check`` is true.
    cache : bool
        Remember the particle records on the board and send only those that changed.
    poll_limit : int
        STATUS polls after a RUN before giving up on its completion.
    """
    name = "board"

    def __init__(self, transport, noise=None, steps=None, general=None, *, check=True,
                 cache=True, poll_limit=10000):
        from golden.fixed.formats import BISECTION_STEPS
        from golden.fixed.lane import build_lane
        from golden.model.prior import Noise
        self.transport = transport
        self.poll_limit = poll_limit
        self.frames = 0  # requests sent
        st = self.status()
        self.steps = steps if steps is not None else BISECTION_STEPS
        self.general = bool(st.features & W.FEATURE_GENERAL) if general is None else bool(general)
        self.graph = build_lane(self.steps, self.general)
        self.p_layout = W.particle_layout(self.graph)
        self.m_layout = W.meas_layout(self.graph)
        self.r_layout = W.result_layout(self.graph)
        self.particle_bytes = W.record_bytes(self.p_layout)
        self.meas_bytes = W.record_bytes(self.m_layout)
        self.result_bytes = W.record_bytes(self.r_layout)
        self.cache = cache
        if check:
            mine = W.graph_id(self.graph)
            sizes = (self.particle_bytes, self.meas_bytes, self.result_bytes)
            theirs = (st.particle_bytes, st.meas_bytes, st.result_bytes)
            if st.graph_id != mine or sizes != theirs:
                raise LinkError(
                    f"{transport_name(transport)}: the board's datapath (graph id "
                    f"{st.graph_id:#010x}, records {theirs}) is not this driver's "
                    f"({mine:#010x}, {sizes}; general={self.general}): build the board "
                    f"and the driver from the same lane")
        self.capacity, self.lanes, self.max_payload = st.capacity, st.lanes, st.max_payload
        self.max_load = (self.max_payload - W.LOAD_HEADER_BYTES) // self.particle_bytes
        self.max_read = (self.max_payload - 1) // self.result_bytes
        if self.max_load < 1 or self.max_read < 1:
            raise LinkError(f"the board's max_payload ({self.max_payload}) is too small")
        self._evaluations = st.evaluations
        self.invalidate()
        self.set_noise(noise if noise is not None else Noise())

    def set_noise(self, noise):
        """Make ``noise`` the board's noise model: its cone table over SET_TABLE (the
        constants 1/sigma go with each measurement). A noise model outside the formats'
        ranges is refused (``golden.fixed.host.DatapathInputError``) before anything
        is sent."""
        from golden.fixed.host import cone_table
        table = cone_table(noise)
        layout = W.table_entry_layout(self.graph)
        per = (self.max_payload - W.LOAD_HEADER_BYTES) // W.record_bytes(layout)
        for s in range(0, table.size, per):
            chunk = table[s:s + per]
            payload = (pack_record(W.LoadHeaderLayout, {"start": s})
                       + pack_records(layout, {"value": chunk}, chunk.size))
            self.call(P.CMD_SET_TABLE, payload, expect=0)
        self.noise = noise
        self._host_model = None

    def check_kinds(self, prior):
        """A LinkError naming the objects of ``prior`` whose kinds this board's lane does
        not carry (a general quadric on the closed-form configuration)."""
        from golden.fixed.lane import general_objects
        if self.general:
            return
        bad = [f"{o.name} ({o.kind})" for o in general_objects(prior)]
        if bad:
            raise LinkError(f"{transport_name(self.transport)}: the board's lane is the closed-form "
                            f"one (plane, sphere, cylinder) and cannot evaluate {', '.join(bad)}: "
                            f"use another backend (fixed, rtl); no board configuration carries "
                            f"the general quadrics yet")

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
        """Store particles (a dict of int arrays, ``golden.fixed.host.prepare_particles``'s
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
            payload = pack_record(W.LoadHeaderLayout, {"start": start + i}) + data[i * pb:j * pb]
            stored = unpack_record(W.CountLayout, self.call(
                P.CMD_LOAD_PARTICLES, payload, expect=W.record_bytes(W.CountLayout)))["stored"]
            if self.cache:
                self._board_records[start + i:start + j] = recs[i:j]
                self._board_known[start + i:start + j] = True
            i = j
        return stored

    def set_measurement(self, meas_regs):
        """Set the measurement registers (``golden.fixed.host.prepare_measurement``)."""
        missing = [k for k in self.m_layout.members if k not in meas_regs]
        if missing:
            raise ValueError(f"measurement registers {missing} are missing")
        cols = {k: int(meas_regs[k]) for k in self.m_layout.members}
        self.call(P.CMD_SET_MEASUREMENT, pack_records(self.m_layout, cols, 1), expect=0)

    def run(self, count, wait=True):
        """Evaluate particles 0..count-1; with ``wait``, poll STATUS until done."""
        self.call(P.CMD_RUN, pack_record(W.RunArgsLayout, {"count": int(count)}), expect=0)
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
            args = pack_record(W.ReadArgsLayout, {"start": s, "count": k})
            data = self.call(P.CMD_READ_RESULTS, args, expect=k * self.result_bytes)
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

    def log_lik(self, geometry, meas, const):
        """``golden.model.likelihood.log_lik`` through the board: (log L, flags)."""
        from golden.fixed.formats import FORMATS
        from golden.fixed.host import prepare
        ll, _, flags = self.evaluate_regs(*prepare(*geometry, meas, const, self.general))
        return FORMATS["ll"].real(ll), flags

    def log_lik_sum(self, geometry, batch, const):
        """The resample-move's history sum: the host's bit-equal model (``FixedModel``)."""
        if self._host_model is None:
            from golden.fixed.model import FixedModel
            self._host_model = FixedModel(self.noise, self.steps, self.general)
        return self._host_model.log_lik_sum(geometry, batch, const)

    def close(self):
        self.transport.close()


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
