"""``make sim`` (quadpf.simulate) on a short stretch: the rtl result equals the
fixed one in either simulator, and sim.json carries the figures docs/interfaces.md lists."""
import json

import pytest

from quadpf.simulate import main

KEYS = {"simulator", "particles", "steps", "rtl_identical_to_fixed", "map_agreement_fixed_float",
        "map_accuracy", "cycles", "cycles_per_second", "wall_s"}


@pytest.mark.parametrize("simulator,jobs", [("verilator", 2), ("amaranth", 1)])
def test_sim_writes_its_summary(simulator, jobs, tmp_path, capsys):
    out = tmp_path / "sim"
    assert main(["--steps", "70", "--particles", "24", "--simulator", simulator, "--jobs", str(jobs),
                 "--out", str(out), "--quiet"]) == 0
    s = json.loads((out / "sim.json").read_text())
    assert KEYS <= set(s) and s["simulator"] == simulator and s["steps"] == 70
    assert s["rtl_identical_to_fixed"] is True and set(s["map_accuracy"]) == {"float", "fixed", "rtl"}
    assert s["cycles"] >= 70 * 24 and s["cycles_per_second"] > 0
    assert {"rtl_build", "float", "fixed", "rtl", "total"} <= set(s["wall_s"])
    assert s["lane"] == {"digits": 1, "deep": True}  # the board's lane
    for name in ("float", "fixed", "rtl"):
        assert (out / f"result_{name}.json").exists()
    assert (out / "fig7_rtl.png").stat().st_size > 10_000
    assert "rtl result identical to fixed:   True" in capsys.readouterr().out
