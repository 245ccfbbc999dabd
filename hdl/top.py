# amaranth: UnusedElaboratable=no
# (an engine or a board top built only for its figures, e.g. report_fields, never
# elaborates its datapath; the warning would only add noise)
"""The board's top level: the particle engine behind the host link.

``ParticleEngine`` is the whole accelerator without pins: a byte stream in (``rx``) and
out (``tx``) carrying the wire format of ``hdl/wire.py`` (frames, commands, status
codes, every record's layout), the framing of ``hdl/framing.py``, and the components
of ``hdl/engine/``: a particle store in block RAM (``ParticleStore``), a sequencer that
streams the stored particles through ``hdl.lane.Lanes`` at one beat (``lanes``
particles) per clock (``Sequencer``), a result store (``ResultCollector``), per-kind
summaries accumulated as the results come out (``Summaries``), the command state
machine (``Controller``) and the serialiser of its responses (``Responder``).
``SerialEngine`` puts it behind an 8N1 UART (``hdl/uart.py``); ``BoardTop`` /
``make_top`` connect that to the board's UART pins for ``hdl.build``.  The host's side
is ``quadpf/driver.py``.

On the fast lane (``build_lane(general=False)``) of ``golden/fixed/formats.py`` as it
stands a particle record is 24 bytes (191 bits: kind u4 at bit 0, the axis ax0..ax2
s21.19 (one column of R_e), pe0..pe2 s26.22, c, rad s23.22), a measurement 78 bytes
(617 bits) and a result 8 bytes (ll s24.10 at bit 0, r s26.22 at bit 24, flags u8 at
bit 50); STATUS reports the sizes and
a graph id, so a host built from other formats is caught.

Timing: a run of n particles takes about ``ceil(n / lanes) + latency + 9 + log2(lanes)``
clock cycles (the store's read and the summaries are pipelined too), far less than one
STATUS exchange over the UART.
"""
import math

from amaranth.hdl import EnableInserter, Module, Signal
from amaranth.lib import io, stream, wiring
from amaranth.lib.wiring import In, Out, connect, flipped

from golden.fixed.host import check_noise
from golden.fixed.lane import build_lane

from .engine import Controller, ParticleStore, Responder, ResultCollector, Sequencer, Summaries
from .engine.store import check_geometry
from .framing import FrameReceiver
from .lane import Lanes, table_signature
from .uart import UARTRx, UARTTx, uart_divisor
from .util import check_int, saturating_increment
from .wire import (
    FEATURE_GENERAL,
    N_FLAGS,
    N_KINDS,
    STATUS_BYTES,
    SUMMARY_BYTES,
    SUMMARY_KIND_BYTES,
    VERSION,
    CountLayout,
    StatusLayout,
    SummaryHeaderLayout,
    graph_id,
    link_particles_per_step,
    meas_layout,
    particle_layout,
    record_bytes,
    result_layout,
)

# VERSION, N_KINDS, N_FLAGS, the record sizes, record_bytes and graph_id are hdl.wire's,
# re-exported here
__all__ = ["VERSION", "DEFAULT_CAPACITY", "N_KINDS", "N_FLAGS", "STATUS_BYTES", "SUMMARY_BYTES",
           "SUMMARY_KIND_BYTES", "record_bytes", "graph_id", "ParticleEngine",
           "SerialEngine", "BOARD_LANE", "board_engine", "BoardTop", "make_top"]


class ParticleEngine(wiring.Component):
    """The accelerator behind a byte stream: commands in, responses out (``hdl.wire``).

    Parameters
    ----------
    graph : golden.fixed.dataflow.Graph
        The lane (``golden.fixed.lane.build_lane``).
    lanes : int, a power of two, 1..16
        Particles per beat; the stores are split into ``lanes`` memories (particle i
        in memory ``i % lanes`` at address ``i // lanes``), read together.
    capacity : int
        Particles stored; a multiple of ``lanes``, at most 2**24.
    max_payload : int
        The receiver's buffer (largest request payload); at least one particle record
        plus its start index, and the measurement record.
    timeout : int
        Idle cycles inside a frame that truncate it (``FrameReceiver``).
    digits : int
        Result bits per divider/square-root stage (``Lanes``).
    deep : bool
        ``Lanes``' deeper pipelining for timing (registered partial products and sums).
    freeze_idle : bool
        Clock-enable the datapath with ``busy``: it holds still between runs (it holds
        nothing then, so nothing observable changes).  That makes simulation about ten
        times faster outside runs; off by default for hardware, where the enable would
        reach every datapath register (the datapath's own enable is constant there).
    chain, ii : int
        ``Lanes``' operation chaining and initiation interval (a beat every ``ii``
        cycles, ``ii`` products a multiplier); 0 and 1 are the board's today.

    Members
    -------
    rx : In(stream.Signature(8))
        Request bytes (always ready).
    tx : Out(stream.Signature(8))
        Response bytes.
    line_errors : In(1)
        A pulse per line fault below the framing (UART framing error, overrun): counted.
    busy : Out(1)
        A run is in progress.
    """

    def __init__(self, graph, lanes=1, capacity=64, max_payload=256, timeout=64, *,
                 digits=2, deep=False, freeze_idle=False, chain=0, ii=1):
        check_geometry(lanes, capacity)
        self.graph, self.lanes, self.capacity = graph, lanes, capacity
        self.p_layout, self.m_layout = particle_layout(graph), meas_layout(graph)
        self.r_layout = result_layout(graph)
        if "kind" not in self.p_layout.members:
            raise ValueError("the graph has no particle input 'kind'")
        # the controller checks max_payload against the records and the arguments
        self.controller = Controller(self.p_layout, self.m_layout, self.r_layout, capacity,
                                     max_payload, table_signature(graph))
        check_int("timeout", timeout, 1)
        self.particle_bytes = self.controller.particle_bytes
        self.meas_bytes = self.controller.meas_bytes
        self.result_bytes = self.controller.result_bytes
        self.max_payload, self.timeout = max_payload, timeout
        self.max_read = self.controller.max_read
        self.max_response = max(max_payload, 1 + SUMMARY_BYTES, 1 + STATUS_BYTES)
        self.general = "invS" in graph.inputs
        self.graph_id = graph_id(graph)
        self.freeze_idle = bool(freeze_idle)
        self.digits, self.deep = digits, deep
        self.datapath = Lanes(graph, lanes, digits, deep, chain, ii)
        super().__init__({
            "rx": In(stream.Signature(8)),
            "tx": Out(stream.Signature(8)),
            "line_errors": In(1),
            "busy": Out(1),
        })

    @property
    def latency(self):
        """The datapath's latency in cycles (``Lanes.latency``)."""
        return self.datapath.latency

    def elaborate(self, platform):
        m = Module()
        L, cap = self.lanes, self.capacity
        pl, rl = self.p_layout, self.r_layout
        kw = pl["kind"].width

        m.submodules.receiver = fr = FrameReceiver(self.max_payload, self.timeout)
        m.submodules.controller = ctrl = self.controller
        m.submodules.store = store = ParticleStore(pl, L, cap)
        m.submodules.sequencer = seq = Sequencer(pl, L, cap)
        dp = self.datapath
        if self.freeze_idle:  # clocked while a run is in progress or a table entry is written
            awake = seq.busy | ctrl.table.en if hasattr(dp, "table") else seq.busy
            m.submodules.datapath = EnableInserter(awake)(dp)
        else:
            m.submodules.datapath = dp
        m.submodules.collector = col = ResultCollector(rl, kw, L, cap)
        m.submodules.summaries = summ = Summaries(rl, kw, L, cap)
        m.submodules.responder = resp = Responder(self.result_bytes, cap, self.max_read,
                                                  self.max_response)

        # requests: the receiver -> the controller -> the store, the run, the responder
        connect(m, flipped(self.rx), fr.i)
        connect(m, fr.frame, ctrl.frame)
        connect(m, fr.error, ctrl.error)
        m.d.comb += [fr.rd_addr.eq(ctrl.rd_addr), ctrl.rd_data.eq(fr.rd_data),
                     store.wr_index.eq(ctrl.wr_index), store.wr_data.eq(ctrl.wr_data),
                     store.wr_en.eq(ctrl.wr_en),
                     seq.start.eq(ctrl.run_start), seq.count.eq(ctrl.run_count),
                     col.start.eq(ctrl.run_start), summ.start.eq(ctrl.run_start),
                     ctrl.busy.eq(seq.busy), ctrl.last_count.eq(seq.run_count),
                     ctrl.header_sent.eq(resp.header_sent), self.busy.eq(seq.busy)]
        connect(m, ctrl.response, resp.request)

        # a run: the store -> the sequencer -> the datapath -> the collector -> summaries
        m.d.comb += [store.rd_addr.eq(seq.rd_addr), store.rd_en.eq(seq.rd_en),
                     seq.rd_data.eq(store.rd_data), dp.meas.eq(ctrl.meas),
                     store.kind_addr.eq(col.kind_addr), col.kind_data.eq(store.kind_data),
                     col.run_count.eq(seq.run_count), col.last_beat.eq(seq.last_beat),
                     summ.last.eq(col.done), seq.done.eq(summ.done)]  # ends with the summaries
        connect(m, seq.o, dp.i)
        if hasattr(dp, "table"):  # SET_TABLE writes the datapath's loadable table
            connect(m, ctrl.table, dp.table)
        connect(m, dp.o, col.i)
        connect(m, col.o, summ.i)

        # the response records, built through the wire layouts
        line_errs = Signal(16)
        saturating_increment(m, line_errs, self.line_errors)
        status = Signal(StatusLayout)
        m.d.comb += [
            status.version.eq(VERSION), status.lanes.eq(L),
            status.features.eq(FEATURE_GENERAL if self.general else 0),
            status.particle_bytes.eq(self.particle_bytes),
            status.meas_bytes.eq(self.meas_bytes), status.result_bytes.eq(self.result_bytes),
            status.max_payload.eq(self.max_payload), status.capacity.eq(cap),
            status.stored.eq(ctrl.stored), status.latency.eq(self.latency),
            status.busy.eq(seq.busy), status.reserved.eq(0), status.graph_id.eq(self.graph_id),
            status.evaluations.eq(seq.evaluations), status.rx_errors.eq(fr.errors),
            status.rx_dropped.eq(fr.dropped), status.rejected.eq(ctrl.rejected),
            status.line_errors.eq(line_errs)]
        count = Signal(CountLayout)
        head = Signal(SummaryHeaderLayout)
        m.d.comb += [count.stored.eq(ctrl.stored), head.run_count.eq(seq.run_count),
                     head.evaluations.eq(seq.evaluations),
                     resp.status.eq(status), resp.count.eq(count), resp.summary_head.eq(head),
                     resp.kinds.eq(summ.records),
                     col.rd_index.eq(resp.res_index), resp.res_data.eq(col.rd_data)]
        connect(m, resp.o, flipped(self.tx))
        return m


class SerialEngine(wiring.Component):
    """``engine`` behind an 8N1 UART (``UARTRx`` -> engine -> ``UARTTx``).

    Members
    -------
    rx_pin : In(1), init 1
    tx_pin : Out(1), init 1
    busy : Out(1)
    """

    def __init__(self, engine, divisor):
        self.engine, self.divisor = engine, divisor
        self._rx, self._tx = UARTRx(divisor), UARTTx(divisor)
        super().__init__({"rx_pin": In(1, init=1), "tx_pin": Out(1, init=1),
                          "busy": Out(1)})

    def elaborate(self, platform):
        m = Module()
        m.submodules.uart_rx = rx = self._rx
        m.submodules.uart_tx = tx = self._tx
        m.submodules.engine = eng = self.engine
        connect(m, rx.o, eng.rx)
        connect(m, eng.tx, tx.i)
        m.d.comb += [rx.rx.eq(self.rx_pin), self.tx_pin.eq(tx.tx), self.busy.eq(eng.busy),
                     eng.line_errors.eq(rx.framing_error | rx.overrun)]
        return m


# -- the board ---------------------------------------------------------------------------
DEFAULT_CAPACITY = 8192   # with two fast lanes of 24-byte records (40-byte ones: 4096 took 101 of the 208 DP16KD)
DEFAULT_MAX_PAYLOAD = 2044  # 4 + 85 records of 24 bytes; one 2k x 9 DP16KD
DEFAULT_BAUD = 115200
DEFAULT_LANES = 2         # make_top's (make bitstream's): 120 M evaluations/s at 60 MHz
DEFAULT_TIMEOUT_S = 0.02  # inter-byte timeout inside a frame (USB adapters pause)
BOARD_LANE = {"digits": 1, "deep": True}  # for timing: a result bit a divider or root stage, deep


def board_engine(board, graph=None, lanes=1, capacity=DEFAULT_CAPACITY, max_payload=DEFAULT_MAX_PAYLOAD,
                 baud=DEFAULT_BAUD, timeout_s=DEFAULT_TIMEOUT_S, chain=0, ii=1):
    """The ``ParticleEngine`` a ``BoardTop`` on ``board`` holds, and its UART's divisor
    at ``baud``: what a simulation of the board runs, without the pins around it. The
    lane is ``graph`` (default the closed forms) in ``BOARD_LANE``'s configuration."""
    graph = graph if graph is not None else build_lane(general=False)
    clock_hz = float(board.sync_hz)
    engine = ParticleEngine(graph, lanes, capacity, max_payload, timeout=max(1, round(timeout_s * clock_hz)),
                            chain=chain, ii=ii, **BOARD_LANE)
    return engine, uart_divisor(clock_hz, baud)


class BoardTop(wiring.Component):
    """``ParticleEngine`` on a board: its UART pins at ``baud``, a heartbeat LED.

    Defaults for the ULX3S-85F: the fast lane (plane, sphere, cylinder, no contact),
    one lane (``make_top`` gives DEFAULT_LANES), 8192 particles (the records, results,
    kinds and the receiver's buffer in DP16KD; the datapath's short delay lines map to
    distributed RAM).
    """

    def __init__(self, board, graph=None, lanes=1, capacity=DEFAULT_CAPACITY,
                 max_payload=DEFAULT_MAX_PAYLOAD, baud=DEFAULT_BAUD,
                 timeout_s=DEFAULT_TIMEOUT_S, chain=0, ii=1):
        self.board = board
        self.baud = baud
        self.clock_hz = float(board.sync_hz)
        self.engine, self.divisor = board_engine(board, graph, lanes, capacity, max_payload, baud,
                                                 timeout_s, chain, ii)
        self.graph = self.engine.graph
        super().__init__({})

    def report_fields(self):
        """The report hook of ``hdl.build``: throughput figures of this top."""
        e = self.engine
        ii = e.datapath.ii
        per_s = e.lanes * self.clock_hz / ii
        return {
            "design": "hdl.top.BoardTop (ParticleEngine over the UART)",
            "lanes": e.lanes,
            "particle_capacity": e.capacity,
            "initiation_interval": ii,
            "operation_chain": e.datapath.chain,
            "latency_cycles": e.latency,
            "clock_hz": self.clock_hz,
            "likelihood_evaluations_per_second": per_s,
            # the datapath's rate alone; through the UART, every step's records and
            # results (or, the particles kept on the board, the results alone) bound it
            "datapath_particles_at_100hz": int(min(e.capacity, per_s / 100)),
            "link_particles_at_100hz": link_particles_per_step(e.graph, self.baud, 100.0, e.max_payload,
                                                               e.capacity),
            "link_particles_at_100hz_stored": link_particles_per_step(e.graph, self.baud, 100.0, e.max_payload,
                                                                      e.capacity, send_particles=False),
            "general_quadrics": e.general,
            "general": e.general,
            "general_evaluations_per_second": per_s if e.general else 0.0,
            "bisection_steps": getattr(e.graph, "bisection_steps", 0),
            "graph_id": e.graph_id,
            "uart_baud": self.baud,
            "max_payload": e.max_payload,
        }

    def elaborate(self, platform):
        m = Module()
        uart = self.board.request(platform, "uart")
        m.submodules.rx_buf = rx = io.Buffer("i", uart.rx)
        m.submodules.tx_buf = tx = io.Buffer("o", uart.tx)
        m.submodules.link = link = SerialEngine(self.engine, self.divisor)
        m.d.comb += [link.rx_pin.eq(rx.i), tx.o.eq(link.tx_pin)]
        if "leds" in self.board.resources:
            leds = [io.Buffer("o", port) for port in self.board.request(platform, "leds")]
            for k, led in enumerate(leds):
                m.submodules[f"led{k}"] = led
            beat = Signal(max(1, round(math.log2(self.clock_hz))))
            m.d.sync += beat.eq(beat + 1)
            m.d.comb += [leds[-1].o.eq(beat[-1]), leds[0].o.eq(link.busy)]
        return m


def make_top(board, noise=None, lanes=None):
    """The ``hdl.build`` factory: ``BoardTop(board, lanes=lanes)`` with the defaults. The
    noise model is run-time data (the host loads it), so ``noise`` (``quadpf.bitstream
    --prior``) is only checked against the formats' ranges: the same design serves every
    prior."""
    if noise is not None:
        check_noise(noise)
    return BoardTop(board, lanes=DEFAULT_LANES if lanes is None else lanes)
