"""The sequencer: a run's bookkeeping, and the stored particles streamed into ``Lanes``."""
from amaranth.hdl import Cat, Const, Module, Mux, Signal
from amaranth.lib import data, stream, wiring
from amaranth.lib.wiring import In, Out

from golden.fixed.lane import KIND_NONE

from .store import READ_LATENCY, check_geometry

__all__ = ["Sequencer"]


class Sequencer(wiring.Component):
    """Runs: ``start`` (a registered pulse) takes ``count`` and raises ``busy``; the
    beats 0 .. ceil(count / lanes) - 1 are read from the store (``rd_*``, a pipeline of
    ``READ_LATENCY`` stages) into a register and offered on ``o`` (the datapath's input)
    at one beat per cycle while ``o`` moves (the read pipeline and ``o`` move together:
    where ``o`` holds, all hold); the unused lanes of the last beat get the kind
    ``KIND_NONE``.  ``done`` (the results of the last beat are stored and summarised)
    ends the run: ``busy`` falls and ``evaluations`` grows by the run's count.

    Parameters
    ----------
    p_layout : data.StructLayout
        The particle record (``hdl.wire.particle_layout``).
    lanes, capacity : int
        As ``ParticleStore``'s.

    Members
    -------
    start : In(1)
    count : In(range(capacity + 1))
        The run's particles (1 .. stored: the controller checks), taken with ``start``.
    done : In(1)
    busy : Out(1)
    run_count : Out(range(capacity + 1))
        The current or last run's count.
    last_beat : Out(range(capacity // lanes))
        Its last beat, for the collector's end test.
    evaluations : Out(48)
        Particles evaluated by completed runs.
    rd_addr, rd_en : Out
    rd_data : In(data.ArrayLayout(p_layout.size, lanes))
        The store's particle read port.
    o : Out(stream.Signature(data.ArrayLayout(p_layout, lanes)))
    """

    def __init__(self, p_layout, lanes, capacity):
        self.lg = check_geometry(lanes, capacity)
        self.p_layout, self.lanes, self.capacity = p_layout, lanes, capacity
        self.depth = capacity // lanes
        kind = p_layout["kind"]
        self.kind_offset, self.kind_width = kind.offset, kind.width
        super().__init__({
            "start": In(1),
            "count": In(range(capacity + 1)),
            "done": In(1),
            "busy": Out(1),
            "run_count": Out(range(capacity + 1)),
            "last_beat": Out(range(self.depth)),
            "evaluations": Out(48),
            "rd_addr": Out(range(self.depth)),
            "rd_en": Out(1),
            "rd_data": In(data.ArrayLayout(p_layout.size, lanes)),
            "o": Out(stream.Signature(data.ArrayLayout(p_layout, lanes))),
        })

    def elaborate(self, platform):
        m = Module()
        L, lg, depth = self.lanes, self.lg, self.depth
        koff, kw = self.kind_offset, self.kind_width
        busy, run_count = self.busy, self.run_count

        # the run: it starts a cycle after its check (start is a register)
        beats = Signal(range(depth + 1))
        with m.If(self.done):
            m.d.sync += [busy.eq(0), self.evaluations.eq(self.evaluations + run_count)]
        with m.If(self.start):
            beats_new = (self.count + (L - 1)) >> lg
            m.d.sync += [busy.eq(1), run_count.eq(self.count), beats.eq(beats_new),
                         self.last_beat.eq(beats_new - 1)]

        # memories (READ_LATENCY stages) -> register -> datapath; valid and padding
        # travel beside the read
        ib = Signal(range(depth + 1))        # beats issued
        advance = Signal()
        issuing = Signal()
        r_valid = [Signal(name=f"rd_valid{s}") for s in range(READ_LATENCY)]
        r_pad = [Signal(L, name=f"rd_pad{s}") for s in range(READ_LATENCY)]
        i_bits = Signal(L * self.p_layout.size, reset_less=True)  # data: no reset (fan-out)
        m.d.comb += [advance.eq(~self.o.valid | self.o.ready),
                     issuing.eq(busy & (ib < beats)),
                     self.o.payload.eq(i_bits),
                     self.rd_addr.eq(ib), self.rd_en.eq(advance)]
        padded = []
        for j in range(L):
            rec = self.rd_data[j]
            kind = Mux(r_pad[-1][j], KIND_NONE, rec[koff:koff + kw])
            padded.append(Cat(rec[:koff], kind, rec[koff + kw:]))
        with m.If(self.start):
            m.d.sync += ib.eq(0)
        with m.Elif(advance & issuing):
            m.d.sync += ib.eq(ib + 1)
        with m.If(advance):
            m.d.sync += [r_valid[0].eq(issuing),
                         r_pad[0].eq(Cat(*[Cat(Const(j, lg), ib) >= run_count if lg else
                                           Const(0, 1) for j in range(L)])),
                         *[r_valid[s].eq(r_valid[s - 1]) for s in range(1, READ_LATENCY)],
                         *[r_pad[s].eq(r_pad[s - 1]) for s in range(1, READ_LATENCY)],
                         self.o.valid.eq(r_valid[-1]), i_bits.eq(Cat(*padded))]
        return m
