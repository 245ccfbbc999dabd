"""The particle store: particle records and, apart, their kinds, in block RAM."""
from amaranth.hdl import Cat, Module, Signal, unsigned
from amaranth.lib import data, wiring
from amaranth.lib.memory import Memory
from amaranth.lib.wiring import In, Out

from ..util import check_int, copies

__all__ = ["ParticleStore", "check_geometry", "read_slices", "READ_LATENCY"]

#: Cycles (with ``rd_en``) from ``ParticleStore.rd_addr`` to ``rd_data``.
READ_LATENCY = 2
EBR_BITS = 18 * 1024  # an ECP5 DP16KD
EBRS_PER_COPY = 8     # block RAMs one copy of an address drives, about


def check_geometry(lanes, capacity):
    """Check ``lanes`` (a power of two, 1..16) and ``capacity`` (a multiple of
    ``lanes``, at most 2**24); return log2(lanes)."""
    check_int("lanes", lanes, 1, 16)
    if lanes & (lanes - 1):
        raise ValueError(f"lanes must be a power of two, not {lanes}")
    check_int("capacity", capacity, lanes, 1 << 24)
    if capacity % lanes:
        raise ValueError(f"capacity ({capacity}) must be a multiple of lanes ({lanes})")
    return lanes.bit_length() - 1


def read_slices(width, depth):
    """The column slices ``(lo, hi)`` a lane's particle memory (``width`` bits,
    ``depth`` rows) is split into, each with its own copy of the addresses: about
    ``EBRS_PER_COPY`` block RAMs each, whole multiples of 36 bits (every ECP5 block RAM
    width divides 36, so the split costs no block RAM)."""
    per = max(36, EBRS_PER_COPY * EBR_BITS // depth // 36 * 36)
    return [(lo, min(lo + per, width)) for lo in range(0, width, per)]


class ParticleStore(wiring.Component):
    """``capacity`` particle records in ``lanes`` memories (particle i in memory
    ``i % lanes`` at address ``i // lanes``), read a beat (``lanes`` records) at a time;
    the kinds again in memories of their own, read by the result pipeline.

    For timing the particle memories are split by columns (``read_slices``), each slice
    with its own registered copy of the read address and of the write port, so that no
    register drives all the block RAMs across the die: reads take ``READ_LATENCY``
    (2) cycles, writes land a cycle after ``wr_en``.

    Parameters
    ----------
    p_layout : data.StructLayout
        The particle record (``hdl.wire.particle_layout``), with a field ``kind``.
    lanes : int, a power of two, 1..16
    capacity : int, a multiple of ``lanes``

    Members
    -------
    wr_index : In(range(capacity))
        Particle index of a write (``wr_en``): the record ``wr_data``.
    wr_data : In(p_layout.size)
    wr_en : In(1)
    rd_addr : In(range(capacity // lanes))
        The beat read (a pipeline of ``READ_LATENCY`` stages that moves where
        ``rd_en``): ``rd_data[j]`` is particle ``lanes * rd_addr + j``.
    rd_en : In(1)
    rd_data : Out(data.ArrayLayout(p_layout.size, lanes))
    kind_addr : In(range(capacity // lanes))
        The beat of kinds read each cycle (1-cycle latency) into ``kind_data``.
    kind_data : Out(data.ArrayLayout(kind width, lanes))
    """

    def __init__(self, p_layout, lanes, capacity):
        self.lg = check_geometry(lanes, capacity)
        if "kind" not in p_layout.members:
            raise ValueError("the particle layout has no field 'kind'")
        self.p_layout, self.lanes, self.capacity = p_layout, lanes, capacity
        self.depth = capacity // lanes
        self.slices = read_slices(p_layout.size, self.depth)
        kind = p_layout["kind"]
        self.kind_offset, self.kind_width = kind.offset, kind.width
        super().__init__({
            "wr_index": In(range(capacity)),
            "wr_data": In(p_layout.size),
            "wr_en": In(1),
            "rd_addr": In(range(self.depth)),
            "rd_en": In(1),
            "rd_data": Out(data.ArrayLayout(p_layout.size, lanes)),
            "kind_addr": In(range(self.depth)),
            "kind_data": Out(data.ArrayLayout(self.kind_width, lanes)),
        })

    def elaborate(self, platform):
        m = Module()
        L, lg, ko, kw = self.lanes, self.lg, self.kind_offset, self.kind_width
        S, addr = len(self.slices), range(self.depth)
        # one copy of each address per slice of each lane; the data once
        rd_addr = copies(m, "rd_addr_c", addr, L * S, self.rd_addr, self.rd_en)
        wr_addr = copies(m, "wr_addr_c", addr, L * S, self.wr_index[lg:])
        wr_data = Signal(self.p_layout.size, reset_less=True)
        m.d.sync += wr_data.eq(self.wr_data)
        for j in range(L):
            bank = (self.wr_index[:lg] == j) if lg else 1
            wr_en = copies(m, f"wr_en_l{j}_c", 1, S, self.wr_en & bank)
            reads = []
            for s, (lo, hi) in enumerate(self.slices):
                mem = Memory(shape=unsigned(hi - lo), depth=self.depth, init=[])
                m.submodules[f"particles{j}" + (f"_{s}" if S > 1 else "")] = mem
                wr, rd = mem.write_port(), mem.read_port()
                g = j * S + s
                m.d.comb += [wr.addr.eq(wr_addr[g]), wr.data.eq(wr_data[lo:hi]),
                             wr.en.eq(wr_en[s]), rd.addr.eq(rd_addr[g]), rd.en.eq(self.rd_en)]
                reads.append(rd.data)
            m.d.comb += self.rd_data[j].eq(Cat(*reads))

            kmem = Memory(shape=unsigned(kw), depth=self.depth, init=[])
            m.submodules[f"kinds{j}"] = kmem
            k_wr, k_rd = kmem.write_port(), kmem.read_port()
            m.d.comb += [k_wr.addr.eq(wr_addr[j * S]), k_wr.data.eq(wr_data[ko:ko + kw]),
                         k_wr.en.eq(wr_en[0]),
                         k_rd.addr.eq(self.kind_addr), k_rd.en.eq(1),
                         self.kind_data[j].eq(k_rd.data)]
        return m
