"""The command controller: requests in, checks, loads, runs, responses out."""
from contextlib import contextmanager

from amaranth.hdl import Cat, Module, Mux, Shape, Signal
from amaranth.lib import data, stream, wiring
from amaranth.lib.wiring import In, Out

from ..util import check_int, copies, saturating_increment
from ..wire import (
    ERROR_CMD,
    LOAD_HEADER_BYTES,
    MAX_PAYLOAD,
    N_KINDS,
    RESPONSE_FLAG,
    STATUS_BYTES,
    SUMMARY_BYTES,
    Command,
    CountLayout,
    FrameHeader,
    LoadHeaderLayout,
    ReadArgsLayout,
    RunArgsLayout,
    Status,
    record_bytes,
)
from .responder import Source, response_layout

__all__ = ["Controller", "length_tests_layout"]

RUN_ARGS_BYTES = record_bytes(RunArgsLayout)
READ_ARGS_BYTES = record_bytes(ReadArgsLayout)
ARGS_BYTES = max(LOAD_HEADER_BYTES, RUN_ARGS_BYTES, READ_ARGS_BYTES)
MEAS_GROUP = 8  # measurement bytes per copy of their shift enable

#: The request's length tests, registered when the frame is taken.
length_tests_layout = data.StructLayout({
    "empty": 1,        # len = 0: STATUS, READ_SUMMARY
    "run_args": 1,     # len = RunArgsLayout's bytes: RUN
    "read_args": 1,    # len = ReadArgsLayout's bytes: READ_RESULTS
    "measurement": 1,  # len = M: SET_MEASUREMENT
    "load": 1,         # len >= LoadHeaderLayout's bytes + P: LOAD_PARTICLES (at least one)
    "table": 1,        # len >= LoadHeaderLayout's bytes + T: SET_TABLE (at least one)
})


class Controller(wiring.Component):
    """The command state machine of the module docstring of ``hdl.wire``.

    It takes a good frame (``frame``) or a receiver fault (``error``), checks the
    request (each check registered before it acts: the length tests when the frame is
    taken, then per command a CHECK state computes the verdict its GO state acts on),
    reads the payload through ``rd_addr``/``rd_data`` (1-cycle latency) into the
    argument register, the measurement register or, record by record, the particle
    store (``wr_*``), starts runs (``run_start``, a register, with ``run_count``) and
    hands the response to the responder (``response``, its payload registers).  When
    the responder has taken the header (``header_sent``) the frame is released: the
    receiver then hunts again.  Rejected requests (any status but OK from the engine)
    are counted in ``rejected``; a rejected request changes nothing.

    Parameters
    ----------
    p_layout, m_layout, r_layout : data.StructLayout
        The particle, measurement and result records (``hdl.wire``).
    capacity : int
        Particles the store holds.
    max_payload : int
        The receiver's buffer (the largest request payload).
    table : wiring.Signature or None
        The datapath's loadable-table port (``hdl.lane.table_signature``): SET_TABLE
        writes it; None: SET_TABLE is an unknown command.

    Members
    -------
    frame : In(stream.Signature(hdl.wire.FrameHeader))
    error : In(stream.Signature(8))
    rd_addr : Out(range(max_payload))
    rd_data : In(8)
    wr_index : Out(range(capacity + 1))
    wr_data : Out(p_layout.size)
    wr_en : Out(1)
    meas : Out(m_layout)
        The measurement register.
    run_start : Out(1)
        A RUN was accepted (a one-cycle pulse from a register) ...
    run_count : Out(range(capacity + 1))
        ... with this count.
    busy : In(1)
    last_count : In(range(capacity + 1))
        The last run's count (READ_RESULTS' bound).
    stored : Out(range(capacity + 1))
        The highest loaded index + 1.
    rejected : Out(16)
    response : Out(stream.Signature(response_layout(capacity, max_read)))
    header_sent : In(1)
    table : Out(table)
        Only with a table: one entry a cycle while SET_TABLE writes.
    """

    def __init__(self, p_layout, m_layout, r_layout, capacity, max_payload, table=None):
        self.p_layout, self.m_layout, self.r_layout = p_layout, m_layout, r_layout
        self.particle_bytes = record_bytes(p_layout)
        self.meas_bytes = record_bytes(m_layout)
        self.result_bytes = record_bytes(r_layout)
        need = max(LOAD_HEADER_BYTES + self.particle_bytes, self.meas_bytes,
                   1 + self.result_bytes, ARGS_BYTES)
        check_int("capacity", capacity, 1, 1 << 24)
        check_int("max_payload", max_payload, need, MAX_PAYLOAD)
        self.capacity, self.max_payload = capacity, max_payload
        self.max_read = (max_payload - 1) // self.result_bytes
        self.table_sig = table
        if table is not None:
            self.table_bytes = -(-Shape.cast(table.members["data"].shape).width // 8)
            self.table_size = 1 << Shape.cast(table.members["addr"].shape).width
            if LOAD_HEADER_BYTES + self.table_bytes > max_payload:
                raise ValueError(f"max_payload {max_payload} cannot hold one table entry")
        members = {
            "frame": In(stream.Signature(FrameHeader)),
            "error": In(stream.Signature(8)),
            "rd_addr": Out(range(max_payload)),
            "rd_data": In(8),
            "wr_index": Out(range(capacity + 1)),
            "wr_data": Out(p_layout.size),
            "wr_en": Out(1),
            "meas": Out(m_layout),
            "run_start": Out(1),
            "run_count": Out(range(capacity + 1)),
            "busy": In(1),
            "last_count": In(range(capacity + 1)),
            "stored": Out(range(capacity + 1)),
            "rejected": Out(16),
            "response": Out(stream.Signature(response_layout(capacity, self.max_read))),
            "header_sent": In(1),
        }
        if table is not None:
            members["table"] = Out(table)
        super().__init__(members)

    def elaborate(self, platform):
        m = Module()
        PB, MB, RB = self.particle_bytes, self.meas_bytes, self.result_bytes
        has_table = self.table_sig is not None
        TB = self.table_bytes if has_table else 1
        cap = self.capacity
        busy, stored = self.busy, self.stored
        resp = self.response.payload

        cmd, length = Signal(8), Signal(16)
        len_is = Signal(length_tests_layout)
        take_frame = Signal()
        args = Signal(8 * ARGS_BYTES, reset_less=True)
        bad = Signal()                        # a CHECK state's verdict, for its GO state
        max_k = (self.max_payload - LOAD_HEADER_BYTES) // PB
        nrec = Signal(range(max_k + 2))
        rem = Signal(16)
        load_end = Signal(33)
        widx = Signal(range(cap + 1))
        bcnt = Signal(range(PB))
        rec_buf = Signal(8 * PB, reset_less=True)   # data registers: no reset (fan-out)
        ntab = Signal(range((self.max_payload - LOAD_HEADER_BYTES) // TB + 2))
        # the measurement's shift register, a byte a step, shifted a cycle after its byte
        # is read, from registers: its enable in copies (one per MEAS_GROUP bytes), as a
        # state decode driving all 8 * MB flip-flops set the clock (15.2 ns, 14.2 routing)
        meas_sr = [Signal(8, name=f"meas_sr{k}", reset_less=True) for k in range(MB)]
        meas_byte = Signal(8, reset_less=True)
        meas_shift = Signal()  # MEAS_READ has a byte this cycle
        n_en = -(-MB // MEAS_GROUP)
        meas_en = copies(m, "meas_en_c", 1, n_en, meas_shift)
        m.d.sync += meas_byte.eq(self.rd_data)
        for k in range(MB):
            with m.If(meas_en[k // MEAS_GROUP]):
                m.d.sync += meas_sr[k].eq(meas_sr[k + 1] if k + 1 < MB else meas_byte)
        m.d.comb += self.meas.eq(Cat(*meas_sr)[:self.m_layout.size])
        m.d.sync += self.run_start.eq(0)      # a pulse

        # the payload reader: address ra issued, its byte arrives the next cycle (rv)
        ra, rend = Signal(range(self.max_payload + 1)), Signal(range(self.max_payload + 1))
        rv = Signal()
        byte = self.rd_data
        last_byte = Signal()
        m.d.comb += [self.rd_addr.eq(ra), last_byte.eq(rv & (ra == rend))]

        def start_read(first, end):
            m.d.sync += [ra.eq(first), rend.eq(end), rv.eq(0)]

        def reader():
            """In a reading state: issue the next address; ``rv``: a byte."""
            m.d.sync += rv.eq(ra < rend)
            with m.If(ra < rend):
                m.d.sync += ra.eq(ra + 1)

        def respond(code, source=Source.NONE, nbytes=0, records=1):
            m.d.sync += [resp.status.eq(code), resp.source.eq(source), resp.length.eq(nbytes),
                         self.response.valid.eq(1)]
            if source in (Source.STATUS, Source.COUNT, Source.SUMMARY):
                m.d.sync += [resp.first.eq(0), resp.records.eq(records)]
            m.next = "RESPOND"

        @contextmanager
        def checked(len_ok, idle=True):
            """The checks a request meets first: its length (BAD_LENGTH), then, where it
            needs the engine idle, no run in progress (BUSY); the body runs when both pass."""
            with m.If(~len_ok):
                respond(Status.BAD_LENGTH)
            if idle:
                with m.Elif(busy):
                    respond(Status.BUSY)
            with m.Else():
                yield

        full_rec = Cat(rec_buf[8:], byte)
        m.d.comb += [self.wr_index.eq(widx), self.wr_data.eq(full_rec[:self.p_layout.size])]

        # the arguments: 4-byte ones land in the top half of args, 8-byte ones fill it
        load_start = LoadHeaderLayout(args[-8 * LOAD_HEADER_BYTES:]).start
        run_count = RunArgsLayout(args[-8 * RUN_ARGS_BYTES:]).count
        read_args = ReadArgsLayout(args[-8 * READ_ARGS_BYTES:])
        ok = Status.OK

        with m.FSM(name="ctrl"):
            with m.State("IDLE"):
                with m.If(self.error.valid):
                    m.d.comb += self.error.ready.eq(1)
                    m.d.sync += [resp.cmd.eq(ERROR_CMD), resp.status.eq(self.error.payload),
                                 resp.source.eq(Source.NONE), resp.length.eq(0),
                                 take_frame.eq(0), self.response.valid.eq(1)]
                    m.next = "RESPOND"
                with m.Elif(self.frame.valid):
                    flen = self.frame.payload.len
                    m.d.sync += [cmd.eq(self.frame.payload.cmd), length.eq(flen),
                                 take_frame.eq(1),
                                 len_is.empty.eq(flen == 0),
                                 len_is.run_args.eq(flen == RUN_ARGS_BYTES),
                                 len_is.read_args.eq(flen == READ_ARGS_BYTES),
                                 len_is.measurement.eq(flen == MB),
                                 len_is.load.eq(flen >= LOAD_HEADER_BYTES + PB),
                                 len_is.table.eq(flen >= LOAD_HEADER_BYTES + TB)]
                    m.next = "DECODE"

            with m.State("DECODE"):
                m.d.sync += resp.cmd.eq(Mux(cmd < 0x7F, cmd | RESPONSE_FLAG, ERROR_CMD))
                with m.Switch(cmd):
                    with m.Case(Command.STATUS):
                        with checked(len_is.empty, idle=False):
                            respond(ok, Source.STATUS, STATUS_BYTES)
                    with m.Case(Command.LOAD_PARTICLES):
                        with checked(len_is.load, idle=False):  # BUSY is checked after the count
                            m.d.sync += [rem.eq(length - LOAD_HEADER_BYTES), nrec.eq(0)]
                            m.next = "LOAD_COUNT"
                    for cmd_, len_ok, nbytes, state in (  # read the payload's bytes, then act
                            (Command.SET_MEASUREMENT, len_is.measurement, MB, "MEAS_READ"),
                            (Command.RUN, len_is.run_args, RUN_ARGS_BYTES, "RUN_ARGS"),
                            (Command.READ_RESULTS, len_is.read_args, READ_ARGS_BYTES, "READ_ARGS")):
                        with m.Case(cmd_):
                            with checked(len_ok):
                                start_read(0, nbytes)
                                m.next = state
                    with m.Case(Command.READ_SUMMARY):
                        with checked(len_is.empty):
                            respond(ok, Source.SUMMARY, SUMMARY_BYTES, N_KINDS + 1)
                    if has_table:
                        with m.Case(Command.SET_TABLE):
                            with checked(len_is.table, idle=False):  # BUSY after the count, as LOAD's
                                m.d.sync += [rem.eq(length - LOAD_HEADER_BYTES), ntab.eq(0)]
                                m.next = "TABLE_COUNT"
                    with m.Default():
                        respond(Status.UNKNOWN_CMD)

            # LOAD_PARTICLES: k = (len - 4) / P by subtraction, then start, then records
            with m.State("LOAD_COUNT"):
                with m.If(rem >= PB):
                    m.d.sync += [rem.eq(rem - PB), nrec.eq(nrec + 1)]
                with m.Elif(rem != 0):
                    respond(Status.BAD_LENGTH)
                with m.Elif(busy):
                    respond(Status.BUSY)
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
                m.d.sync += [load_end.eq(load_start + nrec), widx.eq(load_start), bcnt.eq(0)]
                m.next = "LOAD_GO"
            with m.State("LOAD_GO"):
                with m.If(load_end > cap):
                    respond(Status.BAD_ARGUMENT)
                with m.Else():
                    start_read(LOAD_HEADER_BYTES, length)
                    m.next = "LOAD_WRITE"
            with m.State("LOAD_WRITE"):
                reader()
                with m.If(rv):
                    m.d.sync += rec_buf.eq(full_rec)
                    with m.If(bcnt == PB - 1):
                        m.d.comb += self.wr_en.eq(1)
                        m.d.sync += [bcnt.eq(0), widx.eq(widx + 1)]
                    with m.Else():
                        m.d.sync += bcnt.eq(bcnt + 1)
                with m.If(last_byte):
                    with m.If(load_end > stored):
                        m.d.sync += stored.eq(load_end)
                    respond(ok, Source.COUNT, record_bytes(CountLayout))

            if has_table:
                self._table_states(m, reader, start_read, respond, args_state, rem, ntab, byte, rv,
                                   last_byte, load_start, length, TB, busy)

            with m.State("MEAS_READ"):
                reader()
                m.d.comb += meas_shift.eq(rv)
                with m.If(last_byte):
                    respond(ok)

            args_state("RUN_ARGS", "RUN_CHECK")
            with m.State("RUN_CHECK"):
                m.d.sync += bad.eq((run_count == 0) | (run_count > stored))
                m.next = "RUN_GO"
            with m.State("RUN_GO"):
                with m.If(bad):
                    respond(Status.BAD_ARGUMENT)
                with m.Else():
                    m.d.sync += [self.run_start.eq(1), self.run_count.eq(run_count)]
                    respond(ok)

            args_state("READ_ARGS", "READ_CHECK")
            with m.State("READ_CHECK"):
                start, count = read_args.start, read_args.count
                m.d.sync += bad.eq((count == 0) | (count > self.max_read)
                                   | (start + count > self.last_count))
                m.next = "READ_GO"
            with m.State("READ_GO"):
                start, count = read_args.start, read_args.count
                with m.If(bad):
                    respond(Status.BAD_ARGUMENT)
                with m.Else():
                    m.d.sync += [resp.first.eq(start), resp.records.eq(count)]
                    respond(ok, Source.RESULTS, count * RB)

            # the response is the responder's; the frame is released with its header
            with m.State("RESPOND"):
                with m.If(self.response.ready):
                    m.d.sync += self.response.valid.eq(0)
                    m.next = "IDLE"

        return self._release(m, take_frame, resp)

    def _table_states(self, m, reader, start_read, respond, args_state, rem, ntab, byte, rv, last_byte,
                      load_start, length, TB, busy):
        """SET_TABLE: k = (len - 4) / T by subtraction, then start, then the entries."""
        size = self.table_size
        tab_end = Signal(33)
        taddr = Signal(range(size + 1))
        tcnt = Signal(range(TB))
        tab_buf = Signal(8 * TB, reset_less=True)
        entry = Cat(tab_buf[8:], byte)
        width = Shape.cast(self.table_sig.members["data"].shape).width
        m.d.comb += [self.table.addr.eq(taddr), self.table.data.eq(entry[:width])]
        with m.State("TABLE_COUNT"):
            with m.If(rem >= TB):
                m.d.sync += [rem.eq(rem - TB), ntab.eq(ntab + 1)]
            with m.Elif(rem != 0):
                respond(Status.BAD_LENGTH)
            with m.Elif(busy):
                respond(Status.BUSY)
            with m.Else():
                start_read(0, LOAD_HEADER_BYTES)
                m.next = "TABLE_ARGS"
        args_state("TABLE_ARGS", "TABLE_CHECK")
        with m.State("TABLE_CHECK"):
            m.d.sync += [tab_end.eq(load_start + ntab), taddr.eq(load_start), tcnt.eq(0)]
            m.next = "TABLE_GO"
        with m.State("TABLE_GO"):
            with m.If(tab_end > size):
                respond(Status.BAD_ARGUMENT)
            with m.Else():
                start_read(LOAD_HEADER_BYTES, length)
                m.next = "TABLE_WRITE"
        with m.State("TABLE_WRITE"):
            reader()
            with m.If(rv):  # the entry's bytes, low first, as a particle record's
                m.d.sync += tab_buf.eq(entry)
                with m.If(tcnt == TB - 1):
                    m.d.comb += self.table.en.eq(1)
                    m.d.sync += [tcnt.eq(0), taddr.eq(taddr + 1)]
                with m.Else():
                    m.d.sync += tcnt.eq(tcnt + 1)
            with m.If(last_byte):
                respond(Status.OK)

    def _release(self, m, take_frame, resp):
        with m.If(self.header_sent):
            # the request's payload has been read: release the receiver
            m.d.comb += self.frame.ready.eq(take_frame)
            m.d.sync += take_frame.eq(0)
            saturating_increment(m, self.rejected, take_frame & (resp.status != Status.OK))
        return m
