"""The per-kind summaries of a run, accumulated as its results come out."""
from amaranth.hdl import Module, Mux, Signal, signed
from amaranth.lib import data, stream, wiring
from amaranth.lib.wiring import In, Out

from ..wire import N_FLAGS, N_KINDS, SummaryKindLayout
from .collector import beat_layout
from .store import check_geometry

__all__ = ["Summaries"]


class Summaries(wiring.Component):
    """Per kind code 0..N_KINDS-1, over the particles of the run (``ok`` lanes of the
    beats on ``i``): the largest ``ll`` (``-2**(w-1)``, the floor of ll's format, when
    there is none), the count, and the count with each of the flag bits 0..N_FLAGS-1
    set.  ``start`` (a new run) clears them.  ``records`` are the READ_SUMMARY records
    (``hdl.wire.SummaryKindLayout``, sign- and zero-extended from the registers).

    Parameters
    ----------
    r_layout : data.StructLayout
        The result record, with fields ``ll`` (signed) and ``flags``.
    kind_width : int
    lanes, capacity : int
        As ``ParticleStore``'s.

    Members
    -------
    start : In(1)
    i : In(stream.Signature(beat_layout(r_layout, kind_width, lanes), always_ready=True))
    records : Out(data.ArrayLayout(SummaryKindLayout, N_KINDS))
    """

    def __init__(self, r_layout, kind_width, lanes, capacity):
        check_geometry(lanes, capacity)
        for name in ("ll", "flags"):
            if name not in r_layout.members:
                raise ValueError(f"the result layout has no field {name!r}")
        self.r_layout, self.kind_width = r_layout, kind_width
        self.lanes, self.capacity = lanes, capacity
        super().__init__({
            "start": In(1),
            "i": In(stream.Signature(beat_layout(r_layout, kind_width, lanes),
                                     always_ready=True)),
            "records": Out(data.ArrayLayout(SummaryKindLayout, N_KINDS)),
        })

    @property
    def ll_floor(self):
        """``max_ll`` of a kind without particles."""
        return -(1 << (self.r_layout["ll"].width - 1))

    def elaborate(self, platform):
        m = Module()
        L, cap = self.lanes, self.capacity
        llw = self.r_layout["ll"].width
        cnt = [Signal(range(cap + 1), name=f"count_k{k}") for k in range(N_KINDS)]
        fcnt = [[Signal(range(cap + 1), name=f"flag{b}_k{k}") for b in range(N_FLAGS)]
                for k in range(N_KINDS)]
        ll_min = self.ll_floor
        mx = [Signal(signed(llw), init=ll_min, name=f"max_ll_k{k}") for k in range(N_KINDS)]

        beat = self.i.payload
        lane_ll = [beat.results[j].ll for j in range(L)]
        lane_fl = [beat.results[j].flags[:N_FLAGS] for j in range(L)]
        lane_kind = [beat.kinds[j] for j in range(L)]
        with m.If(self.start):
            for k in range(N_KINDS):
                m.d.sync += [cnt[k].eq(0), mx[k].eq(ll_min)]
                m.d.sync += [c.eq(0) for c in fcnt[k]]
        with m.Elif(self.i.valid):
            for k in range(N_KINDS):
                hits = [beat.ok[j] & (lane_kind[j] == k) for j in range(L)]
                m.d.sync += cnt[k].eq(cnt[k] + sum(hits))
                for b in range(N_FLAGS):
                    m.d.sync += fcnt[k][b].eq(fcnt[k][b] + sum(h & f[b] for h, f in
                                                              zip(hits, lane_fl)))
                best = mx[k]
                for j in range(L):
                    best = Mux(hits[j] & (lane_ll[j] > best), lane_ll[j], best)
                m.d.sync += mx[k].eq(best)

        for k in range(N_KINDS):
            rec = self.records[k]
            m.d.comb += [rec.max_ll.eq(mx[k]), rec.count.eq(cnt[k])]
            m.d.comb += [rec.flag_count[b].eq(fcnt[k][b]) for b in range(N_FLAGS)]
        return m
