"""The result collector: the datapath's results into the result store."""
from amaranth.hdl import Cat, Const, Module, Signal, unsigned
from amaranth.lib import data, stream, wiring
from amaranth.lib.memory import Memory
from amaranth.lib.wiring import In, Out

from .store import check_geometry

__all__ = ["ResultCollector", "beat_layout"]


def beat_layout(r_layout, kind_width, lanes):
    """A beat of results as the summaries take it: each lane's result record, its
    particle's kind and whether it is a particle of the run (``ok``; not padding)."""
    return data.StructLayout({
        "results": data.ArrayLayout(r_layout, lanes),
        "kinds": data.ArrayLayout(kind_width, lanes),
        "ok": lanes,
    })


class ResultCollector(wiring.Component):
    """The datapath's output (always taken) through two register stages into ``lanes``
    result memories: stage 1 holds the beat and its index while the kinds of its
    particles are read from the store (``kind_*``), stage 2 writes the run's particles
    (not the padding) at the beat's address and offers the beat on ``o``.  ``done``:
    the run's last beat is in stage 2.  ``start`` (a new run) restarts the beat count.
    ``rd_index``/``rd_data`` read the result of one particle (1-cycle latency).

    Parameters
    ----------
    r_layout : data.StructLayout
        The result record (``hdl.wire.result_layout``).
    kind_width : int
        Bits of a particle's kind.
    lanes, capacity : int
        As ``ParticleStore``'s.

    Members
    -------
    i : In(stream.Signature(data.ArrayLayout(r_layout, lanes)))
    start : In(1)
    run_count : In(range(capacity + 1))
    last_beat : In(range(capacity // lanes))
    kind_addr : Out(range(capacity // lanes))
    kind_data : In(data.ArrayLayout(kind_width, lanes))
    o : Out(stream.Signature(beat_layout(...), always_ready=True))
    done : Out(1)
    rd_index : In(range(capacity))
    rd_data : Out(r_layout.size)
    """

    def __init__(self, r_layout, kind_width, lanes, capacity):
        self.lg = check_geometry(lanes, capacity)
        self.r_layout, self.kind_width = r_layout, kind_width
        self.lanes, self.capacity, self.depth = lanes, capacity, capacity // lanes
        super().__init__({
            "i": In(stream.Signature(data.ArrayLayout(r_layout, lanes))),
            "start": In(1),
            "run_count": In(range(capacity + 1)),
            "last_beat": In(range(self.depth)),
            "kind_addr": Out(range(self.depth)),
            "kind_data": In(data.ArrayLayout(kind_width, lanes)),
            "o": Out(stream.Signature(beat_layout(r_layout, kind_width, lanes),
                                      always_ready=True)),
            "done": Out(1),
            "rd_index": In(range(capacity)),
            "rd_data": Out(r_layout.size),
        })

    def elaborate(self, platform):
        m = Module()
        L, lg, depth, RW = self.lanes, self.lg, self.depth, self.r_layout.size
        kw = self.kind_width

        ob = Signal(range(depth))
        s1_valid, s2_valid = Signal(), Signal()
        s1_res, s2_res = Signal(L * RW, reset_less=True), Signal(L * RW, reset_less=True)
        s1_beat, s2_beat = Signal(range(depth)), Signal(range(depth))
        s2_kind = Signal(L * kw)
        s2_ok = Signal(L)
        m.d.comb += [self.i.ready.eq(1), self.kind_addr.eq(ob)]
        m.d.sync += [s1_valid.eq(self.i.valid), s2_valid.eq(s1_valid), s2_res.eq(s1_res),
                     s2_beat.eq(s1_beat), s2_kind.eq(self.kind_data),
                     s2_ok.eq(Cat(*[(Cat(Const(j, lg), s1_beat) if lg else s1_beat)
                                    < self.run_count for j in range(L)]))]
        with m.If(self.start):
            m.d.sync += ob.eq(0)
        with m.Elif(self.i.valid):
            m.d.sync += [s1_res.eq(self.i.payload.as_value()), s1_beat.eq(ob), ob.eq(ob + 1)]
        m.d.comb += [self.o.valid.eq(s2_valid), self.o.payload.results.eq(s2_res),
                     self.o.payload.kinds.eq(s2_kind), self.o.payload.ok.eq(s2_ok),
                     self.done.eq(s2_valid & (s2_beat == self.last_beat))]

        reads = []
        for j in range(L):
            mem = Memory(shape=unsigned(RW), depth=depth, init=[])
            m.submodules[f"results{j}"] = mem
            wr, rd = mem.write_port(), mem.read_port()
            m.d.comb += [wr.addr.eq(s2_beat), wr.data.eq(s2_res[j * RW:(j + 1) * RW]),
                         wr.en.eq(s2_valid & s2_ok[j]),
                         rd.addr.eq(self.rd_index[lg:]), rd.en.eq(1)]
            reads.append(rd.data)
        if lg:
            with m.Switch(self.rd_index[:lg]):
                for j in range(L):
                    with m.Case(j):
                        m.d.comb += self.rd_data.eq(reads[j])
        else:
            m.d.comb += self.rd_data.eq(reads[0])
        return m
