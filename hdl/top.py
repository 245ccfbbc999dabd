# amaranth: UnusedElaboratable=no
# (an engine or a board top built only for its figures, e.g. report_fields, never
# elaborates its datapath; the warning would only add noise)
"""The board's top level: the particle engine behind the host link.

``ParticleEngine`` is the whole accelerator without pins: a byte stream in (``rx``) and
out (``tx``), the framing of ``hdl/framing.py`` (format and status codes:
``quadpf/protocol.py``), a particle store in block RAM, the measurement registers, a
sequencer that streams the stored particles through ``hdl.lane.Lanes`` at one beat
(``lanes`` particles) per clock, a result store and per-kind summaries accumulated as
the results come out.  ``SerialEngine`` puts it behind an 8N1 UART (``hdl/uart.py``);
``BoardTop`` / ``make_top`` connect that to the board's UART pins for ``hdl.build``.
The host's side is ``quadpf/driver.py``.

Records
-------
Particles, the measurement and results travel as their Amaranth layouts
(``hdl.lane.particle_layout``, ``meas_layout``, ``result_layout`` of the lane graph)
*packed*: the layout's bits (field by field in declaration order, each field two's
complement at its offset, the first field at bit 0) as one little-endian integer of
``ceil(size / 8)`` bytes, the pad bits at the top zero (ignored on input).  For the
fast lane (``build_lane(general=False)``) of ``golden/fixed/formats.py`` as it stands that is
45 bytes per particle (359 bits: kind u4 at bit 0, R00..R22 s25.23, pe0..pe2, c, rad
s26.22), 74 bytes per measurement (587 bits) and 8 bytes per result (ll s24.10 at bit
0, r s26.22 at bit 24, flags u8 at bit 50); STATUS reports the sizes and a graph id,
so a host built from other formats is caught.  Everything else is little-endian
integers.  ``quadpf.driver.pack_records`` and
``unpack_records`` implement this packing for the host.

Commands
--------
Request payloads and the data after the status byte of an OK response.  Checks run in
the order given; the first that fails is the status of the response, and a rejected
frame changes nothing (BUSY: a run is in progress).  ``P``, ``M``, ``R`` are the
particle, measurement and result record sizes (45, 74, 8 on the fast lane).

====  ==================  ==========================  =================================  ===============================================
cmd   name                request payload             response data (OK)                 checks (status)
====  ==================  ==========================  =================================  ===============================================
0x01  STATUS              (none)                      status record (40 bytes, below)    len = 0 (BAD_LENGTH); answered while busy too
0x02  LOAD_PARTICLES      start u32, k >= 1 particle  stored u32 (particles stored:      len = 4 + k P (BAD_LENGTH); not busy (BUSY);
                          records (k P bytes)         the highest loaded index + 1)      start + k <= capacity (BAD_ARGUMENT)
0x03  SET_MEASUREMENT     measurement record (M)      (none)                             len = M (BAD_LENGTH); not busy (BUSY)
0x04  RUN                 count u32                   (none); the run starts, the        len = 4 (BAD_LENGTH); not busy (BUSY);
                                                      response comes at once: poll        1 <= count <= stored (BAD_ARGUMENT)
                                                      STATUS until busy = 0
0x05  READ_RESULTS        start u32, count u32        count result records (R each) of   len = 8 (BAD_LENGTH); not busy (BUSY);
                                                      particles start .. start+count-1   1 <= count <= (max_payload - 1) // R and
                                                      of the last run                    start + count <= last run's count (BAD_ARGUMENT)
0x06  READ_SUMMARY        (none)                      summary (396 bytes, below)         len = 0 (BAD_LENGTH); not busy (BUSY)
====  ==================  ==========================  =================================  ===============================================

Any other cmd: UNKNOWN_CMD.  A response's cmd is the request's ``cmd | 0x80`` (0xFF for
a request cmd above 0x7E).  A frame the receiver rejects (bad CRC, ``len`` above
``max_payload``, truncated: ``hdl.framing.FrameReceiver``) is answered with cmd 0xFF
and the one-byte payload [status] and never executed.

Status record (STATUS; offsets in bytes):

======  =======  ===============================================================
offset  type     field
======  =======  ===============================================================
0       u8       protocol version (1)
1       u8       lanes
2       u8       features: bit 0 the general-quadric (bisection) lane
3       u8       particle record bytes P
4       u8       measurement record bytes M
5       u8       result record bytes R
6       u16      max_payload (the largest request payload accepted)
8       u32      capacity (particles the store holds)
12      u32      stored (particles loaded: the highest loaded index + 1)
16      u16      latency (datapath cycles from a particle to its result)
18      u8       busy (1 while a run is in progress)
19      u8       reserved (0)
20      u32      graph id (``graph_id``: CRC-32 of the lane graph, LUT included)
24      u64      evaluations since reset (particles evaluated by completed runs)
32      u16      receiver faults (bad CRC, bad length, truncated; saturating)
34      u16      bytes dropped while a frame was pending (saturating)
36      u16      requests rejected by the engine (any non-OK status; saturating)
38      u16      line errors (UART framing errors and overruns; saturating)
======  =======  ===============================================================

Summary (READ_SUMMARY) of the last run: ``run_count u32``, ``evaluations u64`` (as in
STATUS), then for each kind code 0..15 (15: no contact) a 24-byte record
``max_ll i32`` (the largest ll of the particles of that kind, in ll's units of 2**-10;
-2**23 when there are none), ``count u32`` (particles of that kind), and the counts of
the particles with flag bit 0 (degenerate), 1 (overflow), 2 (far) and 3 (unsupported)
set, ``u32`` each.  Padding particles (the last beat's unused lanes) count nowhere.

Timing: a run of n particles takes about ``ceil(n / lanes) + latency + 6`` clock cycles,
far less than one STATUS exchange over the UART.
"""
import math
import zlib

from amaranth.hdl import (Array, Cat, Const, EnableInserter, Module, Mux, Signal, signed,
                          unsigned)
from amaranth.lib import io, stream, wiring
from amaranth.lib.memory import Memory
from amaranth.lib.wiring import In, Out, connect, flipped

from golden.fixed.datapath import KIND_NONE, build_lane
from golden.model.prior import Noise
from quadpf import protocol as P

from .framing import FrameReceiver, FrameTransmitter, _check_int
from .lane import Lanes, meas_layout, particle_layout, result_layout
from .uart import UARTRx, UARTTx, uart_divisor

__all__ = ["VERSION", "DEFAULT_CAPACITY", "N_KINDS", "N_FLAGS", "STATUS_BYTES", "SUMMARY_BYTES",
           "SUMMARY_KIND_BYTES", "record_bytes", "graph_id", "ParticleEngine",
           "SerialEngine", "BoardTop", "make_top"]

VERSION = 1
N_KINDS = 16           # kind codes 0..15 (15: no contact)
N_FLAGS = 4            # flag bits counted per kind: degenerate, overflow, far, unsupported
STATUS_BYTES = 40
SUMMARY_HEADER_BYTES = 12
SUMMARY_KIND_BYTES = 24
SUMMARY_BYTES = SUMMARY_HEADER_BYTES + N_KINDS * SUMMARY_KIND_BYTES
LOAD_HEADER_BYTES = 4  # start u32

# response data sources
_SRC_NONE, _SRC_STATUS, _SRC_COUNT, _SRC_SUMMARY, _SRC_RESULTS = range(5)


def record_bytes(layout):
    """Bytes of one packed record of ``layout`` (its bits rounded up to bytes)."""
    return -(-layout.size // 8)


def graph_id(graph):
    """CRC-32 of a canonical description of ``graph`` (every node's operation, format,
    operands, guard and attributes, the LUT contents included; the outputs): the host
    checks it against the board's to know both evaluate the same datapath."""
    def attr(v):
        return repr(v.tolist() if hasattr(v, "tolist") else v)
    lines = []
    for n in graph.nodes:
        attrs = ",".join(f"{k}={attr(n.attrs[k])}" for k in sorted(n.attrs))
        guard = -1 if n.guard is None else n.guard.index
        lines.append(f"{n.index}:{n.op}:{n.fmt!r}:{[a.index for a in n.args]}:{guard}:"
                     f"{n.name}:{int(n.saturates)}:{attrs}")
    for name, n in graph.outputs.items():
        lines.append(f"out:{name}:{n.index}")
    return zlib.crc32("\n".join(lines).encode())




def _u(value, width):
    """``value`` zero-extended (or truncated) to ``width`` bits."""
    n = len(value)
    return value[:width] if n >= width else Cat(value, Const(0, width - n))


def _sat_inc(m, counter, cond=None):
    top = (1 << len(counter)) - 1
    with m.If((counter != top) if cond is None else (cond & (counter != top))):
        m.d.sync += counter.eq(counter + 1)


class ParticleEngine(wiring.Component):
    """The accelerator behind a byte stream: commands in, responses out (module docstring).

    Parameters
    ----------
    graph : golden.fixed.dataflow.Graph
        The lane (``golden.fixed.datapath.build_lane``).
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
                 digits=2, deep=False, freeze_idle=False):
        _check_int("lanes", lanes, 1, 16)
        if lanes & (lanes - 1):
            raise ValueError(f"lanes must be a power of two, not {lanes}")
        _check_int("capacity", capacity, lanes, 1 << 24)
        if capacity % lanes:
            raise ValueError(f"capacity ({capacity}) must be a multiple of lanes ({lanes})")
        self.graph, self.lanes, self.capacity = graph, lanes, capacity
        self.p_layout, self.m_layout = particle_layout(graph), meas_layout(graph)
        self.r_layout = result_layout(graph)
        self.particle_bytes = record_bytes(self.p_layout)
        self.meas_bytes = record_bytes(self.m_layout)
        self.result_bytes = record_bytes(self.r_layout)
        need = max(LOAD_HEADER_BYTES + self.particle_bytes, self.meas_bytes,
                   1 + self.result_bytes)
        _check_int("max_payload", max_payload, need, P.MAX_PAYLOAD)
        _check_int("timeout", timeout, 1)
        if "kind" not in self.p_layout.members:
            raise ValueError("the graph has no particle input 'kind'")
        self.max_payload, self.timeout = max_payload, timeout
        self.max_read = (max_payload - 1) // self.result_bytes
        self.max_response = max(max_payload, 1 + SUMMARY_BYTES, 1 + STATUS_BYTES)
        self.general = "invS" in graph.inputs
        self.graph_id = graph_id(graph)
        self.freeze_idle = bool(freeze_idle)
        self.datapath = Lanes(graph, lanes, digits, deep)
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
        L = self.lanes
        lg = L.bit_length() - 1
        depth = self.capacity // L
        pl, rl = self.p_layout, self.r_layout
        PW, MW, RW = pl.size, self.m_layout.size, rl.size
        PB, MB, RB = self.particle_bytes, self.meas_bytes, self.result_bytes
        kf = pl["kind"]
        koff, kw = kf.offset, kf.width
        llf, flf = rl["ll"], rl["flags"]
        llw = llf.width
        cap = self.capacity

        m.submodules.receiver = fr = FrameReceiver(self.max_payload, self.timeout)
        m.submodules.transmitter = ft = FrameTransmitter(self.max_response)
        dp = self.datapath
        m.submodules.datapath = EnableInserter(self.busy)(dp) if self.freeze_idle else dp
        connect(m, flipped(self.rx), fr.i)
        # a register between the transmitter and the byte sink: no combinational path
        # either way (a byte each two cycles at most; the UART takes 10 bit times)
        m.d.comb += ft.o.ready.eq(~self.tx.valid)
        with m.If(self.tx.valid & self.tx.ready):
            m.d.sync += self.tx.valid.eq(0)
        with m.If(ft.o.valid & ~self.tx.valid):
            m.d.sync += [self.tx.valid.eq(1), self.tx.payload.eq(ft.o.payload)]

        # -- stores: one memory per lane --------------------------------------------
        pmem, kmem, rmem = [], [], []
        for j in range(L):
            pmem.append(Memory(shape=unsigned(PW), depth=depth, init=[]))
            kmem.append(Memory(shape=unsigned(kw), depth=depth, init=[]))
            rmem.append(Memory(shape=unsigned(RW), depth=depth, init=[]))
            m.submodules[f"particles{j}"] = pmem[j]
            m.submodules[f"kinds{j}"] = kmem[j]
            m.submodules[f"results{j}"] = rmem[j]
        p_wr = [x.write_port() for x in pmem]
        p_rd = [x.read_port() for x in pmem]
        k_wr = [x.write_port() for x in kmem]
        k_rd = [x.read_port() for x in kmem]
        r_wr = [x.write_port() for x in rmem]
        r_rd = [x.read_port() for x in rmem]

        # -- state ---------------------------------------------------------------------
        busy = self.busy
        stored = Signal(range(cap + 1))       # highest loaded index + 1
        run_count = Signal(range(cap + 1))    # particles of the current / last run
        beats = Signal(range(depth + 1))
        evaluations = Signal(48)
        rejected = Signal(16)
        line_errs = Signal(16)
        meas_sr = Signal(8 * MB, reset_less=True)  # data registers: no reset (fan-out)
        run_start = Signal()                  # pulse (a register): a RUN was accepted
        run_args = Signal(range(cap + 1))     # its count, taken with run_start
        last_beat = Signal(range(depth))      # beats - 1, kept for the end test
        m.d.comb += dp.meas.eq(meas_sr[:MW])
        _sat_inc(m, line_errs, self.line_errors)

        # -- summaries (of the last run) ------------------------------------------------
        cnt = [Signal(range(cap + 1), name=f"count_k{k}") for k in range(N_KINDS)]
        fcnt = [[Signal(range(cap + 1), name=f"flag{b}_k{k}") for b in range(N_FLAGS)]
                for k in range(N_KINDS)]
        ll_min = -(1 << (llw - 1))
        mx = [Signal(signed(llw), init=ll_min, name=f"max_ll_k{k}") for k in range(N_KINDS)]

        # -- sequencer: memories -> register -> datapath ----------------------------------
        ib = Signal(range(depth + 1))        # beats issued
        advance = Signal()
        issuing = Signal()
        a_valid = Signal()
        a_pad = Signal(L)
        i_bits = Signal(L * PW, reset_less=True)  # data only: the reset fans out less
        m.d.comb += [advance.eq(~dp.i.valid | dp.i.ready),
                     issuing.eq(busy & (ib < beats)),
                     dp.i.payload.eq(i_bits)]
        for j in range(L):
            m.d.comb += [p_rd[j].addr.eq(ib), p_rd[j].en.eq(advance)]
        padded = []
        for j in range(L):
            rec = p_rd[j].data
            kind = Mux(a_pad[j], KIND_NONE, rec[koff:koff + kw])
            padded.append(Cat(rec[:koff], kind, rec[koff + kw:]))
        with m.If(run_start):
            m.d.sync += ib.eq(0)
        with m.Elif(advance):
            m.d.sync += [a_valid.eq(issuing), dp.i.valid.eq(a_valid), i_bits.eq(Cat(*padded)),
                         a_pad.eq(Cat(*[Cat(Const(j, lg), ib) >= run_count if lg else
                                        Const(0, 1) for j in range(L)]))]
            with m.If(issuing):
                m.d.sync += ib.eq(ib + 1)

        # -- results: datapath -> stage 1 (kind read) -> stage 2 -> stores, summaries ----
        ob = Signal(range(depth))
        s1_valid, s2_valid = Signal(), Signal()
        s1_res, s2_res = Signal(L * RW, reset_less=True), Signal(L * RW, reset_less=True)
        s1_beat, s2_beat = Signal(range(depth)), Signal(range(depth))
        s2_kind = Signal(L * kw)
        s2_ok = Signal(L)
        m.d.comb += dp.o.ready.eq(1)
        for j in range(L):
            m.d.comb += [k_rd[j].addr.eq(ob), k_rd[j].en.eq(1)]
        m.d.sync += [s1_valid.eq(dp.o.valid), s2_valid.eq(s1_valid), s2_res.eq(s1_res),
                     s2_beat.eq(s1_beat), s2_kind.eq(Cat(*[k.data for k in k_rd])),
                     s2_ok.eq(Cat(*[(Cat(Const(j, lg), s1_beat) if lg else s1_beat)
                                    < run_count for j in range(L)]))]
        with m.If(run_start):
            m.d.sync += ob.eq(0)
        with m.Elif(dp.o.valid):
            m.d.sync += [s1_res.eq(dp.o.payload.as_value()), s1_beat.eq(ob), ob.eq(ob + 1)]
        for j in range(L):
            m.d.comb += [r_wr[j].addr.eq(s2_beat), r_wr[j].data.eq(s2_res[j * RW:(j + 1) * RW]),
                         r_wr[j].en.eq(s2_valid & s2_ok[j])]
        with m.If(s2_valid & (s2_beat == last_beat)):
            m.d.sync += [busy.eq(0), evaluations.eq(evaluations + run_count)]
        # the run starts a cycle after its check (every control path a register)
        m.d.sync += run_start.eq(0)
        with m.If(run_start):
            beats_new = (run_args + (L - 1)) >> lg
            m.d.sync += [busy.eq(1), run_count.eq(run_args), beats.eq(beats_new),
                         last_beat.eq(beats_new - 1)]

        lane_ll = [s2_res[j * RW + llf.offset:j * RW + llf.offset + llw].as_signed()
                   for j in range(L)]
        lane_fl = [s2_res[j * RW + flf.offset:j * RW + flf.offset + N_FLAGS] for j in range(L)]
        lane_kind = [s2_kind[j * kw:(j + 1) * kw] for j in range(L)]
        with m.If(run_start):
            for k in range(N_KINDS):
                m.d.sync += [cnt[k].eq(0), mx[k].eq(ll_min)]
                m.d.sync += [c.eq(0) for c in fcnt[k]]
        with m.Elif(s2_valid):
            for k in range(N_KINDS):
                hits = [s2_ok[j] & (lane_kind[j] == k) for j in range(L)]
                m.d.sync += cnt[k].eq(cnt[k] + sum(hits))
                for b in range(N_FLAGS):
                    m.d.sync += fcnt[k][b].eq(fcnt[k][b] + sum(h & f[b] for h, f in
                                                              zip(hits, lane_fl)))
                best = mx[k]
                for j in range(L):
                    best = Mux(hits[j] & (lane_ll[j] > best), lane_ll[j], best)
                m.d.sync += mx[k].eq(best)

        # -- the command controller -----------------------------------------------------
        cmd, length = Signal(8), Signal(16)
        len_is = Signal(5)  # the request's len: 0, 4, 8, M, >= 4 + P (registered tests)
        resp_cmd, status = Signal(8), Signal(8)
        src = Signal(range(5))
        data_len = Signal(16)
        take_frame = Signal()
        args = Signal(64, reset_less=True)
        bad = Signal()                        # a CHECK state's verdict, for its GO state
        max_k = (self.max_payload - LOAD_HEADER_BYTES) // PB
        nrec = Signal(range(max_k + 2))
        rem = Signal(16)
        load_end = Signal(33)
        widx = Signal(range(cap + 1))
        bcnt = Signal(range(PB))
        rec_buf = Signal(8 * PB, reset_less=True)
        rec_sr = Signal(8 * max(STATUS_BYTES, SUMMARY_KIND_BYTES, RB, 4), reset_less=True)
        rec_bytes = Signal(range(STATUS_BYTES + 1))
        byte_i = Signal(range(STATUS_BYTES + 1))
        rec_i = Signal(range(max(cap, N_KINDS + 1) + 1))
        recs_left = Signal(range(max(self.max_read, N_KINDS + 1) + 1))
        # the payload reader: address ra issued, its byte arrives the next cycle (rv)
        ra, rend = Signal(range(self.max_payload + 1)), Signal(range(self.max_payload + 1))
        rv = Signal()
        byte = fr.rd_data
        last_byte = Signal()
        m.d.comb += [fr.rd_addr.eq(ra), last_byte.eq(rv & (ra == rend))]

        def start_read(first, end):
            m.d.sync += [ra.eq(first), rend.eq(end), rv.eq(0)]

        def reader():
            """In a reading state: issue the next address; True-ish ``rv``: a byte."""
            m.d.sync += rv.eq(ra < rend)
            with m.If(ra < rend):
                m.d.sync += ra.eq(ra + 1)

        def respond(code, source=_SRC_NONE, nbytes=0, records=1):
            m.d.sync += [status.eq(code), src.eq(source), data_len.eq(nbytes)]
            if source in (_SRC_STATUS, _SRC_COUNT, _SRC_SUMMARY):
                m.d.sync += [rec_i.eq(0), recs_left.eq(records)]
            m.next = "RESP_HDR"

        full_rec = Cat(rec_buf[8:], byte)
        write_now = Signal()
        for j in range(L):
            bank = (widx[:lg] == j) if lg else Const(1, 1)
            m.d.comb += [p_wr[j].addr.eq(widx[lg:]), p_wr[j].data.eq(full_rec[:PW]),
                         p_wr[j].en.eq(write_now & bank),
                         k_wr[j].addr.eq(widx[lg:]), k_wr[j].data.eq(full_rec[koff:koff + kw]),
                         k_wr[j].en.eq(write_now & bank),
                         r_rd[j].addr.eq(rec_i[lg:]), r_rd[j].en.eq(1)]

        # response records
        def sext32(v):
            return Cat(v, v[-1].replicate(32 - len(v)))
        status_rec = Cat(
            Const(VERSION, 8), Const(L, 8), Const(int(self.general), 8), Const(PB, 8),
            Const(MB, 8), Const(RB, 8), Const(self.max_payload, 16), Const(cap, 32),
            _u(stored, 32), Const(self.latency, 16), _u(busy, 8), Const(0, 8),
            Const(self.graph_id, 32), _u(evaluations, 64), _u(fr.errors, 16),
            _u(fr.dropped, 16), rejected, line_errs)
        assert len(status_rec) == 8 * STATUS_BYTES
        summary_head = Cat(_u(run_count, 32), _u(evaluations, 64))
        assert len(summary_head) == 8 * SUMMARY_HEADER_BYTES
        kind_recs = [Cat(sext32(mx[k]), _u(cnt[k], 32), *[_u(c, 32) for c in fcnt[k]])
                     for k in range(N_KINDS)]
        assert all(len(r) == 8 * SUMMARY_KIND_BYTES for r in kind_recs)
        kind_array = Array(kind_recs)
        ksel = Signal(8 * SUMMARY_KIND_BYTES, reset_less=True)
        first = Signal()
        kidx = Signal(4)
        ok = P.STATUS_OK

        with m.FSM(name="ctrl"):
            with m.State("IDLE"):
                with m.If(fr.error.valid):
                    m.d.comb += fr.error.ready.eq(1)
                    m.d.sync += [resp_cmd.eq(P.ERROR_CMD), status.eq(fr.error.payload),
                                 src.eq(_SRC_NONE), data_len.eq(0), take_frame.eq(0)]
                    m.next = "RESP_HDR"
                with m.Elif(fr.frame.valid):
                    flen = fr.frame.payload.len
                    m.d.sync += [cmd.eq(fr.frame.payload.cmd), length.eq(flen),
                                 take_frame.eq(1),
                                 len_is.eq(Cat(flen == 0, flen == 4, flen == 8, flen == MB,
                                               flen >= LOAD_HEADER_BYTES + PB))]
                    m.next = "DECODE"

            with m.State("DECODE"):
                m.d.sync += resp_cmd.eq(Mux(cmd < 0x7F, cmd | P.RESPONSE_FLAG, P.ERROR_CMD))
                with m.Switch(cmd):
                    with m.Case(P.CMD_STATUS):
                        with m.If(~len_is[0]):
                            respond(P.STATUS_BAD_LENGTH)
                        with m.Else():
                            respond(ok, _SRC_STATUS, STATUS_BYTES)
                    with m.Case(P.CMD_LOAD_PARTICLES):
                        with m.If(~len_is[4]):
                            respond(P.STATUS_BAD_LENGTH)
                        with m.Else():
                            m.d.sync += [rem.eq(length - LOAD_HEADER_BYTES), nrec.eq(0)]
                            m.next = "LOAD_COUNT"
                    with m.Case(P.CMD_SET_MEASUREMENT):
                        with m.If(~len_is[3]):
                            respond(P.STATUS_BAD_LENGTH)
                        with m.Elif(busy):
                            respond(P.STATUS_BUSY)
                        with m.Else():
                            start_read(0, MB)
                            m.next = "MEAS_READ"
                    with m.Case(P.CMD_RUN):
                        with m.If(~len_is[1]):
                            respond(P.STATUS_BAD_LENGTH)
                        with m.Elif(busy):
                            respond(P.STATUS_BUSY)
                        with m.Else():
                            start_read(0, 4)
                            m.next = "RUN_ARGS"
                    with m.Case(P.CMD_READ_RESULTS):
                        with m.If(~len_is[2]):
                            respond(P.STATUS_BAD_LENGTH)
                        with m.Elif(busy):
                            respond(P.STATUS_BUSY)
                        with m.Else():
                            start_read(0, 8)
                            m.next = "READ_ARGS"
                    with m.Case(P.CMD_READ_SUMMARY):
                        with m.If(~len_is[0]):
                            respond(P.STATUS_BAD_LENGTH)
                        with m.Elif(busy):
                            respond(P.STATUS_BUSY)
                        with m.Else():
                            respond(ok, _SRC_SUMMARY, SUMMARY_BYTES, N_KINDS + 1)
                    with m.Default():
                        respond(P.STATUS_UNKNOWN_CMD)

            # LOAD_PARTICLES: k = (len - 4) / P by subtraction, then start, then records
            with m.State("LOAD_COUNT"):
                with m.If(rem >= PB):
                    m.d.sync += [rem.eq(rem - PB), nrec.eq(nrec + 1)]
                with m.Elif(rem != 0):
                    respond(P.STATUS_BAD_LENGTH)
                with m.Elif(busy):
                    respond(P.STATUS_BUSY)
                with m.Else():
                    start_read(0, LOAD_HEADER_BYTES)
                    m.next = "LOAD_ARGS"

            def args_state(state, next_state):
                with m.State(state):
                    reader()
                    with m.If(rv):
                        m.d.sync += args.eq(Cat(args[8:], byte))
                    with m.If(last_byte):
                        m.next = next_state

            args_state("LOAD_ARGS", "LOAD_CHECK")
            with m.State("LOAD_CHECK"):
                start = args[32:]
                m.d.sync += [load_end.eq(start + nrec), widx.eq(start), bcnt.eq(0)]
                m.next = "LOAD_GO"
            with m.State("LOAD_GO"):
                with m.If(load_end > cap):
                    respond(P.STATUS_BAD_ARGUMENT)
                with m.Else():
                    start_read(LOAD_HEADER_BYTES, length)
                    m.next = "LOAD_WRITE"
            with m.State("LOAD_WRITE"):
                reader()
                with m.If(rv):
                    m.d.sync += rec_buf.eq(full_rec)
                    with m.If(bcnt == PB - 1):
                        m.d.comb += write_now.eq(1)
                        m.d.sync += [bcnt.eq(0), widx.eq(widx + 1)]
                    with m.Else():
                        m.d.sync += bcnt.eq(bcnt + 1)
                with m.If(last_byte):
                    with m.If(load_end > stored):
                        m.d.sync += stored.eq(load_end)
                    respond(ok, _SRC_COUNT, 4)

            with m.State("MEAS_READ"):
                reader()
                with m.If(rv):
                    m.d.sync += meas_sr.eq(Cat(meas_sr[8:], byte))
                with m.If(last_byte):
                    respond(ok)

            args_state("RUN_ARGS", "RUN_CHECK")
            with m.State("RUN_CHECK"):
                count = args[32:]
                m.d.sync += bad.eq((count == 0) | (count > stored))
                m.next = "RUN_GO"
            with m.State("RUN_GO"):
                with m.If(bad):
                    respond(P.STATUS_BAD_ARGUMENT)
                with m.Else():
                    m.d.sync += [run_start.eq(1), run_args.eq(args[32:])]
                    respond(ok)

            args_state("READ_ARGS", "READ_CHECK")
            with m.State("READ_CHECK"):
                start, count = args[:32], args[32:]
                m.d.sync += bad.eq((count == 0) | (count > self.max_read)
                                   | (start + count > run_count))
                m.next = "READ_GO"
            with m.State("READ_GO"):
                start, count = args[:32], args[32:]
                with m.If(bad):
                    respond(P.STATUS_BAD_ARGUMENT)
                with m.Else():
                    m.d.sync += [rec_i.eq(start), recs_left.eq(count)]
                    respond(ok, _SRC_RESULTS, count * RB)

            # the response: header, status byte, then records through rec_sr
            with m.State("RESP_HDR"):
                m.d.comb += [ft.header.valid.eq(1), ft.header.payload.cmd.eq(resp_cmd),
                             ft.header.payload.len.eq(data_len + 1)]
                with m.If(ft.header.ready):
                    # the request's payload has been read: release the receiver
                    m.d.comb += fr.frame.ready.eq(take_frame)
                    m.d.sync += take_frame.eq(0)
                    _sat_inc(m, rejected, take_frame & (status != P.STATUS_OK))
                    m.next = "RESP_STATUS"
            with m.State("RESP_STATUS"):
                m.d.comb += [ft.payload.valid.eq(1), ft.payload.payload.eq(status)]
                with m.If(ft.payload.ready):
                    with m.If(data_len == 0):
                        m.next = "IDLE"
                    with m.Else():
                        m.next = "FETCH"
            # a record in two steps (the summary's kind select, then the source)
            with m.State("FETCH"):  # the result memories read rec_i from this cycle on
                m.d.sync += [kidx.eq((rec_i - 1)[:4]), first.eq(rec_i == 0)]
                m.next = "SELECT"
            with m.State("SELECT"):
                m.d.sync += ksel.eq(kind_array[kidx])
                with m.Switch(src):
                    with m.Case(_SRC_STATUS):
                        m.d.sync += rec_bytes.eq(STATUS_BYTES)
                    with m.Case(_SRC_COUNT):
                        m.d.sync += rec_bytes.eq(4)
                    with m.Case(_SRC_SUMMARY):
                        m.d.sync += rec_bytes.eq(Mux(first, SUMMARY_HEADER_BYTES,
                                                     SUMMARY_KIND_BYTES))
                    with m.Default():
                        m.d.sync += rec_bytes.eq(RB)
                m.next = "LOAD_RECORD"
            with m.State("LOAD_RECORD"):
                m.d.sync += byte_i.eq(0)
                with m.Switch(src):
                    with m.Case(_SRC_STATUS):
                        m.d.sync += rec_sr.eq(status_rec)
                    with m.Case(_SRC_COUNT):
                        m.d.sync += rec_sr.eq(_u(stored, 32))
                    with m.Case(_SRC_SUMMARY):
                        m.d.sync += rec_sr.eq(Mux(first, summary_head, ksel))
                    with m.Default():
                        if lg:
                            with m.Switch(rec_i[:lg]):
                                for j in range(L):
                                    with m.Case(j):
                                        m.d.sync += rec_sr.eq(r_rd[j].data)
                        else:
                            m.d.sync += rec_sr.eq(r_rd[0].data)
                m.next = "SEND"
            with m.State("SEND"):
                m.d.comb += [ft.payload.valid.eq(1), ft.payload.payload.eq(rec_sr[:8])]
                with m.If(ft.payload.ready):
                    m.d.sync += [rec_sr.eq(rec_sr >> 8), byte_i.eq(byte_i + 1)]
                    with m.If(byte_i == rec_bytes - 1):
                        with m.If(recs_left == 1):
                            m.next = "IDLE"
                        with m.Else():
                            m.d.sync += [recs_left.eq(recs_left - 1), rec_i.eq(rec_i + 1)]
                            m.next = "FETCH"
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
DEFAULT_CAPACITY = 4096   # with the fast lane: 96 of the 208 DP16KD (8192: 189, routes far worse)
DEFAULT_MAX_PAYLOAD = 2029  # 4 + 45 records of 45 bytes; one 2k x 9 DP16KD
DEFAULT_BAUD = 115200
DEFAULT_TIMEOUT_S = 0.02  # inter-byte timeout inside a frame (USB adapters pause)


class BoardTop(wiring.Component):
    """``ParticleEngine`` on a board: its UART pins at ``baud``, a heartbeat LED.

    Defaults for the ULX3S-85F: the fast lane (plane, sphere, cylinder, no contact),
    one lane, 4096 particles (96 of the 208 DP16KD with the results, kinds and the
    receiver's buffer; 8192 take 189 and route far worse; the datapath's short delay
    lines map to distributed RAM).
    """

    def __init__(self, board, graph=None, lanes=1, capacity=DEFAULT_CAPACITY,
                 max_payload=DEFAULT_MAX_PAYLOAD, baud=DEFAULT_BAUD,
                 timeout_s=DEFAULT_TIMEOUT_S):
        self.board = board
        self.graph = graph if graph is not None else build_lane(Noise(), general=False)
        self.baud = baud
        self.clock_hz = float(board.sync_hz)
        self.divisor = uart_divisor(self.clock_hz, baud)
        # for timing: one result bit a divider/root stage, the deep pipeline
        self.engine = ParticleEngine(self.graph, lanes, capacity, max_payload,
                                     timeout=max(1, round(timeout_s * self.clock_hz)),
                                     digits=1, deep=True)
        super().__init__({})

    def report_fields(self):
        """The report hook of ``hdl.build``: throughput figures of this top."""
        e = self.engine
        ii = 1
        per_s = e.lanes * self.clock_hz / ii
        return {
            "design": "hdl.top.BoardTop (ParticleEngine over the UART)",
            "lanes": e.lanes,
            "particle_capacity": e.capacity,
            "initiation_interval": ii,
            "latency_cycles": e.latency,
            "clock_hz": self.clock_hz,
            "likelihood_evaluations_per_second": per_s,
            "particles_at_100hz": int(min(e.capacity, per_s / 100)),
            "general_quadrics": e.general,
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


def make_top(board, noise=None):
    """The ``hdl.build`` factory: ``BoardTop(board)`` with the defaults; with ``noise``
    (``quadpf.bitstream --prior`` reads it from a prior file) the lane is built for that
    noise model, which the host's driver checks through the graph id."""
    if noise is None:
        return BoardTop(board)
    return BoardTop(board, graph=build_lane(noise, general=False))
