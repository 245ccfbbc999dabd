"""The particle store: particle records and, apart, their kinds, in block RAM."""
from amaranth.hdl import Module, unsigned
from amaranth.lib import data, wiring
from amaranth.lib.memory import Memory
from amaranth.lib.wiring import In, Out

from ..util import check_int

__all__ = ["ParticleStore", "check_geometry"]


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


class ParticleStore(wiring.Component):
    """``capacity`` particle records in ``lanes`` memories (particle i in memory
    ``i % lanes`` at address ``i // lanes``), read a beat (``lanes`` records) at a time;
    the kinds again in memories of their own, read by the result pipeline.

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
        The beat read when ``rd_en`` (1-cycle latency): ``rd_data[j]`` is particle
        ``lanes * rd_addr + j``.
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
        lg, ko, kw = self.lg, self.kind_offset, self.kind_width
        for j in range(self.lanes):
            pmem = Memory(shape=unsigned(self.p_layout.size), depth=self.depth, init=[])
            kmem = Memory(shape=unsigned(kw), depth=self.depth, init=[])
            m.submodules[f"particles{j}"], m.submodules[f"kinds{j}"] = pmem, kmem
            p_wr, p_rd = pmem.write_port(), pmem.read_port()
            k_wr, k_rd = kmem.write_port(), kmem.read_port()
            bank = (self.wr_index[:lg] == j) if lg else 1
            m.d.comb += [p_wr.addr.eq(self.wr_index[lg:]), p_wr.data.eq(self.wr_data),
                         p_wr.en.eq(self.wr_en & bank),
                         k_wr.addr.eq(self.wr_index[lg:]), k_wr.data.eq(self.wr_data[ko:ko + kw]),
                         k_wr.en.eq(self.wr_en & bank),
                         p_rd.addr.eq(self.rd_addr), p_rd.en.eq(self.rd_en),
                         self.rd_data[j].eq(p_rd.data),
                         k_rd.addr.eq(self.kind_addr), k_rd.en.eq(1),
                         self.kind_data[j].eq(k_rd.data)]
        return m
