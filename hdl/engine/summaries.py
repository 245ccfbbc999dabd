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

    Pipelined for timing, one compare and mux (or one add) per stage: a beat is
    registered with its lanes' kinds decoded, then per kind a tree of registers halves
    the lanes each level (the larger ll of a pair, the sums of the counts), then the
    accumulators take the tree's root.  ``start`` travels with the beats and clears
    the accumulators when it reaches them (the beat accepted with it is dropped), so
    ``records`` are exactly those of an unpipelined summary, ``latency - 1`` cycles
    later.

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
    last : In(1)
        With a beat on ``i``: the run's last beat (the collector's ``done``).
    done : Out(1)
        That beat reaches the accumulators (``latency - 1`` cycles later, from a
        register): ``records`` include it from the next cycle, so a run may end then.
    records : Out(data.ArrayLayout(SummaryKindLayout, N_KINDS))
    """

    def __init__(self, r_layout, kind_width, lanes, capacity):
        self.lg = check_geometry(lanes, capacity)
        for name in ("ll", "flags"):
            if name not in r_layout.members:
                raise ValueError(f"the result layout has no field {name!r}")
        self.r_layout, self.kind_width = r_layout, kind_width
        self.lanes, self.capacity = lanes, capacity
        super().__init__({
            "start": In(1),
            "i": In(stream.Signature(beat_layout(r_layout, kind_width, lanes),
                                     always_ready=True)),
            "last": In(1),
            "done": Out(1),
            "records": Out(data.ArrayLayout(SummaryKindLayout, N_KINDS)),
        })

    @property
    def ll_floor(self):
        """``max_ll`` of a kind without particles."""
        return -(1 << (self.r_layout["ll"].width - 1))

    @property
    def latency(self):
        """Cycles from a beat accepted on ``i`` to ``records`` including it: the beat's
        register, the per-kind candidates', one per level of the lane tree
        (log2(lanes)), the accumulators."""
        return 3 + self.lg

    def elaborate(self, platform):
        m = Module()
        L, cap = self.lanes, self.capacity
        llw = self.r_layout["ll"].width
        beat = self.i.payload

        # stage 0: the beat (data without reset), each lane's kind decoded per kind
        ll = [Signal(signed(llw), name=f"ll_l{j}", reset_less=True) for j in range(L)]
        fl = [Signal(N_FLAGS, name=f"flags_l{j}", reset_less=True) for j in range(L)]
        hit = [[Signal(name=f"hit_k{k}_l{j}") for j in range(L)] for k in range(N_KINDS)]
        start, last = Signal(name="start_s0"), Signal(name="last_s0")
        m.d.sync += [start.eq(self.start), last.eq(self.i.valid & self.last)]
        for j in range(L):
            m.d.sync += [ll[j].eq(beat.results[j].ll), fl[j].eq(beat.results[j].flags[:N_FLAGS])]
            for k in range(N_KINDS):
                m.d.sync += hit[k][j].eq(self.i.valid & beat.ok[j] & (beat.kinds[j] == k))

        # stage 1, per kind: the candidates (hit, ll or the floor: a register of each kind's
        # own, so no ll bit fans out to every kind's comparator) and the count bits (all,
        # then per flag bit)
        ll_min = self.ll_floor
        best, counts = [], []
        for k in range(N_KINDS):
            row, bits = [], [[] for _ in range(1 + N_FLAGS)]
            for j in range(L):
                h = Signal(name=f"cand_hit_k{k}_l{j}")
                v = Signal(signed(llw), name=f"cand_k{k}_l{j}", reset_less=True)
                m.d.sync += [h.eq(hit[k][j]), v.eq(Mux(hit[k][j], ll[j], ll_min))]
                row.append((h, v))
                for c in range(1 + N_FLAGS):
                    b = Signal(name=f"cbit{c}_k{k}_l{j}")
                    m.d.sync += b.eq(hit[k][j] if c == 0 else hit[k][j] & fl[j][c - 1])
                    bits[c].append(b)
            best.append(row)
            counts.append(bits)
        start_1, last_1 = Signal(name="start_s1"), Signal(name="last_s1")
        m.d.sync += [start_1.eq(start), last_1.eq(last)]
        start, last = start_1, last_1
        level = 0
        while len(best[0]) > 1:  # the tree: pairs of lanes, one register level each
            level += 1
            for k in range(N_KINDS):
                best[k] = [self._larger(m, a, b, f"k{k}_v{level}_{n}", llw)
                           for n, (a, b) in enumerate(zip(best[k][::2], best[k][1::2]))]
                for c, row in enumerate(counts[k]):
                    sums = []
                    for n, (a, b) in enumerate(zip(row[::2], row[1::2])):
                        s = Signal(range((1 << level) + 1), name=f"k{k}_c{c}_v{level}_{n}")
                        m.d.sync += s.eq(a + b)
                        sums.append(s)
                    counts[k][c] = sums
            start_n, last_n = Signal(name=f"start_t{level}"), Signal(name=f"last_t{level}")
            m.d.sync += [start_n.eq(start), last_n.eq(last)]
            start, last = start_n, last_n
        m.d.comb += self.done.eq(last)

        # the accumulators: start (as it arrives) clears them
        for k in range(N_KINDS):
            mx = Signal(signed(llw), init=ll_min, name=f"max_ll_k{k}")
            cnt = [Signal(range(cap + 1), name=f"count_k{k}" if c == 0 else f"flag{c - 1}_k{k}")
                   for c in range(1 + N_FLAGS)]
            (h, v), = best[k]
            with m.If(start):
                m.d.sync += [mx.eq(ll_min), *[c.eq(0) for c in cnt]]
            with m.Else():
                m.d.sync += [c.eq(c + row[0]) for c, row in zip(cnt, counts[k])]
                with m.If(h & (v > mx)):
                    m.d.sync += mx.eq(v)
            rec = self.records[k]
            m.d.comb += [rec.max_ll.eq(mx), rec.count.eq(cnt[0])]
            m.d.comb += [rec.flag_count[b].eq(cnt[1 + b]) for b in range(N_FLAGS)]
        return m

    @staticmethod
    def _larger(m, a, b, name, width):
        """A registered tree node: (any hit, the larger ll among the hits) of two."""
        (ha, va), (hb, vb) = a, b
        h = Signal(name=f"{name}_hit")
        v = Signal(signed(width), name=name, reset_less=True)
        m.d.sync += [h.eq(ha | hb), v.eq(Mux(hb & (~ha | (vb > va)), vb, va))]
        return h, v
