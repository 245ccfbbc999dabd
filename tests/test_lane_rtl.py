# amaranth: UnusedElaboratable=no
"""The datapath in Amaranth's simulator and in Verilator equals the bit-accurate model
bit for bit, with random stalls on the output's ready, and the two simulators take the
same cycles; its latency and interface checks."""
import numpy as np
import pytest
from cases import edge_batch, saturating_measurement, surface_batch
from common import CLOSED
from streams import simulate

from golden.fixed import formats as FX
from golden.fixed.host import prepare_measurement, prepare_particles
from golden.fixed.model import FixedModel
from golden.fixed.ops import Op
from golden.model.kinds import KINDS
from golden.model.likelihood import Constants
from golden.model.prior import Noise
from hdl.lane import Lanes
from sim.harness import HarnessError, RtlDatapath

TABLE_NOISE = Noise(distance=0.0005, force=1.0, friction=0.15)  # a cone table other than the default
TABLE_CONST = Constants.from_noise(TABLE_NOISE)
ALL = list(KINDS.values())


def _batches(rng, kinds, n_surface, n_edge_rounds):
    """(particle regs, measurement regs) pairs: near-surface particles (a ninth with no
    contact), edge cases, and a measurement that saturates."""
    general = len(kinds) > 3
    out = []
    code, *geo, meas = surface_batch(rng, n_surface, kinds)
    code = np.where(np.arange(code.size) % 9 == 0, -1, code)
    out.append((prepare_particles(code, *geo, general=general), prepare_measurement(meas, TABLE_CONST)))
    for _ in range(n_edge_rounds):
        *geo, meas = edge_batch(rng, kinds)
        regs = prepare_particles(*geo, general=general)
        out.append((regs, prepare_measurement(meas, TABLE_CONST)))
        out.append((regs, prepare_measurement(saturating_measurement(meas), TABLE_CONST)))
    return out


def _check_equal(general, lanes, stall, n_surface, n_edge_rounds, seed, simulators=("amaranth",), **dut):
    """The batches through each simulator: every result equal to the model's, and the
    cycles of every batch the same in every simulator."""
    model = FixedModel(TABLE_NOISE, general=general)
    kinds = ALL if general else CLOSED
    batches = _batches(np.random.default_rng(seed), kinds, n_surface, n_edge_rounds)
    cycles = {}
    for simulator in simulators:
        with RtlDatapath(model.graph, lanes=lanes, stall=stall, seed=seed, simulator=simulator,
                         tables=model.tables, **dut) as rtl:
            cycles[simulator] = _compare(model, rtl, batches)
    first = cycles[simulators[0]]
    for simulator, c in cycles.items():
        assert c == first, f"{simulator} took {c} cycles per batch, {simulators[0]} {first}"
    return rtl.evaluations, rtl


def _compare(model, rtl, batches):
    cycles = []
    for regs, mregs in batches:
        want = model.evaluate_regs(regs, mregs)
        ll, r, flags, c = rtl.run(regs, mregs)
        for name, a, b in zip(("ll", "r", "flags"), want, (ll, r, flags)):
            bad = np.flatnonzero(a != b)
            assert bad.size == 0, (f"{rtl.simulator}: {name} differs at {bad[:5]}: model {a[bad[:5]]}, "
                                   f"rtl {b[bad[:5]]}")
        cycles.append(c)
    return cycles


def test_closed_form_lane_equals_model():
    total, rtl = _check_equal(general=False, lanes=1, stall=0.3, n_surface=300, n_edge_rounds=1, seed=1)
    assert total >= 500


def test_general_lane_equals_model_two_lanes():
    total, _ = _check_equal(general=True, lanes=2, stall=0.3, n_surface=60, n_edge_rounds=0, seed=2)
    assert total == 60


@pytest.mark.parametrize("digits", [1, 3])
def test_the_board_timing_configurations_equal_model(digits):
    """Deep pipelining (registered partial products and sums) and other radices; radix 2
    (digits 1) is the board's, which Verilator runs too, in the same cycles."""
    simulators = ("amaranth", "verilator") if digits == 1 else ("amaranth",)
    total, _ = _check_equal(general=False, lanes=1, stall=0.3, n_surface=200, n_edge_rounds=1,
                            seed=8 + digits, digits=digits, deep=True, simulators=simulators)
    assert total >= 400


def test_chained_lanes_equal_model_in_fewer_cycles():
    """Operation chaining (``chain``: up to 3 additions, casts and muxes between
    registers), saturations included, in both simulators: the board's deep radix-2 lane,
    exact, and shorter than with a register after every operation."""
    dut = dict(digits=1, deep=True)
    total, rtl = _check_equal(general=False, lanes=1, stall=0.3, n_surface=300, n_edge_rounds=1,
                              seed=17, simulators=("amaranth", "verilator"), chain=3, **dut)
    assert total >= 500
    assert rtl.latency < Lanes(FixedModel(TABLE_NOISE, general=False).graph, **dut).latency - 20


def test_chaining_registers_every_chain_th_operation():
    """A run of additions gets a register after every ``chain``-th; a product reads
    registered operands (a cycle later when its operand is chained); chain 0 is today's
    timing (every addition registered)."""
    from golden.fixed import dataflow as D
    from hdl.schedule import schedule
    g = D.Graph()
    x = g.input("x", D.Fmt(16, 8))
    adds = [x]
    for _ in range(5):
        adds.append(g.add(adds[-1], x, D.Fmt(16, 8)))
    prod = g.mul(adds[-1], x, D.Fmt(16, 8))
    timing = schedule(g, chain=3)
    t, lat = timing.time, timing.lat
    assert [lat[a.index] for a in adds[1:]] == [0, 0, 1, 0, 0]
    assert [t[a.index] for a in adds[1:]] == [0, 0, 1, 1, 1]
    assert t[prod.index] - lat[prod.index] == 2  # after the chained pair's register
    t0, lat0, _ = schedule(g)
    assert [lat0[a.index] for a in adds[1:]] == [1] * 5 and t0[prod.index] == 5 + 2
    with pytest.raises(ValueError, match="chain must be a non-negative integer"):
        schedule(g, chain=-1)


@pytest.mark.parametrize("ii", [2, 3])
def test_shared_multipliers_equal_model_a_particle_every_ii_cycles(ii):
    """Initiation interval ``ii``: up to ii products share a multiplier, each at its own
    phase; the board's deep lanes, two of them, chained, exact (ii 2 in both simulators)
    with stalls; without stalls a batch takes ii cycles a beat, and the lane has about
    1/ii of the tiles."""
    import re

    from amaranth.back import rtlil
    dut = dict(digits=1, deep=True, chain=3, ii=ii)
    simulators = ("amaranth", "verilator") if ii == 2 else ("amaranth",)
    total, _ = _check_equal(general=False, lanes=2, stall=0.3, n_surface=300, n_edge_rounds=1, seed=40 + ii,
                            simulators=simulators, **dut)
    assert total >= 500
    n = 200
    total, rtl = _check_equal(general=False, lanes=2, stall=0.0, n_surface=n, n_edge_rounds=0, seed=50 + ii, **dut)
    assert total == n and abs(rtl.cycles - (ii * n / 2 + rtl.latency)) < 40
    graph = FixedModel(TABLE_NOISE, general=False).graph
    tiles = [len(re.findall(r"cell \$mul ", rtlil.convert(Lanes(graph, **dict(dut, ii=k))))) for k in (1, ii)]
    assert tiles[1] <= tiles[0] / ii + 6


@pytest.mark.parametrize("deep", [False, True])
def test_unsigned_and_mixed_sign_products_alone_and_shared(deep):
    """Products with an unsigned operand (its top bit set) beside signed ones: as the
    multiplier takes them (an unsigned operand a zero bit wider), alone (ii 1) and on
    shared multipliers (ii 2), equal to ``evaluate``, with stalls."""
    from golden.fixed import dataflow as D
    g = D.Graph()
    u = g.input("u", D.Fmt(18, 10, signed=False))
    x = g.input("x", D.Fmt(18, 10))
    y = g.input("y", D.Fmt(30, 12))
    g.input("unused", D.Fmt(2, 0), "meas")
    out = D.Fmt(40, 10)
    g.output("ll", g.add(g.mul(u, x, out), g.mul(x, x, out), out))
    g.output("r", g.add(g.mul(y, u, out), g.mul(x, y, out), out))
    rng = np.random.default_rng(71)
    regs = {"u": rng.integers(1 << 17, 1 << 18, 300), "x": rng.integers(-(1 << 17), 1 << 17, 300),
            "y": rng.integers(-(1 << 29), 1 << 29, 300)}
    want, _ = D.evaluate(g, regs, {"unused": 0}, masked=False)
    for ii in (1, 2):
        with RtlDatapath(g, lanes=1, stall=0.3, digits=1, deep=deep, chain=2, ii=ii) as rtl:
            ll, r, _, _ = rtl.run(regs, {"unused": 0})
        assert np.array_equal(ll, want["ll"]) and np.array_equal(r, want["r"]), ii


@pytest.mark.parametrize("chain, ii", [(0, 1), (2, 1), (2, 2)])
def test_wires_fitting_scales_and_rounding_carries_equal_model(chain, ii):
    """The bisection step's new pieces in a lane: wires (a halving, a widening: no logic,
    no register), a doubling built as fitting under its guard (no clamp: its low bits)
    and casts whose rounding carries past the top (saturated, flagged), with stalls."""
    from golden.fixed import dataflow as D
    g = D.Graph()
    x, y = g.input("x", D.Fmt(12, 4)), g.input("y", D.Fmt(10, 4))
    g.input("unused", D.Fmt(2, 0), "meas")
    small = g.and_(g.lt(x, g.const(64.0, x.fmt)), g.not_(g.lt(x, g.const(-64.0, x.fmt))))
    with g.guard(small):
        up = g.scale(x, 1, x.fmt, fits=True)
    f = D.Fmt(24, 6)
    half = g.wire(g.add(x, g.cast(y, x.fmt), D.Fmt(13, 4)), D.Fmt(13, 5), -1)  # an average
    g.output("ll", g.sum([g.wire(half, f), g.wire(g.mux(small, up, x), f)], f))
    g.output("r", g.add(g.cast(y, D.Fmt(8, 2)), g.wire(x, D.Fmt(14, 5)), D.Fmt(16, 5)))
    rng = np.random.default_rng(chain + 10 * ii)
    regs = {"x": rng.integers(-2048, 2048, 300), "y": rng.integers(-512, 512, 300)}
    regs["y"][:20] = 511  # rounds past s8.2's top: flagged
    want, want_ovf = D.evaluate(g, regs, {"unused": 0}, masked=False)
    with RtlDatapath(g, stall=0.3, seed=ii, digits=1, deep=True, chain=chain, ii=ii) as rtl:
        ll, r, flags, _ = rtl.run(regs, {"unused": 0})
    assert np.array_equal(ll, want["ll"]) and np.array_equal(r, want["r"])
    assert np.array_equal(flags & FX.FLAG_OVERFLOW != 0, want_ovf) and want_ovf[:20].all()
    from hdl.schedule import schedule
    lat = schedule(g, digits=1, deep=True, chain=chain, ii=ii).lat
    free = [n for n in g.nodes if n.op is Op.WIRE or n.attrs.get("fits")]
    assert len(free) == 5 and all(lat[n.index] == 0 for n in free)  # no register, no chain slot
    assert not any(n.saturates for n in free)


@pytest.mark.parametrize("chain, ii", [(0, 2), (0, 3), (2, 2), (3, 3), (2, 4)])
def test_paced_delays_with_many_taps_equal_model(chain, ii):
    """At ii > 1 a delay run takes a register every ii cycles (``Lanes._delay``): a value
    read at many times (register runs, then a memory, then runs again; a chained source
    with several taps) is the model's, with stalls, and the paced registers are fewer."""
    import re

    from amaranth.back import rtlil

    from golden.fixed import dataflow as D
    g = D.Graph()
    x, w = g.input("x", D.Fmt(12, 0)), g.input("w", D.Fmt(12, 0))
    g.input("unused", D.Fmt(2, 0), "meas")
    f = D.Fmt(40, 0)
    ys = [x]
    for i in range(14):  # a long chain: x and w are read from its start to its end
        ys.append(g.add(ys[-1], g.const(i + 1, f) if i % 2 else w, f))
    v = g.add(x, w, f)  # a source with taps at several times
    zs = [g.scale(g.sub(ys[i], x, f), i, f) for i in (2, 3, 8, 9, 10, 14)]
    zs += [g.scale(g.add(ys[i], v, f), 2 * i, f) for i in (1, 5, 6, 13)]
    g.output("ll", g.sum(zs, D.Fmt(48, 0)))
    g.output("r", g.sub(ys[14], v, D.Fmt(24, 0)))
    rng = np.random.default_rng(ii)
    regs = {k: rng.integers(-2000, 2000, 60) for k in ("x", "w")}
    want, _ = D.evaluate(g, regs, {"unused": 0}, masked=False)
    with RtlDatapath(g, stall=0.3, seed=ii, chain=chain, ii=ii) as rtl:
        ll, r, _, _ = rtl.run(regs, {"unused": 0})
    assert np.array_equal(ll, want["ll"]) and np.array_equal(r, want["r"])
    delay_bits = r"wire width (\d+) .*_t\d+\n"  # the register runs' n<i>_t<time>
    regs_bits = [sum(int(b) for b in re.findall(delay_bits, rtlil.convert(Lanes(g, chain=chain, ii=k))))
                 for k in (1, ii)]
    assert regs_bits[1] < regs_bits[0]


@pytest.mark.parametrize("ii, digits", [(2, 1), (3, 1), (4, 1), (2, 2), (3, 3), (5, 2)])
def test_iterated_dividers_and_roots_equal_model(ii, digits):
    """At ii > 1 a divider's or a square root's unit does ii stages' work in turn
    (``hdl.arith.divider_iterated``, ``sqrt_iterated``), in a lane: quotients of every
    sign, zero divisors, quotients that saturate and roots their cast clips equal
    ``evaluate``, with stalls, at two start phases; and the units hold fewer register
    bits than the stages (the units' own cases: tests/test_hdl_arith.py)."""
    import re

    from amaranth.back import rtlil

    from golden.fixed import dataflow as D
    g = D.Graph()
    n, d = g.input("n", D.Fmt(20, 6)), g.input("d", D.Fmt(13, 8))
    a = g.input("a", D.Fmt(24, 10))
    g.input("unused", D.Fmt(2, 0), "meas")
    q1 = g.div(n, d, D.Fmt(19, 9))            # saturates often
    q2 = g.div(g.add(n, n, D.Fmt(21, 6)), d, D.Fmt(36, 12))  # later start, another phase
    r1 = g.sqrt(a, D.Fmt(9, 5))               # roots above s9.5: the cast clips them
    r2 = g.sqrt(g.add(a, a, D.Fmt(25, 10)), D.Fmt(22, 8))
    f = D.Fmt(48, 12)
    g.output("ll", g.sum([g.cast(x, f) for x in (q1, q2, r1)], f))
    g.output("r", g.sub(g.cast(r2, f), q2, f))
    rng = np.random.default_rng(100 + ii)
    size = 240
    regs = {"n": rng.integers(-(1 << 19), 1 << 19, size), "d": rng.integers(-(1 << 12), 1 << 12, size),
            "a": rng.integers(-(1 << 20), 1 << 23, size)}
    regs["d"][::7] = 0
    regs["d"][1::7] = rng.integers(-3, 4, regs["d"][1::7].size)
    regs["a"][2::9] = (1 << 23) - 1
    want, _ = D.evaluate(g, regs, {"unused": 0}, masked=False)
    with RtlDatapath(g, stall=0.3, seed=ii, digits=digits, chain=1, ii=ii) as rtl:
        ll, r, _, _ = rtl.run(regs, {"unused": 0})
    assert np.array_equal(ll, want["ll"]) and np.array_equal(r, want["r"])
    unit_bits = r"wire width (\d+) .*_(?:r|q|d|rem|root)\d+\n|wire width (\d+) .*_u\d+_\w+\n"
    bits = [sum(int(x or y) for x, y in re.findall(unit_bits, rtlil.convert(Lanes(g, digits=digits, ii=k))))
            for k in (1, ii)]
    assert bits[1] < 0.8 * bits[0], bits


def test_shared_multipliers_have_one_tiling_and_distinct_phases():
    from hdl.schedule import schedule, tiling
    graph = FixedModel(TABLE_NOISE, general=True).graph
    timing = schedule(graph, 1, True, chain=3, ii=4)
    groups = {}
    for i, (g, members, phase) in timing.tile.items():
        assert (timing.time[i] - timing.lat[i]) % 4 == phase and i in members
        groups[g] = members
    assert len(groups) < sum(n.op is Op.MUL for n in graph.nodes) / 3
    for members in groups.values():
        assert 1 <= len(members) <= 4
        assert len({tiling(graph.nodes[i]) for i in members}) == 1
        assert len({(timing.time[i] - timing.lat[i]) % 4 for i in members}) == len(members)
    with pytest.raises(ValueError, match="ii must be a positive integer"):
        schedule(graph, ii=0)


def test_verilator_two_lanes_equal_model():
    total, _ = _check_equal(general=False, lanes=2, stall=0.5, n_surface=999, n_edge_rounds=2, seed=12,
                            simulators=("verilator",))
    assert total >= 1200


@pytest.mark.slow
def test_20000_evaluations_bit_exact():
    """Every kind, random and edge cases, random output stalls: 16,000+ on the closed-form
    lane and 4,000+ on the full lane with the bisection, in both simulators (Amaranth's
    about 2 minutes; Verilator's build of the bisection lane about 4)."""
    both = ("amaranth", "verilator")
    n_fast, _ = _check_equal(general=False, lanes=1, stall=0.3, n_surface=15000, n_edge_rounds=4, seed=3,
                             simulators=both)
    n_full, _ = _check_equal(general=True, lanes=2, stall=0.3, n_surface=3200, n_edge_rounds=1, seed=4,
                             simulators=both)
    assert n_fast >= 16000 and n_full >= 4000 and n_fast + n_full >= 20000


@pytest.mark.slow
def test_the_board_configuration_20000_evaluations_bit_exact():
    """The bitstream's datapath itself: two lanes, deep, radix 2 (hdl.top.BoardTop with
    DEFAULT_LANES), 20,000+ evaluations of every closed-form kind with random stalls,
    in Verilator."""
    from hdl.top import DEFAULT_LANES
    total, _ = _check_equal(general=False, lanes=DEFAULT_LANES, stall=0.3, n_surface=19000,
                            n_edge_rounds=4, seed=21, digits=1, deep=True, simulators=("verilator",))
    assert total >= 20000


@pytest.mark.slow
def test_the_bisection_lane_on_shared_multipliers_equals_model():
    """The bisection lane as a general board configuration would build it: deep, radix
    2, chain 2 (the most that holds 60 MHz on a slice of four Bernstein steps,
    ``hdl.probe``: 66.5 MHz routed, 50.4 with 3; a step in about six registers, not nineteen) and a particle
    every 2 cycles (two products a multiplier); every kind, edge cases and saturations,
    random stalls (Amaranth's simulator, about 3 minutes)."""
    total, rtl = _check_equal(general=True, lanes=1, stall=0.3, n_surface=1000, n_edge_rounds=1, seed=27,
                              digits=1, deep=True, chain=2, ii=2)
    assert total >= 1500
    # chaining: 444 cycles where one register an operation takes 656 (12 steps and the chord)
    assert rtl.latency < 0.72 * Lanes(FixedModel(TABLE_NOISE, general=True).graph, digits=1, deep=True).latency


def test_latency_is_what_the_component_says():
    model = FixedModel(TABLE_NOISE, general=False)
    dut = Lanes(model.graph, lanes=1)
    rng = np.random.default_rng(5)
    code, *geo, meas = surface_batch(rng, 1, CLOSED)
    regs = prepare_particles(code, *geo, general=False)
    mregs = prepare_measurement(meas, TABLE_CONST)
    layout = dut.i.payload.shape()
    payload = layout.const([{k: int(v[0]) for k, v in regs.items()}])
    seen = []

    async def bench(ctx):
        ctx.set(dut.meas, dut.meas.shape().const(mregs))
        ctx.set(dut.o.ready, 1)
        ctx.set(dut.i.payload, payload)
        ctx.set(dut.i.valid, 1)
        await ctx.tick()  # accepted at this edge
        ctx.set(dut.i.valid, 0)
        for cycle in range(1, dut.latency + 5):
            if ctx.get(dut.o.valid):
                seen.append(cycle)
            await ctx.tick()

    simulate(dut, bench, period=1e-8)
    assert seen == [dut.latency]


def test_vcd_is_written_when_asked(tmp_path):
    model = FixedModel(TABLE_NOISE, general=False)
    path = tmp_path / "lane.vcd"
    rtl = RtlDatapath(model.graph, vcd=path)
    rng = np.random.default_rng(6)
    code, *geo, meas = surface_batch(rng, 4, CLOSED)
    rtl.run(prepare_particles(code, *geo, general=False), prepare_measurement(meas, TABLE_CONST))
    rtl.close()
    assert path.stat().st_size > 10_000 and b"$enddefinitions" in path.read_bytes()[:200_000]


def test_harness_rejects_bad_input():
    model = FixedModel(TABLE_NOISE, general=False)
    rng = np.random.default_rng(7)
    code, *geo, meas = surface_batch(rng, 3, CLOSED)
    regs, mregs = prepare_particles(code, *geo, general=False), prepare_measurement(meas, TABLE_CONST)
    with RtlDatapath(model.graph) as rtl:
        with pytest.raises(HarnessError, match="'c' is missing"):
            rtl.run({k: v for k, v in regs.items() if k != "c"}, mregs)
        with pytest.raises(HarnessError, match="must be integers"):
            rtl.run({**regs, "c": regs["c"].astype(float)}, mregs)
        with pytest.raises(HarnessError, match="outside"):
            rtl.run({**regs, "kind": regs["kind"] + 100}, mregs)
        with pytest.raises(HarnessError, match="shape"):
            rtl.run({**regs, "c": regs["c"][:2]}, mregs)
        with pytest.raises(HarnessError, match="'mu' is missing"):
            rtl.run(regs, {k: v for k, v in mregs.items() if k != "mu"})
    with pytest.raises(HarnessError, match="closed"):
        rtl.run(regs, mregs)
    with pytest.raises(HarnessError, match="stall"):
        RtlDatapath(model.graph, stall=1.5)
    with pytest.raises(HarnessError, match="unknown simulator 'iverilog'"):
        RtlDatapath(model.graph, simulator="iverilog")
    with pytest.raises(HarnessError, match="VCD"):
        RtlDatapath(model.graph, simulator="verilator", vcd="x.vcd")
    with pytest.raises(ValueError, match="lanes"):
        Lanes(model.graph, lanes=0)


def test_board_lane_multipliers_fit_the_dsp_budget():
    """The board's deep lane: every remaining multiply fits one MULT18X18D, and the
    tiles with an operand of 8 bits or less are logic, leaving 45, so two lanes take 90
    of the ECP5-85F's 156 (138 routed badly; the 9-bit tiles in logic cost a lane about
    6,000 LUT4; each z-score is one tile, its residue shifted by the noise constant's
    exponent; 2 of the tiles are the tip moment's noise correction squared; the closed
    forms' one axis column takes 3 products where R_e^T d took 9)."""
    import re

    from amaranth.back import rtlil
    graph = FixedModel(TABLE_NOISE, general=False).graph
    text = rtlil.convert(Lanes(graph, digits=1, deep=True))
    widths = [(int(a), int(b)) for a, b in re.findall(
        r"cell \$mul \S+\n(?:\s+parameter \\\w+ \d+\n)*?\s+parameter \\A_WIDTH (\d+)\n"
        r"(?:\s+parameter \\\w+ \d+\n)*?\s+parameter \\B_WIDTH (\d+)", text)]
    assert len(widths) == 45 and all(a <= 18 and b <= 18 for a, b in widths)
    shallow = rtlil.convert(Lanes(graph, digits=2))
    assert len(re.findall(r"cell \$mul ", shallow)) == 34  # whole products, 1-4 tiles each


@pytest.mark.parametrize("simulator", ["amaranth", "verilator"])
def test_the_loaded_table_is_the_one_evaluated(simulator):
    """The cone table is run-time data: a lane left with its default (Noise()'s) differs
    from the model of another friction and force; loaded with that model's, it equals it."""
    model = FixedModel(TABLE_NOISE, general=False)
    rng = np.random.default_rng(13)
    code, *geo, meas = surface_batch(rng, 200, CLOSED)
    regs, mregs = prepare_particles(code, *geo, general=False), prepare_measurement(meas, TABLE_CONST)
    want = model.evaluate_regs(regs, mregs)[0]
    with RtlDatapath(model.graph, simulator=simulator) as rtl:
        default = rtl.run(regs, mregs)[0]
        rtl.load_table("cone_norm", model.tables["cone_norm"])
        loaded = rtl.run(regs, mregs)[0]
        with pytest.raises(HarnessError, match="table 'cone_norm' must be 512"):
            rtl.load_table("cone_norm", model.tables["cone_norm"][:10])
        with pytest.raises(HarnessError, match="no loadable table 'x'"):
            rtl.load_table("x", model.tables["cone_norm"])
    assert np.count_nonzero(default != want) > 100
    assert np.array_equal(loaded, want)


def test_scale_in_the_lane_equals_the_model_saturation_included():
    """``Graph.scale`` (a block exponent's shift) in logic: x 2**3 saturating and flagged,
    x 2**-2 rounded, against ``evaluate`` on every 12-bit value, with stalls."""
    from golden.fixed import dataflow as D
    g = D.Graph()
    x = g.input("x", D.Fmt(12, 4))
    g.input("unused", D.Fmt(2, 0), "meas")
    g.output("ll", g.scale(x, 3, D.Fmt(12, 4)))
    g.output("r", g.scale(x, -2, D.Fmt(12, 4)))
    xs = np.arange(-2048, 2048, dtype=np.int64)
    want, ovf = D.evaluate(g, {"x": xs}, {"unused": 0}, masked=False)
    with RtlDatapath(g, lanes=1, stall=0.3) as rtl:
        ll, r, flags, _ = rtl.run({"x": xs}, {"unused": 0})
    assert np.array_equal(ll, want["ll"]) and np.array_equal(r, want["r"])
    assert np.array_equal((flags & FX.FLAG_OVERFLOW) != 0, ovf)


def test_the_timing_probe_is_the_bisection_steps_chained(capsys):
    """``hdl.probe``'s slice (four Bernstein steps, chained by 2 as the probe builds it)
    equals ``evaluate`` on random coefficients, with stalls; bad options are refused."""
    from golden.fixed import dataflow as D
    from golden.fixed.bisection import step_fmt
    from hdl.probe import bisection_slice, main
    g = bisection_slice(4)
    rng = np.random.default_rng(61)
    f = step_fmt(0)
    regs = {f"b{m}": rng.integers(f.lo // 2, f.hi // 2, 400) for m in range(7)}
    regs["outside"] = rng.integers(0, 2, 400)
    want, _ = D.evaluate(g, regs, {"unused": 0}, masked=False)
    with RtlDatapath(g, lanes=1, stall=0.3, digits=1, deep=True, chain=2) as rtl:
        ll, r, _, _ = rtl.run(regs, {"unused": 0})
    assert np.array_equal(ll, want["ll"]) and np.array_equal(r, want["r"])
    assert len(np.unique(r)) > 8  # the steps go both ways
    with pytest.raises(SystemExit):
        main(["--chain", "-1"])
    assert "--chain must be >= 0" in capsys.readouterr().err
