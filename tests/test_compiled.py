"""golden/fixed/compiled.py: the graph compiled by Numba gives NumPy's evaluator's
outputs and overflow bits exactly, on near-surface, edge and saturating batches and on
per-row measurements (the move step's history batches)."""
import numpy as np
import pytest
from cases import edge_batch, saturating_measurement, surface_batch

import golden.fixed.dataflow as D
from golden.fixed.compiled import compile_graph
from golden.fixed.datapath import FixedModel, prepare_measurement, prepare_particles
from golden.model.kinds import KINDS
from golden.model.likelihood import Constants
from golden.model.prior import Noise

CLOSED = list(KINDS.values())[:3]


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
