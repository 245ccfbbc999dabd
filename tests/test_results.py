"""quadpf/results.py (make results): docs/results.md rendered from the targets' JSON,
each table with its provenance, a missing target named with its command."""
import json

from golden.provenance import provenance
from quadpf.results import main, render

SIM = {"simulator": "verilator", "particles": 200, "steps": 70, "rtl_identical_to_fixed": True,
       "map_agreement_rtl_fixed": 1.0, "map_agreement_fixed_float": 0.99,
       "map_accuracy": {"float": 0.97, "fixed": 0.96, "rtl": 0.96},
       "param_difference_fixed_float_mm": 0.03, "param_difference_fixed_float_mrad": 0.02,
       "latency_cycles": 170, "initiation_interval": 1, "cycles": 14000, "cycles_per_particle": 1.01,
       "cycles_per_second": 2.5e5, "cycles_per_second_of_run": 2e5, "jobs": 2,
       "wall_s": {"rtl_build": 30, "float": 2, "fixed": 3, "rtl": 5, "total": 40}}
ACCEPT = {"particles": 20000, "runs": [
    {"seed": 0, "map_accuracy": 0.99, "revisit_same_object": 0.98, "probe_length_error": 1e-4,
     "objects": {"ball": {"contact_rms": 2e-4}}, "worst_sigma": 1.2, "seconds": 30, "pass": True,
     "ok": {"map_accuracy>=0.97": True}}]}


def test_every_table_names_its_command_commit_and_machine(tmp_path):
    (tmp_path / "sim").mkdir()
    (tmp_path / "sim" / "sim.json").write_text(json.dumps({**SIM, "provenance": provenance("make sim")}))
    (tmp_path / "accept.json").write_text(json.dumps({**ACCEPT, "provenance": provenance("make accept")}))
    text = render(tmp_path)
    commit = provenance()["commit"]
    assert text.count(f"at commit {commit}") == 2
    assert "Measured by `make sim`" in text and "Measured by `make accept`" in text
    assert "| MAP agreement rtl/fixed, fixed/float | 100.00%, 99.00% |" in text
    assert "| 0 | 99.00% | 98.00% | +0.10 | ball 0.20 | 1.20 | 30 | pass |" in text
    assert "Not measured yet: run `make bench`." in text and "Not measured yet: run `make scenes`." in text


def test_main_writes_the_page_and_the_figure(tmp_path):
    (tmp_path / "build" / "sim").mkdir(parents=True)
    (tmp_path / "build" / "sim" / "sim.json").write_text(json.dumps(SIM))
    (tmp_path / "build" / "sim" / "fig7_rtl.png").write_bytes(b"\x89PNG fake")
    out = tmp_path / "docs" / "results.md"
    assert main(["--build", str(tmp_path / "build"), "--out", str(out)]) == 0
    assert out.read_text().startswith("# Measured results")
    assert "no provenance" in out.read_text()  # an older run's JSON is still rendered, and said so
    assert (out.parent / "images" / "fig7_rtl.png").read_bytes() == b"\x89PNG fake"


def test_the_scene_family_table_has_calibration_and_fixed_agreement(tmp_path):
    seed = {"seed": 0, "map_accuracy": 0.99, "confidently_wrong": 0.004, "log_loss": 0.05,
            "probe_length_error": -3e-4, "contact_rms": {"table": 2e-4}, "worst_sigma": 1.5,
            "unreliable": ["cone"]}
    run = {"scene": "00-plane", "index": 0, "setting": "sensor", "particles": 4096,
           "seeds": [seed, {**seed, "seed": 1, "map_accuracy": 0.98}], "seed_agreement": 0.4,
           "fixed": {"map_agreement_where_sure": 0.998, "flagged": 12, "map_accuracy": 0.99},
           "ok": {"seed 0: map": True, "fixed_agrees": False}}
    (tmp_path / "scenes.json").write_text(json.dumps({"runs": [run], "provenance": provenance("make scenes")}))
    text = render(tmp_path)
    assert ("| sensor | 4,096 | 0/1 | 98.00% | 0.40% | 0.050 | 0.30 | 0.20 | 1.50 | 0.40 | 99.80% | 12 |"
            in text)
    assert "| 99.00% / 98.00% |" in text and "99.80% (12)" in text and "FAIL: fixed_agrees" in text


def test_the_latency_table_names_the_largest_count_and_judges_it(tmp_path):
    fig = {"steps": 2560, "latency_median_ms": 2.5, "latency_p99_ms": 6.0, "latency_max_ms": 12.0,
           "work_median_ms": 3.0, "work_p99_ms": 9.0, "work_max_ms": 20.0, "lag_max_ms": 14.0, "late": 0}
    over = {**fig, "latency_p99_ms": 14.0, "late": 3}
    judged = {"scene": "demo", "stream": fig, "map_accuracy": 0.985, "probe_length_error": 2e-4,
              "worst_sigma": 1.1, "confidently_wrong": 0.001, "ok": {"map_accuracy>=0.97": True}, "pass": True}
    doc = {"rate": 1.0, "p99_ms": 10.0, "max_ms": 50.0, "provenance": provenance("make latency"),
           "backends": {"float": {"ladder": [{"particles": 4096, **fig, "meets": True},
                                             {"particles": 8192, **over, "meets": False}],
                                  "largest": 4096, "judged": [judged], "tcp": fig}}}
    (tmp_path / "latency.json").write_text(json.dumps(doc))
    text = render(tmp_path)
    assert "the largest particle count within the budget is **4096**" in text
    assert "| 8,192 | 2.50 | 14.00 | 12.00 | 3.00 | 9.00 | 14.0 | 3 | over |" in text
    assert "| demo | 98.50% | +0.20 | 1.10 | 0.10% | 6.00 / 12.00 | pass |" in text
    assert "Through `tcp://127.0.0.1`: latency median 2.50 ms" in text


def test_the_lane_size_table_names_each_graph(tmp_path):
    """make lane-size's graphs by what they are: a closed-form lane, the root finder's
    Halley pass (a unit, not a lane), an older file without the ``lane`` field."""
    size = {"lanes": 1, "chain": 2, "ii": 2, "dsp": 36, "lut4_equivalent": 26002, "ff": 20940, "bram": 8,
            "dpram": 0, "latency_cycles": 131, "nodes": 500}
    for name, extra in (("lane_size-halley-chain2-ii2", {"lane": "halley", "general": False}),
                        ("lane_size", {"general": False})):
        (tmp_path / name).mkdir()
        (tmp_path / name / "lane_size.json").write_text(json.dumps({**size, **extra}))
    text = render(tmp_path)
    assert "| lane_size-halley-chain2-ii2 | Halley pass (design D) | 1 | 2 | 2 | 36 | 26,002 |" in text
    assert "| lane_size | closed-form | 1 |" in text
