"""The board's side of the host link framing (format: ``hdl/wire.py``).

``0xA5 | cmd u8 | len u16 LE | payload | crc u16 LE``, CRC-16/CCITT-FALSE over cmd, len
and payload.  All three components handle one byte per cycle at most, far above any
UART rate; ``FrameReceiver`` never stalls its input (``i.ready`` is always 1), so the
``UARTRx`` in front of it never overruns.

Typical use at the top level::

    m.submodules.rx = rx = UARTRx(divisor)
    m.submodules.fr = fr = FrameReceiver(max_payload, timeout)
    m.submodules.ft = ft = FrameTransmitter(max_response)
    m.submodules.tx = tx = UARTTx(divisor)
    connect(m, rx.o, fr.i)
    connect(m, ft.o, tx.i)
    # on fr.frame.valid: read the payload through fr.rd_addr/rd_data, execute, then
    # accept fr.frame and send the response through ft.header and ft.payload;
    # on fr.error.valid: send the error response (cmd 0xFF, payload [code]).
"""
from amaranth.hdl import Cat, Module, Mux, Signal
from amaranth.lib import stream, wiring
from amaranth.lib.crc import catalog as crc_catalog
from amaranth.lib.memory import Memory
from amaranth.lib.wiring import In, Out

from .util import check_int, saturating_increment
from .wire import MAX_PAYLOAD, SYNC, FrameHeader, Status

__all__ = ["FRAME_HEADER", "CRC16", "FrameReceiver", "FrameTransmitter"]

FRAME_HEADER = FrameHeader
"""The payload of ``FrameReceiver.frame`` and ``FrameTransmitter.header``
(``hdl.wire.FrameHeader``)."""


class CRC16(wiring.Component):
    """The frame CRC (CRC-16/CCITT-FALSE) updated by one byte per cycle:
    ``amaranth.lib.crc``'s ``Processor`` for ``catalog.CRC16_CCITT_FALSE``.

    ``crc`` is the CRC of the bytes fed since the last clear (0xFFFF after it).  On a
    clock edge: ``en`` feeds ``data``; ``clear`` restarts at 0xFFFF; both together start
    a new CRC with ``data`` as its first byte.

    Members
    -------
    data : In(8)
    en, clear : In(1)
    crc : Out(16), init 0xFFFF
    """

    def __init__(self):
        super().__init__({
            "data": In(8),
            "en": In(1),
            "clear": In(1),
            "crc": Out(16, init=0xFFFF),
        })

    def elaborate(self, platform):
        m = Module()
        m.submodules.processor = proc = crc_catalog.CRC16_CCITT_FALSE(data_width=8).create()
        m.d.comb += [proc.data.eq(self.data), proc.valid.eq(self.en),
                     proc.start.eq(self.clear), self.crc.eq(proc.crc)]
        return m


class FrameReceiver(wiring.Component):
    """Validates frames from a byte stream and holds the last good one for its user.

    It hunts for 0xA5 (other bytes are ignored), then reads cmd and len and writes the
    payload into an internal ``max_payload``-byte memory while checking the CRC:

    * CRC good: ``frame`` becomes valid with ``cmd`` and ``len``; ``rd_addr``/``rd_data``
      read the payload (1-cycle latency).  The frame is *pending* until the user accepts
      it (``frame.ready``): accept it only when done with the payload, which the next
      frame overwrites.  While pending, incoming bytes are dropped and counted in
      ``dropped`` (the host waits for each response, so nothing is lost in a correct
      exchange); hunting starts again in the cycle after the acceptance.
    * CRC bad: ``BAD_CRC`` on ``error``; hunting restarts at the next byte.
    * ``len > max_payload``: ``BAD_LENGTH`` on ``error`` right after the second len
      byte; then every byte is skipped until the line has been idle for ``timeout``
      cycles in a row, as where the frame ends is unknown.
    * ``timeout`` cycles in a row without a byte inside a frame (after the sync byte,
      before the last CRC byte): ``TRUNCATED`` on ``error``; hunting restarts.  A gap
      of ``timeout - 1`` idle cycles between two bytes is still fine.

    ``error`` carries one status code per fault and holds it until accepted.  A fault
    while the previous one is still untaken is counted but not emitted.  ``errors``
    counts every fault, ``dropped`` every byte ignored while a frame is pending; both
    saturate.  Frames that are wrong for their command (length, arguments) are for the
    user to reject.

    Parameters
    ----------
    max_payload : int, 1..65535
        Payload buffer size in bytes (a ``lib.memory.Memory``).
    timeout : int, >= 1
        Idle cycles in a row inside a frame that truncate it.  Make it several byte times:
        host-side USB serial adapters can pause for milliseconds between packets.
    counter_width : int, 1..32
        Width of ``errors`` and ``dropped``.

    Members
    -------
    i : In(stream.Signature(8))
    frame : Out(stream.Signature(FRAME_HEADER))
    rd_addr : In(range(max_payload))
    rd_data : Out(8)
    error : Out(stream.Signature(8))
    errors, dropped : Out(counter_width)
    """

    def __init__(self, max_payload, timeout, *, counter_width=16):
        check_int("max_payload", max_payload, 1, MAX_PAYLOAD)
        check_int("timeout", timeout, 1)
        check_int("counter_width", counter_width, 1, 32)
        self.max_payload, self.timeout = max_payload, timeout
        super().__init__({
            "i": In(stream.Signature(8)),
            "frame": Out(stream.Signature(FRAME_HEADER)),
            "rd_addr": In(range(max_payload)),
            "rd_data": Out(8),
            "error": Out(stream.Signature(8)),
            "errors": Out(counter_width),
            "dropped": Out(counter_width),
        })

    def elaborate(self, platform):
        m = Module()
        m.submodules.buffer = buffer = Memory(shape=8, depth=self.max_payload, init=[])
        wr, rd = buffer.write_port(), buffer.read_port()
        m.submodules.crc = crc = CRC16()

        byte = self.i.payload
        take = Signal()
        m.d.comb += [self.i.ready.eq(1), take.eq(self.i.valid),
                     rd.addr.eq(self.rd_addr), self.rd_data.eq(rd.data),
                     wr.data.eq(byte), crc.data.eq(byte)]

        # idle cycles since the last byte, minus one, saturating; timed_out is high in
        # the timeout-th idle cycle in a row (and after)
        # (idle_full: idle == timeout - 1, kept as a register for timing)
        idle = Signal(range(self.timeout))
        idle_full = Signal(init=self.timeout == 1)
        timed_out = Signal()
        m.d.comb += timed_out.eq(idle_full & ~take)
        with m.If(take):
            m.d.sync += [idle.eq(0), idle_full.eq(self.timeout == 1)]
        with m.Elif(~idle_full):
            m.d.sync += [idle.eq(idle + 1), idle_full.eq(idle == self.timeout - 2)]

        def fault(code):
            """Emit ``code`` on ``error`` if that is free; count it in any case."""
            with m.If(~self.error.valid | self.error.ready):
                m.d.sync += [self.error.valid.eq(1), self.error.payload.eq(code)]
            saturating_increment(m, self.errors)

        with m.If(self.error.valid & self.error.ready):
            m.d.sync += self.error.valid.eq(0)

        length = self.frame.payload.len   # cmd and len are written in place: they are
        cmd = self.frame.payload.cmd      # only changed while no frame is pending
        index = Signal(range(self.max_payload + 1))
        crc_lo = Signal(8)

        with m.FSM():
            with m.State("HUNT"):
                m.d.comb += crc.clear.eq(1)
                with m.If(take & (byte == SYNC)):
                    m.next = "CMD"

            def in_frame(state, next_state, stmts=()):
                """A header byte state: store, feed the CRC, or time out."""
                with m.State(state):
                    with m.If(take):
                        m.d.comb += crc.en.eq(1)
                        m.d.sync += stmts
                        m.next = next_state
                    with m.Elif(timed_out):
                        fault(Status.TRUNCATED)
                        m.next = "HUNT"

            in_frame("CMD", "LEN0", [cmd.eq(byte)])
            in_frame("LEN0", "LEN1", [length[:8].eq(byte)])

            with m.State("LEN1"):
                full = Cat(length[:8], byte)
                with m.If(take):
                    m.d.comb += crc.en.eq(1)
                    m.d.sync += [length[8:].eq(byte), index.eq(0)]
                    with m.If(full > self.max_payload):
                        fault(Status.BAD_LENGTH)
                        m.next = "SKIP"
                    with m.Elif(full == 0):
                        m.next = "CRC0"
                    with m.Else():
                        m.next = "PAYLOAD"
                with m.Elif(timed_out):
                    fault(Status.TRUNCATED)
                    m.next = "HUNT"

            with m.State("PAYLOAD"):
                with m.If(take):
                    m.d.comb += [crc.en.eq(1), wr.en.eq(1), wr.addr.eq(index)]
                    m.d.sync += index.eq(index + 1)
                    with m.If(index + 1 == length):
                        m.next = "CRC0"
                with m.Elif(timed_out):
                    fault(Status.TRUNCATED)
                    m.next = "HUNT"

            with m.State("CRC0"):
                with m.If(take):
                    m.d.sync += crc_lo.eq(byte)
                    m.next = "CRC1"
                with m.Elif(timed_out):
                    fault(Status.TRUNCATED)
                    m.next = "HUNT"

            with m.State("CRC1"):
                with m.If(take):
                    with m.If(Cat(crc_lo, byte) == crc.crc):
                        m.d.sync += self.frame.valid.eq(1)
                        m.next = "PENDING"
                    with m.Else():
                        fault(Status.BAD_CRC)
                        m.next = "HUNT"
                with m.Elif(timed_out):
                    fault(Status.TRUNCATED)
                    m.next = "HUNT"

            with m.State("SKIP"):
                with m.If(timed_out):
                    m.next = "HUNT"

            with m.State("PENDING"):
                with m.If(take):
                    saturating_increment(m, self.dropped)
                with m.If(self.frame.ready):
                    m.d.sync += self.frame.valid.eq(0)
                    m.next = "HUNT"
        return m


class FrameTransmitter(wiring.Component):
    """Frames a header and its payload bytes into a byte stream for ``UARTTx``.

    Takes a ``header`` (cmd, len), then sends 0xA5, cmd, len LE, exactly len bytes taken
    from ``payload`` (passed through combinationally: ``o.valid = payload.valid``,
    ``payload.ready = o.ready``) and the CRC LE.  The next header is taken once the
    last CRC byte is out (``header.ready`` is high only when idle).

    A header with ``len > max_payload`` is a caller error; the transmitter clamps it to
    ``max_payload`` (in the len field and in the bytes it takes), so it never sends a
    frame a peer with the same limit rejects, and the extra payload bytes stay unread.

    Parameters
    ----------
    max_payload : int, 0..65535
        The largest len sent; sizes the byte counter.

    Members
    -------
    header : In(stream.Signature(FRAME_HEADER))
    payload : In(stream.Signature(8))
    o : Out(stream.Signature(8))
    """

    def __init__(self, max_payload=MAX_PAYLOAD):
        check_int("max_payload", max_payload, 0, MAX_PAYLOAD)
        self.max_payload = max_payload
        super().__init__({
            "header": In(stream.Signature(FRAME_HEADER)),
            "payload": In(stream.Signature(8)),
            "o": Out(stream.Signature(8)),
        })

    def elaborate(self, platform):
        m = Module()
        m.submodules.crc = crc = CRC16()
        cmd = Signal(8)
        length = Signal(16)
        count = Signal(range(self.max_payload + 1))
        sent = Signal()
        m.d.comb += [sent.eq(self.o.valid & self.o.ready), crc.data.eq(self.o.payload)]

        def byte_state(state, value, next_state, crc_en=True):
            with m.State(state):
                m.d.comb += [self.o.valid.eq(1), self.o.payload.eq(value),
                             crc.en.eq(sent if crc_en else 0)]
                with m.If(sent):
                    m.next = next_state

        with m.FSM():
            with m.State("IDLE"):
                m.d.comb += self.header.ready.eq(1)
                with m.If(self.header.valid):
                    hlen = self.header.payload.len
                    m.d.sync += [cmd.eq(self.header.payload.cmd),
                                 length.eq(Mux(hlen > self.max_payload, self.max_payload,
                                               hlen)),
                                 count.eq(0)]
                    m.next = "SYNC"
            with m.State("SYNC"):
                m.d.comb += [self.o.valid.eq(1), self.o.payload.eq(SYNC), crc.clear.eq(1)]
                with m.If(sent):
                    m.next = "CMD"
            byte_state("CMD", cmd, "LEN0")
            byte_state("LEN0", length[:8], "LEN1")
            with m.State("LEN1"):
                m.d.comb += [self.o.valid.eq(1), self.o.payload.eq(length[8:]),
                             crc.en.eq(sent)]
                with m.If(sent & (length == 0)):
                    m.next = "CRC0"
                with m.Elif(sent):
                    m.next = "PAYLOAD"
            with m.State("PAYLOAD"):
                m.d.comb += [self.o.valid.eq(self.payload.valid),
                             self.o.payload.eq(self.payload.payload),
                             self.payload.ready.eq(self.o.ready),
                             crc.en.eq(sent)]
                with m.If(sent):
                    m.d.sync += count.eq(count + 1)
                    with m.If(count + 1 == length):
                        m.next = "CRC0"
            byte_state("CRC0", crc.crc[:8], "CRC1", crc_en=False)
            byte_state("CRC1", crc.crc[8:], "IDLE", crc_en=False)
        return m
