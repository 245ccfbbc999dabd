"""The quadpf command line: demo, run, plot, bad input and exit codes."""
import json
import sys

import numpy as np
import pytest

from quadpf.cli import main
from quadpf.io import read_demo, write_demo


@pytest.fixture(scope="module")
def demo_files(tmp_path_factory):
    d = tmp_path_factory.mktemp("demo")
    csv, prior = d / "demo.csv", d / "prior.json"
    assert main(["demo", str(csv), "--prior-out", str(prior), "--seed", "0"]) == 0
    # A short stretch (the first table contact) keeps the test fast.
    full = read_demo(csv)
    short = d / "short.csv"
    write_demo(short, full[:400])
    return short, prior


def test_run_writes_the_result_and_the_plot(demo_files, tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(sys.stderr, "isatty", lambda: True)  # progress is drawn on a terminal
    csv, prior = demo_files
    out, fig = tmp_path / "r.json", tmp_path / "f.png"
    assert main(["run", str(csv), "--prior", str(prior), "--out", str(out), "--particles", "1500",
                 "--seed", "1", "--plot", str(fig)]) == 0
    res = json.loads(out.read_text())
    assert res["names"] == ["no_contact", "table", "drum", "ball"]
    assert len(res["t"]) == len(res["prob"]) == len(res["map"]) == 400
    assert all(abs(sum(row) - 1) < 1e-9 for row in res["prob"])
    assert [o["name"] for o in res["objects"]] == ["table"]
    assert set(res["objects"][0]["params"]) == {"pz", "thx", "thy"}
    assert set(res["objects"][0]["online"]["params"]) == {"pz", "thx", "thy"}  # the filter's own
    assert set(res["probe_length"]["online"]) == {"mean", "std"} and res["refinement"]["converged"]
    assert res["backend"] == "float" and res["particles"] == 1500 and res["seed"] == 1
    assert fig.stat().st_size > 10_000
    err = capsys.readouterr().err
    assert "quadpf run (float): 100%" in err and "400/400" in err and "step/s" in err


def test_progress_only_on_a_terminal_and_not_with_quiet(demo_files, tmp_path, capsys, monkeypatch):
    csv, prior = demo_files
    short = tmp_path / "s.csv"
    short.write_text("\n".join(csv.read_text().splitlines()[:121]) + "\n")
    args = ["run", str(short), "--prior", str(prior), "--out", str(tmp_path / "r.json"),
            "--particles", "200"]
    assert main(args) == 0  # stderr is not a terminal here: a log gets the summary only
    err = capsys.readouterr().err
    assert "120/120" not in err and "\r" not in err
    assert err.startswith("quadpf: 120 steps in ") and "objects touched:" in err and err.count("\n") == 1
    monkeypatch.setattr(sys.stderr, "isatty", lambda: True)
    assert main(args) == 0
    assert "120/120" in capsys.readouterr().err
    assert main(args + ["--quiet"]) == 0
    assert capsys.readouterr().err == ""


def test_same_seed_gives_a_byte_identical_file(demo_files, tmp_path):
    csv, prior = demo_files
    outs = [tmp_path / f"{i}.json" for i in range(2)]
    for out in outs:
        assert main(["run", str(csv), "--prior", str(prior), "--out", str(out), "--particles", "800",
                     "--seed", "3", "--quiet"]) == 0
    assert outs[0].read_bytes() == outs[1].read_bytes()


def test_no_refine_keeps_the_online_estimate_alone(demo_files, tmp_path, capsys):
    csv, prior = demo_files
    outs = {k: tmp_path / f"{k}.json" for k in ("refined", "online")}
    for k, extra in (("refined", []), ("online", ["--no-refine"])):
        assert main(["run", str(csv), "--prior", str(prior), "--out", str(outs[k]), "--particles", "800",
                     "--seed", "2"] + extra) == 0
    refined, online = (json.loads(outs[k].read_text()) for k in ("refined", "online"))
    assert "not refined" in capsys.readouterr().err
    assert "refinement" not in online and "online" not in online["objects"][0]
    assert refined["objects"][0]["online"] == {k: online["objects"][0][k] for k in ("params", "std")}
    assert refined["prob"] == online["prob"]  # the refinement changes the environment model only


def test_bad_input_is_named_and_nothing_is_written(demo_files, tmp_path, capsys):
    csv, prior = demo_files
    lines = csv.read_text().splitlines()
    fields = lines[5].split(",")
    fields[4] = "abc"  # qw of data line 5 (file line 6)
    lines[5] = ",".join(fields)
    bad = tmp_path / "bad.csv"
    bad.write_text("\n".join(lines) + "\n")
    out = tmp_path / "r.json"
    assert main(["run", str(bad), "--prior", str(prior), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert f"{bad}:6:5:" in err and "qw" in err
    assert not out.exists()


def test_bad_prior_is_named(demo_files, tmp_path, capsys):
    csv, _ = demo_files
    prior = tmp_path / "p.json"
    prior.write_text('{"probe_length": [0.05, 0.15],\n "objects": [{"name": "t", "kind": "plane",\n'
                     '  "px": [0, 1]}]}\n')
    out = tmp_path / "r.json"
    assert main(["run", str(csv), "--prior", str(prior), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert f"{prior}:3:" in err and "px" in err
    assert not out.exists()


def _run_backends(demo, prior, tmp_path, particles, runs):
    """Result dicts (without the backend's name) of ``runs``: {label: extra arguments}."""
    res = {}
    for label, extra in runs.items():
        out = tmp_path / f"{label}.json"
        assert main(["run", str(demo), "--prior", str(prior), "--out", str(out), "--particles",
                     str(particles), "--quiet", *extra]) == 0
        res[label] = json.loads(out.read_text())
        res[label].pop("backend")
    return res


def test_rtl_result_is_identical_to_fixed(demo_files, tmp_path):
    """The simulated datapath (Verilator, the default, and Amaranth's simulator) and the
    bit-accurate model give the same result file."""
    full, prior = demo_files
    d = read_demo(full)
    short = tmp_path / "s.csv"
    write_demo(short, d[40:100])
    res = _run_backends(short, prior, tmp_path, 48, {
        "fixed": ["--backend", "fixed"], "verilator": ["--backend", "rtl"],
        "amaranth": ["--backend", "rtl", "--simulator", "amaranth"]})
    assert res["verilator"] == res["fixed"] and res["amaranth"] == res["fixed"]
    assert "table" in res["fixed"]["map"]


@pytest.mark.slow
def test_rtl_on_general_quadrics_at_2000_particles_is_identical_to_fixed(tmp_path):
    """The bisection lane in Verilator (two lanes) on the example scene's ellipsoid and
    cone strokes: the result file equals the bit-accurate model's."""
    from pathlib import Path
    scene = Path(__file__).parent.parent / "examples" / "scene.json"
    csv, prior = tmp_path / "scene.csv", tmp_path / "prior.json"
    assert main(["synth", str(scene), str(csv), "--prior-out", str(prior), "--seed", "2"]) == 0
    d = read_demo(csv)
    general = np.isin(np.array(d.labels), ["dome", "peak", "bowl"])  # ellipsoid, cone, hyperboloid
    k = int(np.flatnonzero(general)[0])
    short = tmp_path / "s.csv"
    sl = slice(max(k - 10, 0), k + 40)  # the general lane's fixed model is slow (60-bit words)
    write_demo(short, d[sl])
    res = _run_backends(short, prior, tmp_path, 2000, {
        "fixed": ["--backend", "fixed"], "rtl": ["--backend", "rtl", "--lanes", "2"]})
    assert res["rtl"] == res["fixed"]
    labels = set(np.array(d.labels[sl]))
    assert set(res["fixed"]["map"]) & labels - {"no_contact"}


@pytest.mark.slow
def test_simulated_board_through_its_uart_is_identical_to_fixed(demo_files, tmp_path):
    """``--backend board --simulator verilator``: the board's whole engine (4,096-particle
    store, radix-2 deep lane) behind its UART pair, driven through the protocol; at
    3 Mbaud (20 cycles a bit) the result file equals the bit-accurate model's."""
    full, prior = demo_files
    d = read_demo(full)
    short = tmp_path / "s.csv"
    write_demo(short, d[60:72])
    res = _run_backends(short, prior, tmp_path, 40, {
        "fixed": ["--backend", "fixed"],
        "board": ["--backend", "board", "--simulator", "verilator", "--baud", "3000000"]})
    assert res["board"] == res["fixed"]


@pytest.mark.slow
def test_the_board_refuses_kinds_it_does_not_carry_and_takes_any_noise_in_range(tmp_path, capsys):
    """The simulated closed-form board: a prior with an ellipsoid, a cone and a hyperboloid
    is refused, naming them, and nothing is written; a noise model outside the formats'
    ranges is refused before any board is built."""
    from pathlib import Path
    scene = Path(__file__).parent.parent / "examples" / "scene.json"
    csv, prior = tmp_path / "scene.csv", tmp_path / "prior.json"
    assert main(["synth", str(scene), str(csv), "--prior-out", str(prior), "--seed", "2"]) == 0
    out = tmp_path / "r.json"
    board = ["--backend", "board", "--simulator", "verilator", "--baud", "3000000"]
    assert main(["run", str(csv), "--prior", str(prior), "--out", str(out), *board, "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "closed-form" in err and "dome (ellipsoid)" in err and "another backend" in err
    assert not out.exists()
    data = json.loads(prior.read_text())
    data["noise"] = {**data.get("noise", {}), "distance": 0.05}
    prior.write_text(json.dumps(data))
    assert main(["run", str(csv), "--prior", str(prior), "--out", str(out), *board, "--quiet"]) == 2
    assert "distance = 0.05 is outside" in capsys.readouterr().err and not out.exists()


def test_board_backend_without_a_board_is_a_clear_error(demo_files, tmp_path, capsys):
    csv, prior = demo_files
    out = tmp_path / "r.json"
    assert main(["run", str(csv), "--prior", str(prior), "--out", str(out), "--backend", "board",
                 "--quiet"]) == 2
    assert "--port" in capsys.readouterr().err
    assert main(["run", str(csv), "--prior", str(prior), "--out", str(out), "--backend", "board",
                 "--port", "x", "--simulator", "verilator", "--quiet"]) == 2
    assert "not both" in capsys.readouterr().err
    assert main(["run", str(csv), "--prior", str(prior), "--out", str(out), "--backend", "board",
                 "--port", str(tmp_path / "no-such-tty"), "--quiet"]) == 2
    assert "no-such-tty" in capsys.readouterr().err and not out.exists()


def test_rtl_options_on_another_backend_are_a_clear_error(demo_files, tmp_path, capsys):
    csv, prior = demo_files
    out = tmp_path / "r.json"
    assert main(["run", str(csv), "--prior", str(prior), "--out", str(out), "--lanes", "2",
                 "--quiet"]) == 2
    assert "rtl" in capsys.readouterr().err and not out.exists()
    assert main(["run", str(csv), "--prior", str(prior), "--out", str(out), "--simulator", "verilator",
                 "--quiet"]) == 2
    assert "--simulator applies to the rtl and board" in capsys.readouterr().err
    for sim in (["--simulator", "verilator"], []):  # verilator is the default
        assert main(["run", str(csv), "--prior", str(prior), "--out", str(out), "--backend", "rtl",
                     "--vcd", str(tmp_path / "w.vcd"), *sim, "--quiet"]) == 2
        assert "--simulator amaranth" in capsys.readouterr().err and not out.exists()


def test_unknown_columns_are_ignored_with_a_warning(demo_files, tmp_path, capsys):
    csv, prior = demo_files
    lines = csv.read_text().splitlines()
    extra = tmp_path / "extra.csv"
    extra.write_text("\n".join([lines[0] + ",temperature"] + [l + ",21.5" for l in lines[1:120]]) + "\n")
    out = tmp_path / "r.json"
    assert main(["run", str(extra), "--prior", str(prior), "--out", str(out), "--particles", "500",
                 "--quiet"]) == 0
    err = capsys.readouterr().err
    assert "warning" in err and "temperature" in err
    assert len(json.loads(out.read_text())["t"]) == 119


def test_an_internal_fault_is_not_reported_as_bad_input(demo_files, tmp_path, monkeypatch):
    """Only the user's errors exit 2; a bug raises (with its traceback)."""
    import quadpf.cli as cli

    def broken(*args, **kwargs):
        raise ValueError("a bug, not the user's input")
    monkeypatch.setattr(cli, "run_float", broken)
    csv, prior = demo_files
    with pytest.raises(ValueError, match="a bug"):
        main(["run", str(csv), "--prior", str(prior), "--out", str(tmp_path / "r.json"), "--quiet"])
