"""golden/fixed/compiled.py: the graph compiled by Numba gives NumPy's evaluator's
outputs and overflow bits exactly, on near-surface, edge and saturating batches and on
per-row measurements (the move step's history batches)."""
import numpy as np
import pytest
from cases import edge_batch, saturating_measurement, surface_batch
from common import CLOSED

import golden.fixed.dataflow as D
from golden.fixed.compiled import compile_graph
from golden.fixed.host import prepare_measurement, prepare_particles
from golden.fixed.model import FixedModel
from golden.model.likelihood import Constants
from golden.model.prior import Noise


def _batches(noise, seed):
    const = Constants.from_noise(noise)
    rng = np.random.default_rng(seed)
    code, *geo, meas = surface_batch(rng, 3000, CLOSED)
    code = np.where(np.arange(code.size) % 9 == 0, -1, code)
    out = [(prepare_particles(code, *geo, general=False), prepare_measurement(meas, const))]
    for _ in range(4):
        *geo, meas = edge_batch(rng, CLOSED)
        regs = prepare_particles(*geo, general=False)
        out.append((regs, prepare_measurement(meas, const)))
        out.append((regs, prepare_measurement(saturating_measurement(meas), const)))
    return out


@pytest.mark.parametrize("distance", [0.0005, 0.0025])
def test_compiled_graph_equals_numpy(distance, monkeypatch):
    noise = Noise(distance=distance)
    graph = FixedModel(noise, general=False).graph
    run = compile_graph(graph)
    assert run is not None  # the closed-form lane fits int64
    flagged = 0
    for regs, mregs in _batches(noise, 3):
        for masked in (True, False):
            monkeypatch.setattr(D, "COMPILED_MIN_ROWS", None)
            want, want_ovf = D.evaluate(graph, regs, mregs, masked=masked)
            got, got_ovf = run(regs, mregs)
            for k in want:
                bad = np.flatnonzero(want[k] != got[k])
                assert bad.size == 0, f"{k} differs at {bad[:5]}: {want[k][bad[:5]]} vs {got[k][bad[:5]]}"
            assert np.array_equal(want_ovf, got_ovf)
        flagged += int(want_ovf.sum())
    assert flagged > 0  # the saturating measurements were there


def test_per_row_measurements_and_the_switch(monkeypatch):
    """evaluate() takes the compiled path from COMPILED_MIN_ROWS rows on, with a
    measurement per row, and still rejects out-of-range inputs."""
    noise = Noise(distance=0.0005)
    graph = FixedModel(noise, general=False).graph
    (regs, m1), (_, m2) = _batches(noise, 4)[0], _batches(noise, 5)[0]
    n = regs["kind"].size
    meas = {k: np.where(np.arange(n) % 2 == 0, m1[k], m2[k]) for k in m1}
    monkeypatch.setattr(D, "COMPILED_MIN_ROWS", None)
    want, _ = D.evaluate(graph, regs, meas)
    monkeypatch.setattr(D, "COMPILED_MIN_ROWS", 1)
    got, _ = D.evaluate(graph, regs, meas)
    assert all(np.array_equal(want[k], got[k]) for k in want)
    with pytest.raises(ValueError, match="'kind' has values outside"):
        D.evaluate(graph, {**regs, "kind": regs["kind"] + 100}, meas)


def test_a_graph_too_wide_for_int64_stays_numpy():
    """The bisection lane has words beyond 62 bits: no compiled kernel, NumPy's path."""
    assert compile_graph(FixedModel(Noise(), general=True).graph) is None


def test_scale_is_the_value_times_two_to_the_k_saturated_in_both_evaluators():
    """``Graph.scale`` (the bisection's block exponent): x 2**k, rounded half up for k < 0,
    saturated and flagged beyond the format, equal in NumPy and the compiled kernel."""
    g = D.Graph()
    x = g.input("x", D.Fmt(12, 4))
    g.output("up", g.scale(x, 3, D.Fmt(12, 4)))
    g.output("down", g.scale(x, -2, D.Fmt(12, 4)))
    xs = np.arange(-2048, 2048, dtype=np.int64)
    out, ovf = D.evaluate(g, {"x": xs}, {}, masked=False)
    want_up = np.clip(xs * 8, -2048, 2047)
    assert np.array_equal(out["up"], want_up) and np.array_equal(out["down"], (xs + 2) >> 2)
    assert np.array_equal(ovf, (xs * 8 < -2048) | (xs * 8 > 2047))
    run = compile_graph(g)
    c_out, c_ovf = run({"x": xs}, {}, {})
    assert all(np.array_equal(c_out[k], out[k]) for k in out) and np.array_equal(c_ovf, ovf)


def _wire_and_fits_graph(guard_both_sides=True):
    """x (s12.4): its half and a widening by wires; doubled where |x| < 64 by a scale
    built as fitting under that guard (only x >= -64 with ``guard_both_sides`` False)."""
    g = D.Graph()
    x = g.input("x", D.Fmt(12, 4))
    g.output("half", g.wire(x, D.Fmt(12, 5), -1))
    g.output("wide", g.wire(x, D.Fmt(16, 6)))
    small = g.not_(g.lt(x, g.const(-64.0, x.fmt)))
    if guard_both_sides:
        small = g.and_(g.lt(x, g.const(64.0, x.fmt)), small)
    with g.guard(small):
        up = g.scale(x, 1, x.fmt, fits=True)
    g.output("up", g.mux(small, up, x))
    return g


def test_wires_and_a_fitting_scale_in_both_evaluators(monkeypatch):
    """``Graph.wire`` (an average's halving, an exact widening: the same bits) is x 2**k;
    a ``scale`` built as fitting under its guard (the bisection's doubling while the
    coefficients are small) is x 2**k where its guard holds and flags nothing, in NumPy
    (masked or not) and the compiled kernel. A wire that would not be exact, or a fitting
    scale that clips where its guard holds, is an error, not a silent wrap."""
    monkeypatch.setattr(D, "COMPILED_MIN_ROWS", None)  # evaluate: NumPy's path
    g = _wire_and_fits_graph()
    xs = np.arange(-2048, 2048, dtype=np.int64)
    want_up = np.where((xs >= -1024) & (xs < 1024), 2 * xs, xs)
    run = compile_graph(g)
    for out, ovf in [D.evaluate(g, {"x": xs}, {}, masked=m) for m in (True, False)] + [run({"x": xs}, {}, {})]:
        assert np.array_equal(out["half"], xs) and np.array_equal(out["wide"], xs << 2)
        assert np.array_equal(out["up"], want_up) and not ovf.any()
    x = g.inputs["x"]
    for fmt, k in ((D.Fmt(11, 4), 0), (D.Fmt(12, 3), 0), (D.Fmt(12, 4), 1)):
        with pytest.raises(ValueError, match="does not hold"):
            g.wire(x, fmt, k)
    bad = _wire_and_fits_graph(guard_both_sides=False)  # x in [64, 128) doubled: clips
    for masked in (True, False):
        with pytest.raises(AssertionError, match="clips on 1024 of those rows"):
            D.evaluate(bad, {"x": xs}, {}, masked=masked)
    with pytest.raises(AssertionError, match="built as fitting where its guard holds"):
        compile_graph(bad)({"x": xs}, {}, {})


def test_a_rounding_carry_past_the_top_is_flagged():
    """A cast to fewer fractional bits and as many integer bits: the largest values round
    up past the range, so it saturates and is flagged (both evaluators)."""
    g = D.Graph()
    x = g.input("x", D.Fmt(10, 4))
    g.output("y", g.cast(x, D.Fmt(8, 2)))
    xs = np.arange(-512, 512, dtype=np.int64)
    want = np.minimum((xs + 2) >> 2, 127)
    for out, ovf in (D.evaluate(g, {"x": xs}, {}, masked=False), compile_graph(g)({"x": xs}, {}, {})):
        assert np.array_equal(out["y"], want) and np.array_equal(ovf, (xs + 2) >> 2 > 127)
