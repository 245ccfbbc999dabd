"""The responder: a response (header, status byte, records) serialised into a frame."""
from amaranth.hdl import Array, Module, Mux, Signal
from amaranth.lib import data, enum, stream, wiring
from amaranth.lib.wiring import In, Out

from ..framing import FrameTransmitter
from ..util import check_int
from ..wire import (
    MAX_PAYLOAD,
    N_KINDS,
    STATUS_BYTES,
    SUMMARY_BYTES,
    SUMMARY_HEADER_BYTES,
    SUMMARY_KIND_BYTES,
    CountLayout,
    Status,
    StatusLayout,
    SummaryHeaderLayout,
    SummaryKindLayout,
    record_bytes,
)

__all__ = ["Source", "response_layout", "Responder"]

COUNT_BYTES = record_bytes(CountLayout)


class Source(enum.Enum, shape=3):
    """Where a response's data (after the status byte) comes from."""
    NONE = 0      # no data
    STATUS = 1    # the status record
    COUNT = 2     # the load response (stored)
    SUMMARY = 3   # the summary header, then N_KINDS per-kind records
    RESULTS = 4   # result records from the result store


def _index_shape(capacity):
    return range(max(capacity, N_KINDS + 1) + 1)


def _records_shape(max_read):
    return range(max(max_read, N_KINDS + 1) + 1)


def response_layout(capacity, max_read):
    """A response as the controller hands it to the responder."""
    return data.StructLayout({
        "cmd": 8,                                  # the response frame's cmd
        "status": Status,                          # the status byte
        "source": Source,
        "length": 16,                              # data bytes after the status byte
        "first": _index_shape(capacity),           # the first record (RESULTS: its index)
        "records": _records_shape(max_read),       # records of the data (1 unless RESULTS
    })                                             # or SUMMARY)


class Responder(wiring.Component):
    """Takes a response on ``request`` and sends it through a ``FrameTransmitter`` and
    a byte register (``o``: no combinational path to the byte sink either way; a byte
    each two cycles at most): the header (``header_sent`` pulses when it is taken,
    the controller then releases the receiver), the status byte, then ``records``
    records of ``source``, each fetched in two register steps (the summary's kind
    select, then the source) into a shift register.  ``request`` is accepted when the
    last byte is handed to the transmitter (its payload holds until then).

    Parameters
    ----------
    result_bytes : int
        Bytes of a result record.
    capacity : int
        Particles of the result store.
    max_read : int
        The most result records of a response.
    max_response : int
        The largest response payload (the transmitter's limit).

    Members
    -------
    request : In(stream.Signature(response_layout(capacity, max_read)))
    header_sent : Out(1)
    o : Out(stream.Signature(8))
    status : In(hdl.wire.StatusLayout)
    count : In(hdl.wire.CountLayout)
    summary_head : In(hdl.wire.SummaryHeaderLayout)
    kinds : In(data.ArrayLayout(hdl.wire.SummaryKindLayout, N_KINDS))
    res_index : Out(range(max(capacity, N_KINDS + 1) + 1))
        The result read (the collector's ``rd_index``) ...
    res_data : In(8 * result_bytes)
        ... and its record, a cycle later.
    """

    def __init__(self, result_bytes, capacity, max_read,
                 max_response=1 + max(SUMMARY_BYTES, STATUS_BYTES)):
        check_int("result_bytes", result_bytes, 1)
        check_int("capacity", capacity, 1)
        check_int("max_read", max_read, 1)
        check_int("max_response", max_response, 1 + max(SUMMARY_BYTES, STATUS_BYTES),
                  MAX_PAYLOAD)
        self.result_bytes, self.capacity, self.max_read = result_bytes, capacity, max_read
        self.max_response = max_response
        super().__init__({
            "request": In(stream.Signature(response_layout(capacity, max_read))),
            "header_sent": Out(1),
            "o": Out(stream.Signature(8)),
            "status": In(StatusLayout),
            "count": In(CountLayout),
            "summary_head": In(SummaryHeaderLayout),
            "kinds": In(data.ArrayLayout(SummaryKindLayout, N_KINDS)),
            "res_index": Out(_index_shape(capacity)),
            "res_data": In(8 * result_bytes),
        })

    def elaborate(self, platform):
        m = Module()
        RB = self.result_bytes
        m.submodules.transmitter = ft = FrameTransmitter(self.max_response)

        # a register between the transmitter and the byte sink
        o = self.o
        m.d.comb += ft.o.ready.eq(~o.valid)
        with m.If(o.valid & o.ready):
            m.d.sync += o.valid.eq(0)
        with m.If(ft.o.valid & ~o.valid):
            m.d.sync += [o.valid.eq(1), o.payload.eq(ft.o.payload)]

        req = self.request.payload
        widest = max(STATUS_BYTES, SUMMARY_HEADER_BYTES, SUMMARY_KIND_BYTES, RB, COUNT_BYTES)
        rec_sr = Signal(8 * widest, reset_less=True)
        rec_bytes = Signal(range(widest + 1))
        byte_i = Signal(range(widest + 1))
        rec_i = Signal(_index_shape(self.capacity))
        recs_left = Signal(_records_shape(self.max_read))
        ksel = Signal(8 * SUMMARY_KIND_BYTES, reset_less=True)
        first = Signal()
        kidx = Signal(range(N_KINDS))
        kind_array = Array([self.kinds[k].as_value() for k in range(N_KINDS)])
        m.d.comb += self.res_index.eq(rec_i)
        source = req.source.as_value()

        with m.FSM(name="respond"):
            with m.State("HEADER"):
                m.d.comb += [ft.header.valid.eq(self.request.valid),
                             ft.header.payload.cmd.eq(req.cmd),
                             ft.header.payload.len.eq(req.length + 1)]
                with m.If(self.request.valid & ft.header.ready):
                    m.d.comb += self.header_sent.eq(1)
                    m.d.sync += [rec_i.eq(req.first), recs_left.eq(req.records)]
                    m.next = "STATUS"
            with m.State("STATUS"):
                m.d.comb += [ft.payload.valid.eq(1), ft.payload.payload.eq(req.status)]
                with m.If(ft.payload.ready):
                    with m.If(req.length == 0):
                        m.d.comb += self.request.ready.eq(1)
                        m.next = "HEADER"
                    with m.Else():
                        m.next = "FETCH"
            # a record in two steps (the summary's kind select, then the source)
            with m.State("FETCH"):  # the result memories read rec_i from this cycle on
                m.d.sync += [kidx.eq((rec_i - 1)[:len(kidx)]), first.eq(rec_i == 0)]
                m.next = "SELECT"
            with m.State("SELECT"):
                m.d.sync += ksel.eq(kind_array[kidx])
                with m.Switch(source):
                    with m.Case(Source.STATUS):
                        m.d.sync += rec_bytes.eq(STATUS_BYTES)
                    with m.Case(Source.COUNT):
                        m.d.sync += rec_bytes.eq(COUNT_BYTES)
                    with m.Case(Source.SUMMARY):
                        m.d.sync += rec_bytes.eq(Mux(first, SUMMARY_HEADER_BYTES,
                                                     SUMMARY_KIND_BYTES))
                    with m.Default():
                        m.d.sync += rec_bytes.eq(RB)
                m.next = "LOAD_RECORD"
            with m.State("LOAD_RECORD"):
                m.d.sync += byte_i.eq(0)
                with m.Switch(source):
                    with m.Case(Source.STATUS):
                        m.d.sync += rec_sr.eq(self.status)
                    with m.Case(Source.COUNT):
                        m.d.sync += rec_sr.eq(self.count)
                    with m.Case(Source.SUMMARY):
                        m.d.sync += rec_sr.eq(Mux(first, self.summary_head.as_value(), ksel))
                    with m.Default():
                        m.d.sync += rec_sr.eq(self.res_data)
                m.next = "SEND"
            with m.State("SEND"):
                m.d.comb += [ft.payload.valid.eq(1), ft.payload.payload.eq(rec_sr[:8])]
                with m.If(ft.payload.ready):
                    m.d.sync += [rec_sr.eq(rec_sr >> 8), byte_i.eq(byte_i + 1)]
                    with m.If(byte_i == rec_bytes - 1):
                        with m.If(recs_left == 1):
                            m.d.comb += self.request.ready.eq(1)
                            m.next = "HEADER"
                        with m.Else():
                            m.d.sync += [recs_left.eq(recs_left - 1), rec_i.eq(rec_i + 1)]
                            m.next = "FETCH"
        return m
