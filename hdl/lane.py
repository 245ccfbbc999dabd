"""The likelihood datapath in Amaranth: ``Lanes`` turns the dataflow graph of
``golden.fixed.lane.build_lane`` into ``lanes`` identical pipelines that accept one
particle each every ``ii`` clocks (the initiation interval; 1 by default, and then every
product has its own multiplier; with ``ii`` > 1 up to ``ii`` products of one tiling share
one, each reading its operands at its own phase of a counter modulo ``ii``).

Every graph operation becomes registered logic with the latency ``hdl.schedule``
assigns it (a product: a registered full product, then round/saturate; a divider or a
square root: ``digits`` result bits per stage, the stages of ``hdl.arith``), or, with
``chain``, runs of up to ``chain`` additions, casts and muxes share one register at
their end (the ones before it are combinational). Operations are scheduled
as soon as their operands are ready and operands are delayed to meet: short delays in
registers, long ones (waiting for the bisection) in ``lib.memory`` circular buffers,
which are block RAM on the FPGA. The saturation bits of the operations, each gated by
its guard, are ORed into an overflow flag as they appear.

Backpressure stalls the whole pipeline: ``en = ~o.valid | o.ready`` clocks every
register and memory, and ``i.ready`` is ``en`` at phase 0. The measurement (``meas``) is a plain input
that must hold while particles of that measurement are in flight. A loadable table
(the cone normaliser's) is a block RAM per lane, all written through one ``table``
port while no particle is in flight.
"""
from amaranth.hdl import Cat, Const, Module, Mux, Signal, signed, unsigned
from amaranth.lib import data, stream, wiring
from amaranth.lib.memory import Memory
from amaranth.lib.wiring import In, Out

from golden.fixed import formats as FX
from golden.fixed.dataflow import Fmt, div_quotient_bits, scaled_fmt, sqrt_root_bits
from golden.fixed.ops import Op

from .arith import divider_iterated, divider_stages, sqrt_iterated, sqrt_stages
from .schedule import operand_bits, schedule, wider_first

MEMORY_DELAY_MIN = 4  # delays at least this long use a memory instead of registers
LUT_TILE_MAX = 8      # deep: a partial product with an operand this narrow is built in logic


def shape_of(fmt):
    return signed(fmt.width) if fmt.signed else unsigned(fmt.width)


def particle_layout(graph):
    return data.StructLayout({n: shape_of(x.fmt) for n, x in graph.inputs.items()
                              if x.attrs["scope"] == "particle"})


def meas_layout(graph):
    return data.StructLayout({n: shape_of(x.fmt) for n, x in graph.inputs.items()
                              if x.attrs["scope"] == "meas"})


def table_entry_layout(graph):
    """A SET_TABLE entry: one value of the loadable table's format (None: no table)."""
    tables = list(graph.tables.values())
    return data.StructLayout({"value": shape_of(tables[0].fmt)}) if tables else None


def table_signature(graph):
    """The write port of the graph's loadable table (one entry per cycle while ``en``),
    or None when it has none."""
    tables = list(graph.tables.values())
    if not tables:
        return None
    if len(tables) > 1:
        raise ValueError(f"the lane serves one loadable table, not {len(tables)}")
    n = tables[0]
    return wiring.Signature({"addr": Out(range(len(n.attrs["table"]))), "data": Out(shape_of(n.fmt)),
                             "en": Out(1)})


def result_layout(graph):
    return data.StructLayout({"ll": shape_of(graph.outputs["ll"].fmt),
                              "r": shape_of(graph.outputs["r"].fmt), "flags": unsigned(8)})


def _cast(m, x, a, fmt, name, clamp=True):
    """(value, clipped) expressions of x (format a) cast to fmt: golden.fixed.dataflow.cast_int.

    The range test looks at the bits above the target width (all equal to the sign:
    in range), a tree of gates rather than two comparators' carry chains. ``clamp``
    False: a value that fits by construction (a ``scale``'s ``fits``), its low bits."""
    s = fmt.frac - a.frac
    if s > 0:
        x = x << s
    elif s < 0:
        x = (x >> -s) + x[-s - 1]
    shape = x.shape()
    if not clamp:  # narrower than fmt: as it is (extended by its own sign); else its low bits
        if shape.width < fmt.width:
            return x, Const(0, 1)
        return (x[:fmt.width].as_signed() if fmt.signed else x[:fmt.width]), Const(0, 1)
    if not fmt.signed:
        hi, lo = x > fmt.hi, x < fmt.lo
        return Mux(hi, fmt.hi, Mux(lo, fmt.lo, x)), hi | lo
    w = fmt.width
    if shape.width < w or (shape.signed and shape.width == w):
        return x, Const(0, 1)  # cannot leave the range
    top = x[w - 1:]
    neg = x[-1] if shape.signed else Const(0, 1)
    in_range = (top == 0) | (top == (1 << len(top)) - 1) if shape.signed else (top == 0)
    return Mux(in_range, x[:w].as_signed(), Mux(neg, fmt.lo, fmt.hi)), ~in_range


def _align(x, a, frac):
    return x << (frac - a.frac) if frac > a.frac else x


class Lanes(wiring.Component):
    """``lanes`` copies of the datapath ``graph`` in lockstep.

    Members
    -------
    i : In(stream.Signature(ArrayLayout(particle_layout(graph), lanes)))
    meas : In(meas_layout(graph))
    o : Out(stream.Signature(ArrayLayout(result_layout(graph), lanes)))
    table : In(table_signature(graph))
        Only when the graph has a loadable table: written into every lane's copy.

    ``digits``: divider and square-root bits a stage; ``deep``: the board's placement
    registers (``hdl.schedule.latency``); ``chain``: additions, casts and muxes in series
    between registers (``hdl.schedule.schedule``; 0, the default: one each); ``ii``: a
    particle every ``ii`` cycles (``i.ready`` is low in between), ``ii`` products a
    multiplier, ``ii`` stages a divider's or square root's unit.
    """

    def __init__(self, graph, lanes=1, digits=2, deep=False, chain=0, ii=1):
        if not isinstance(lanes, int) or lanes < 1:
            raise ValueError(f"lanes must be a positive integer, not {lanes!r}")
        if digits not in (1, 2, 3, 4):
            raise ValueError(f"digits (result bits per divider/sqrt stage) must be 1-4, not {digits!r}")
        self.digits, self.deep, self.chain, self.ii = digits, bool(deep), chain, ii
        missing = {"ll", "r"} - set(graph.outputs)
        if missing:
            raise ValueError(f"the graph has no output {sorted(missing)}")
        self.graph, self.lanes = graph, lanes
        self._timing = schedule(graph, digits, self.deep, chain, ii)
        members = {
            "i": In(stream.Signature(data.ArrayLayout(particle_layout(graph), lanes))),
            "meas": In(meas_layout(graph)),
            "o": Out(stream.Signature(data.ArrayLayout(result_layout(graph), lanes))),
        }
        if table_signature(graph) is not None:
            members["table"] = In(table_signature(graph))
        super().__init__(members)

    @property
    def timing_options(self):
        """(digits, deep, chain, ii): what, besides the graph and the lanes, makes this
        design (a simulation cache's key)."""
        return self.digits, self.deep, self.chain, self.ii

    @property
    def latency(self):
        """Cycles from an accepted particle to its result, without stalls."""
        return max(self._timing.time[n.index] for n in self.graph.outputs.values()) + 1

    def elaborate(self, platform):
        m = Module()
        en = Signal()
        m.d.comb += en.eq(~self.o.valid | self.o.ready)
        phase = _phase(m, en, self.ii, "phase")  # a particle enters at phase 0 only
        m.d.comb += self.i.ready.eq(en & (phase == 0))
        valid = self.i.valid & (phase == 0)
        for k in range(self.latency):
            v = self.o.valid if k == self.latency - 1 else Signal(name=f"valid_{k}")
            with m.If(en):
                m.d.sync += v.eq(valid)
            valid = v
        for lane in range(self.lanes):
            _LaneBuilder(m, en, self.graph, self._timing, self.i.payload[lane], self.meas,
                         self.o.payload[lane], f"l{lane}", self.digits, self.deep,
                         getattr(self, "table", None), self.ii).build(self.latency - 1)
        return m


def _phase(m, en, ii, name):
    """A counter of the enabled cycles modulo ii (0 when ii is 1). Every copy counts
    alike from reset, so each shared multiplier can have its own (fan-out)."""
    if ii == 1:
        return Const(0, 1)
    phase = Signal(range(ii), name=name)
    with m.If(en):
        m.d.sync += phase.eq(Mux(phase == ii - 1, 0, phase + 1))
    return phase


def _in_phase(phase, t, ii):
    """High in the cycles of time t's phase, modulo ii: a particle enters at phase 0, so
    time 0 is phase 1."""
    return phase == (1 + t) % ii


class _LaneBuilder:
    """Builds one lane of the graph into module ``m``: registers, delay lines, flags."""

    def __init__(self, m, en, graph, timing, p_in, meas, out, prefix, digits, deep, table=None, ii=1):
        self.digits, self.deep, self.table = digits, deep, table
        self.m, self.en, self.g = m, en, graph
        self.t, self.lat, self.tile = timing.time, timing.lat, timing.tile
        self.ii = ii
        self._shared = {}  # shared multiplier (group) -> (product, {member: its operands})
        self.p_in, self.meas, self.out, self.prefix = p_in, meas, out, prefix
        self.sig = {}  # node index -> signal at its own time
        self.taps = {}  # (node index, time) -> signal
        self._ptrs = {}  # delay-line depth -> its write pointer
        self._phase = None  # the delay registers' phase counter (ii > 1)

    def _sync(self, *stmts, en=None):
        with self.m.If(self.en if en is None else en):
            self.m.d.sync += list(stmts)

    def _reg(self, shape, name):
        return Signal(shape, name=f"{self.prefix}_{name}", reset_less=True)

    # -- delays -------------------------------------------------------------------
    def _plan_taps(self, t_out):
        need = {}
        for n in self.g.nodes:
            if self.t[n.index] is None:
                continue
            start = self.t[n.index] - self.lat[n.index]
            for a in n.args:
                if self.t[a.index] is not None and start > self.t[a.index]:
                    need.setdefault(a.index, set()).add(start)
            if n.saturates and n.guard is not None and self.t[n.guard.index] < self._clip_time(n):
                need.setdefault(n.guard.index, set()).add(self._clip_time(n))
        for n in self.g.outputs.values():
            if self.t[n.index] is not None and self.t[n.index] < t_out:
                need.setdefault(n.index, set()).add(t_out)
        return need

    def _delay(self, idx, times):
        """The taps of node idx at ``times``: a chain of register runs (short segments)
        and memories (long ones), built right after the node so consumers see them.

        With ``ii`` > 1 a value is there one cycle in ``ii`` (the particles' phase), so
        a run of d cycles takes ceil(d / ii) registers, each loaded at that phase and
        holding for ``ii`` cycles (a tap within the last one's hold takes no more)."""
        src = self.sig[idx]
        until = self.t[idx]  # the last cycle at which src holds the value
        for t in sorted(times):
            if t > until:
                d = t - until
                if d < MEMORY_DELAY_MIN:
                    load, runs = self._load_at(until), -(-d // self.ii)
                    for k in range(runs):
                        r = self._reg(src.shape(), f"n{idx}_t{until + k * self.ii + 1}")
                        self._sync(r.eq(src), en=load)
                        src = r
                    until += runs * self.ii
                else:
                    src, = self._memory_delay([idx], [src], until, d)
                    until = t
            self.taps[(idx, t)] = src

    def _load_at(self, t):
        """The enable of a register that takes a value there at cycle t: ``en``, and at
        ii > 1 only in t's phase."""
        if self.ii == 1:
            return self.en
        if self._phase is None:
            self._phase = _phase(self.m, self.en, self.ii, f"{self.prefix}_delay_phase")
        return self.en & _in_phase(self._phase, t, self.ii)

    def _memory_delay(self, members, srcs, t0, d):
        """A circular buffer of depth d (when deep: an input register, d - 2 and an output
        register: the memory's write data and its clock-to-out each get a cycle of their
        own, so neither spans the die)."""
        if self.deep:
            staged = []
            for i, src in zip(members, srcs):
                r = self._reg(src.shape(), f"n{i}_dlyin{t0 + 1}")
                self._sync(r.eq(src))
                staged.append(r)
            outs = self._memory_delay_raw(members, staged, t0 + 1, d - 2)
            regs = []
            for i, o in zip(members, outs):
                r = self._reg(o.shape(), f"n{i}_dly{t0 + d}")
                self._sync(r.eq(o))
                regs.append(r)
            return regs
        return self._memory_delay_raw(members, srcs, t0, d)

    def _memory_delay_raw(self, members, srcs, t0, d):
        width = sum(len(s) for s in srcs)
        mem = Memory(shape=unsigned(width), depth=d, init=[])
        tag = f"t{t0}_d{d}_n{members[0]}"
        self.m.submodules[f"{self.prefix}_dly_{tag}"] = mem
        wp, rp = mem.write_port(), mem.read_port()
        # write and read pointers, both registers (the read one runs a step ahead);
        # shared per depth in simulation, one pair per memory when deep (fan-out)
        key = (d, tag) if self.deep else d
        if key not in self._ptrs:
            # no reset: their relation (nxt one ahead) holds from configuration on
            ptr = Signal(range(d), name=f"{self.prefix}_ptr_{tag}", reset_less=True)
            nxt = Signal(range(d), init=1 % d, name=f"{self.prefix}_nxt_{tag}",
                         reset_less=True)
            self._sync(ptr.eq(nxt), nxt.eq(Mux(nxt == d - 1, 0, nxt + 1)))
            self._ptrs[key] = ptr, nxt
        ptr, nxt = self._ptrs[key]
        self.m.d.comb += [wp.addr.eq(ptr), wp.data.eq(Cat(*srcs)), wp.en.eq(self.en),
                          rp.addr.eq(nxt), rp.en.eq(self.en)]
        outs, pos = [], 0
        for s in srcs:
            part = rp.data[pos:pos + len(s)]
            outs.append(part.as_signed() if s.shape().signed else part)
            pos += len(s)
        return outs

    def at(self, node, time):
        """The value of ``node`` as it is at ``time``."""
        if self.t[node.index] is None or time == self.t[node.index]:
            return self.sig[node.index]
        return self.taps[(node.index, time)]

    def _clip_time(self, n):
        """When node n's clip bit is there: the cycle before its register, or its own
        cycle when it is chained (combinational)."""
        return self.t[n.index] - (1 if self.lat[n.index] else 0)

    # -- operations -----------------------------------------------------------------
    def build(self, t_out):
        for n in self.g.nodes:
            if n.op is Op.INPUT and n.attrs["scope"] == "particle":
                r = self._reg(shape_of(n.fmt), n.name)
                self._sync(r.eq(getattr(self.p_in, n.name)))
                self.sig[n.index] = r
            elif n.op is Op.INPUT:
                self.sig[n.index] = getattr(self.meas, n.name)
            elif n.op is Op.CONST:
                self.sig[n.index] = Const(n.attrs["value"], shape_of(n.fmt))
        need = self._plan_taps(t_out)
        for n in self.g.nodes:
            if n.op is Op.INPUT and n.attrs["scope"] == "particle" and n.index in need:
                self._delay(n.index, need[n.index])
        ovf_bits = {}  # time -> [clip & guard]
        for n in self.g.nodes:
            if n.op in (Op.INPUT, Op.CONST):
                continue
            clip = self._op(n)
            if n.index in need:
                self._delay(n.index, need[n.index])
            if clip is not None:
                t = self._clip_time(n)
                if n.guard is not None:
                    # a guard that settles after the node: hold the clip bit until then
                    while t < self.t[n.guard.index]:
                        c = self._reg(1, f"n{n.index}_clip_t{t + 1}")
                        self._sync(c.eq(clip))
                        clip, t = c, t + 1
                    clip = clip & self.at(n.guard, t)
                if self.deep and t < t_out:  # a register at the operation (fan-in)
                    c = self._reg(1, f"n{n.index}_clip_q")
                    self._sync(c.eq(clip))
                    clip, t = c, t + 1
                ovf_bits.setdefault(t, []).append(clip)
        self._finish(t_out, ovf_bits)

    def _op(self, n):
        """Build node n's logic; returns its clip bit (combinational, valid at
        ``_clip_time``), or None."""
        lat = self.lat[n.index]
        start = self.t[n.index] - lat
        args = [self.at(a, start) for a in n.args]
        fmts = [a.fmt for a in n.args]
        name = f"n{n.index}"
        m, op = self.m, n.op
        out = self._reg(shape_of(n.fmt), name)
        clip = None

        def emit(v):  # a chained operation is combinational, else it has its register
            if lat:
                self._sync(out.eq(v))
            else:
                m.d.comb += out.eq(v)
        if op in (Op.ADD, Op.SUB, Op.LT):
            frac = max(f.frac for f in fmts)
            x, y = (_align(a, f, frac) for a, f in zip(args, fmts))
            if op is Op.LT:
                emit(x < y)
            else:
                width = max(f.width + frac - f.frac for f in fmts) + 1
                s = x + y if op is Op.ADD else x - y
                if lat == 2:  # deep: the sum's carry chain, then the saturation's compares
                    r = Signal(signed(width), name=f"{self.prefix}_{name}_sum", reset_less=True)
                    self._sync(r.eq(s))
                    s = r
                v, clip = _cast(m, s, Fmt(width, frac), n.fmt, f"{self.prefix}_{name}")
                emit(v)
        elif op is Op.MUL:
            pw = fmts[0].width + fmts[1].width
            p = self._product(n, args, name)  # an integer of at least pw bits
            v, clip = _cast(m, p, Fmt(pw, fmts[0].frac + fmts[1].frac), n.fmt, f"{self.prefix}_{name}")
            self._sync(out.eq(v))
        elif op in (Op.CAST, Op.SCALE):  # a scale is a cast of the integer read k bits coarser
            a = fmts[0] if op is Op.CAST else scaled_fmt(fmts[0], n.attrs["k"])
            v, clip = _cast(m, args[0], a, n.fmt, f"{self.prefix}_{name}", clamp=not n.attrs.get("fits"))
            emit(v)
        elif op is Op.SHL:  # a barrel shifter by a measurement register
            self._sync(out.eq(args[0] << args[1]))
        elif op is Op.SHR:  # the combinational ones (golden.fixed.ops.COMBINATIONAL)
            out = args[0] >> n.attrs["k"]
        elif op is Op.WIRE:  # exact by construction: the bits, shifted
            out = args[0] << (n.fmt.frac - scaled_fmt(fmts[0], n.attrs["k"]).frac)
        elif op is Op.EQK:
            out = args[0] == n.attrs["k"]
        elif op is Op.AND:
            out = args[0] & args[1]
        elif op is Op.OR:
            out = args[0] | args[1]
        elif op is Op.NOT:
            out = ~args[0]
        elif op is Op.MUX:
            emit(Mux(args[0], args[1], args[2]))
        elif op is Op.LUT:
            table = n.attrs["table"]
            mem = Memory(shape=shape_of(n.fmt), depth=len(table), init=table)
            m.submodules[f"{self.prefix}_{name}_rom"] = mem
            if n.attrs["loadable"]:
                wp = mem.write_port()
                m.d.comb += [wp.addr.eq(self.table.addr), wp.data.eq(self.table.data),
                             wp.en.eq(self.table.en)]
            rp = mem.read_port()
            s = n.attrs["shift"]
            idx = Signal(signed(fmts[0].width + 2), name=f"{self.prefix}_{name}_idx")
            m.d.comb += idx.eq((args[0] - n.attrs["lo"] + (1 << (s - 1))) >> s)
            size = len(table)
            if size & (size - 1) == 0:  # in range: the sign and the bits above are zero
                bits = size.bit_length() - 1
                over = idx[bits:] != 0
                addr = Mux(over, Mux(idx[-1], 0, size - 1), idx[:bits])
            else:
                addr = Mux(idx < 0, 0, Mux(idx > size - 1, size - 1, idx))
            m.d.comb += [rp.addr.eq(addr), rp.en.eq(self.en)]
            out = rp.data
        elif op is Op.DIV:
            out, clip = self._div(n, args[0], args[1], fmts, name)
        elif op is Op.SQRT:
            out, clip = self._sqrt(n, args[0], fmts[0], name)
        else:
            raise AssertionError(op)
        self.sig[n.index] = out
        return clip if n.saturates else None

    def _product(self, n, args, name):
        """Product n's registered a * b; on a multiplier shared by ``ii`` products
        (``hdl.schedule``'s tile groups), its operands go to the multiplier's phase mux
        (a member's phase: when its operands are there) and all members read the one
        product, each at its own cycle."""
        if n.index not in self.tile:
            return self._multiply(*args, name)
        group, members, _ = self.tile[n.index]
        if group not in self._shared:
            ops = {i: tuple(Signal(signed(operand_bits(self.g.nodes[i].args[k].fmt)),
                                   name=f"{self.prefix}_n{i}_op{k}", reset_less=True)
                            for k in wider_first(self.g.nodes[i]))
                   for i in members}
            phase = _phase(self.m, self.en, self.ii, f"{self.prefix}_mul{group}_phase")
            a, b = ops[members[0]]
            for i in members[1:]:
                at_i = _in_phase(phase, self.tile[i][2], self.ii)
                a, b = Mux(at_i, ops[i][0], a), Mux(at_i, ops[i][1], b)
            self._shared[group] = self._multiply(a, b, f"mul{group}"), ops
        p, ops = self._shared[group]
        self.m.d.comb += [ops[n.index][j].eq(args[k]) for j, k in enumerate(wider_first(n))]
        return p

    def _multiply(self, a, b, name):
        a, b = (_as_signed(x) for x in (a, b))
        if self.deep:  # registered partial products and adder tree
            return self._partial_products(a, b, name)
        p = Signal(signed(len(a) + len(b)), name=f"{self.prefix}_{name}_prod", reset_less=True)
        self._sync(p.eq(a * b))
        return p

    def _partial_products(self, a, b, name):
        """a * b from 18 x 18 partial products (one MULT18X18D each): 17-bit unsigned
        chunks from the bottom, the top one signed, each tile with its own operand
        registers and two product registers (the second lets the placer bridge the
        distance to the adder tree); returns the partials' shifted sum."""
        def chunks(x):
            out, pos = [], 0
            while len(x) - pos > 18:
                out.append((x[pos:pos + 17], pos))
                pos += 17
            out.append((x[pos:].as_signed(), pos))
            return out
        terms = []
        for i, (xa, pa) in enumerate(chunks(a)):
            for j, (xb, pb) in enumerate(chunks(b)):
                tag = f"{self.prefix}_{name}_pp{i}{j}"
                ra = Signal(xa.shape(), name=f"{tag}_a", reset_less=True)
                rb = Signal(xb.shape(), name=f"{tag}_b", reset_less=True)
                pq = Signal(signed(len(xa) + len(xb) + 1), name=f"{tag}_q", reset_less=True)
                self._sync(ra.eq(xa), rb.eq(xb))
                if min(len(xa), len(xb)) <= LUT_TILE_MAX:
                    self._sync(pq.eq(self._lut_product(ra, rb, tag)))
                else:
                    pp = Signal(signed(len(xa) + len(xb) + 1), name=tag, reset_less=True)
                    self._sync(pp.eq(ra * rb), pq.eq(pp))
                terms.append(pq << (pa + pb))
        level = 0
        while len(terms) > 1:  # a registered adder tree, one carry chain a level
            nxt = []
            for k in range(0, len(terms) - 1, 2):
                r = Signal(signed(len(a) + len(b)), name=f"{self.prefix}_{name}_t{level}_{k}", reset_less=True)
                self._sync(r.eq(terms[k] + terms[k + 1]))
                nxt.append(r)
            if len(terms) % 2:
                r = Signal(signed(len(a) + len(b)), name=f"{self.prefix}_{name}_t{level}_x", reset_less=True)
                self._sync(r.eq(terms[-1]))
                nxt.append(r)
            terms, level = nxt, level + 1
        return terms[0]

    def _lut_product(self, x, y, tag):
        """x * y in logic, for a tile with a narrow operand (at most ``LUT_TILE_MAX``
        bits): one shifted row of the wide operand per bit of the narrow one (the top
        row subtracted when it is signed), summed by a tree of adders with a register
        half way (the two cycles of a multiplier tile).  No multiplier is inferred."""
        if len(x) < len(y):
            x, y = y, x
        n = len(y)
        rows = [Mux(y[k], x, 0) << k for k in range(n - 1)]
        top = Mux(y[n - 1], x, 0) << (n - 1)
        rows.append(-top if y.shape().signed else top)
        width = len(x) + n + 1

        def reduce(values, levels):
            for _ in range(levels):
                if len(values) == 1:
                    break
                values = [values[k] + values[k + 1] if k + 1 < len(values) else values[k]
                          for k in range(0, len(values), 2)]
            return values
        levels = max(1, (n - 1).bit_length())
        half = []
        for k, v in enumerate(reduce(rows, (levels + 1) // 2)):
            r = Signal(signed(width), name=f"{tag}_h{k}", reset_less=True)
            self._sync(r.eq(v))
            half.append(r)
        out, = reduce(half, levels)
        return out

    def _div(self, n, num, den, fmts, name):
        """hdl.arith's divider stages, ``digits`` quotient bits a stage; at ii > 1 each
        unit does ``ii`` stages' work in turn."""
        s = n.fmt.frac - fmts[0].frac + fmts[1].frac
        args = (self.m, self._sync, num, den, s, div_quotient_bits(n), n.fmt.lo, n.fmt.hi, self.digits)
        if self.ii == 1:
            value, clip = divider_stages(*args, f"{self.prefix}_{name}")
        else:  # the first unit takes over in the cycle after the operands are read
            first = self._unit_phase(n, 1, name)
            value, clip = divider_iterated(*args, self.ii, first, f"{self.prefix}_{name}")
        out = self._reg(shape_of(n.fmt), name)
        self._sync(out.eq(value))
        return out, clip

    def _unit_phase(self, n, offset, name):
        """High in the cycles, ``offset`` after op n reads its operands, in which the first
        unit of its divider or square root (ii > 1) takes over: a phase counter of its own
        (all count alike), as the units' input muxes are many."""
        phase = _phase(self.m, self.en, self.ii, f"{self.prefix}_{name}_phase")
        return _in_phase(phase, self.t[n.index] - self.lat[n.index] + offset, self.ii)

    def _sqrt(self, n, a, afmt, name):
        """hdl.arith's square-root stages on max(a, 0) << s (at ii > 1 a unit does ``ii``
        stages in turn), then saturate."""
        s = 2 * n.fmt.frac - afmt.frac
        rb = sqrt_root_bits(n)
        x = Mux(a < 0, 0, a) << s
        if self.ii == 1:
            root = sqrt_stages(self.m, self._sync, x, rb, self.digits, f"{self.prefix}_{name}")
        else:  # the first unit takes x in the cycle it is read
            first = self._unit_phase(n, 0, name)
            root = sqrt_iterated(self.m, self._sync, x, rb, self.digits, self.ii, first,
                                 f"{self.prefix}_{name}")
        v, clip = _cast(self.m, root, Fmt(rb + 1, n.fmt.frac), n.fmt, f"{self.prefix}_{name}")
        out = self._reg(shape_of(n.fmt), name)
        self._sync(out.eq(v))
        return out, clip

    def _finish(self, t_out, ovf_bits):
        """Overflow: OR of the gated clip bits, accumulated along the pipeline."""
        acc, t_acc = Const(0, 1), 0
        for t in sorted(ovf_bits):
            bits = ovf_bits[t]
            # bring the accumulator to time t, then add this time's bits
            while t_acc < t:
                r = self._reg(1, f"ovf_t{t_acc + 1}")
                self._sync(r.eq(acc))
                acc, t_acc = r, t_acc + 1
            acc = acc | _or_all(bits)
        while t_acc < t_out:
            r = self._reg(1, f"ovf_t{t_acc + 1}")
            self._sync(r.eq(acc))
            acc, t_acc = r, t_acc + 1
        flags = acc << 1  # FLAG_OVERFLOW
        assert FX.FLAG_OVERFLOW == 2
        for name, node in self.g.outputs.items():
            if name.startswith("flag_"):
                flags = flags | (self.at(node, t_out) << (int(name[5:]).bit_length() - 1))
        outs = {}
        for name in ("ll", "r"):
            v = self.at(self.g.outputs[name], t_out)
            if name in self.g.overflow_floor:
                v = Mux(acc, self.g.overflow_floor[name], v)
            outs[name] = v
        self.m.d.comb += [self.out.ll.eq(outs["ll"]), self.out.r.eq(outs["r"]),
                          self.out.flags.eq(flags)]


def _as_signed(x):
    """x as a signed value (an unsigned one a bit wider: ``hdl.schedule.operand_bits``)."""
    return x if x.shape().signed else Cat(x, Const(0, 1)).as_signed()


def _or_all(bits):
    out = bits[0]
    for b in bits[1:]:
        out = out | b
    return out
