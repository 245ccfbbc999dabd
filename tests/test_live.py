"""Live use (quadpf/live.py, quadpf/stream.py, quadpf/view.py): the Python API and the
stream give the file's probabilities; bad lines are reported and skipped; a sender
killed mid-stream or a SIGINT loses nothing already filtered; the move budget bounds
each step's work."""
import dataclasses
import json
import signal
import socket
import subprocess
import sys
import time

import numpy as np
import pytest

from golden.model.filter import FilterConfig, Run
from golden.scenes.demo import make_demo
from quadpf import Filter
from quadpf.cli import main
from quadpf.io import read_demo, write_demo, write_prior
from quadpf.io.sample import SampleError, SampleReader
from quadpf.view import View

PARTICLES = "1000"
STEPS = 300  # 3 s of the built-in demonstration: the table's first touch


@pytest.fixture(scope="module")
def short(tmp_path_factory):
    d = tmp_path_factory.mktemp("live")
    demo = make_demo(0)
    csv, prior = d / "short.csv", d / "prior.json"
    write_demo(csv, demo[:STEPS])
    write_prior(prior, demo.prior)
    return csv, prior


def _quadpf(*args, **kw):
    return subprocess.Popen([sys.executable, "-m", "quadpf.cli", *map(str, args)], **kw)


def _lines(text):
    return [json.loads(x) for x in text.splitlines() if x.strip()]


def test_python_api_gives_quadpf_runs_probabilities(short, tmp_path):
    csv, prior = short
    out = tmp_path / "r.json"
    assert main(["run", str(csv), "--prior", str(prior), "--out", str(out), "--particles", PARTICLES,
                 "--seed", "3", "--quiet"]) == 0
    doc = json.loads(out.read_text())
    demo = read_demo(csv)
    cols = "t px py pz qw qx qy qz fx fy fz mx my mz".split()
    with Filter(str(prior), particles=int(PARTICLES), seed=3) as f:
        steps = [f.step(dict(zip(cols, [demo.t[k], *demo.p[k], *demo.q[k], *demo.wrench[k]])))
                 for k in range(len(demo))]
        res = f.result()
    assert [[s.prob[n] for n in doc["names"]] for s in steps] == doc["prob"]
    assert [s.map for s in steps] == doc["map"]
    assert res["objects"] == doc["objects"] and res["probe_length"] == doc["probe_length"]
    table = [s for s in steps if s.map == "table"][-1]
    assert set(table.estimate["params"]) == {"pz", "thx", "thy"} and table.estimate["std"]["pz"] > 0


def test_python_api_takes_a_dict_prior_and_rejects_a_bad_sample(short):
    csv, prior = short
    doc = json.loads(prior.read_text())
    with Filter(doc, particles=200) as f:
        good = {"t": 0.0, "px": 0, "py": 0, "pz": 0.2, "qw": 1, "qx": 0, "qy": 0, "qz": 0,
                "fx": 0, "fy": 0, "fz": 0, "mx": 0, "my": 0, "mz": 0}
        f.step(good)
        with pytest.raises(SampleError, match="'t'.*not after"):
            f.step(good)
        with pytest.raises(SampleError, match="missing column 'mz'"):
            f.step({k: v for k, v in good.items() if k != "mz"})
        assert len(f) == 1
        assert f.step({**good, "t": 0.01}).map in f.names


def test_stream_of_a_replay_gives_the_files_probabilities(short, tmp_path):
    """quadpf run FILE and quadpf replay FILE --rate 50 | quadpf stream: the same
    per-step probabilities (the same move budget, seed and particles)."""
    csv, prior = short
    out, res = tmp_path / "run.json", tmp_path / "stream.json"
    assert main(["run", str(csv), "--prior", str(prior), "--out", str(out), "--particles", PARTICLES,
                 "--move-budget", "1", "--quiet"]) == 0
    rp = _quadpf("replay", csv, "--rate", 50, stdout=subprocess.PIPE)
    st = _quadpf("stream", "--prior", prior, "--particles", PARTICLES, "--result", res, stdin=rp.stdout,
                 stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    rp.stdout.close()
    lines, err = st.communicate(timeout=300)
    assert rp.wait(timeout=10) == 0 and st.returncode == 0, err
    doc, run = json.loads(res.read_text()), json.loads(out.read_text())
    steps = _lines(lines)
    # the lines carry 9 significant digits, the result file every bit
    np.testing.assert_allclose([[s["prob"][n] for n in run["names"]] for s in steps], run["prob"], rtol=1e-8, atol=0)
    assert doc["prob"] == run["prob"] and doc["objects"] == run["objects"]
    fig = doc["stats"]["stream"]
    assert fig["steps"] == STEPS and fig["bad_lines"] == 0 and fig["latency_max_ms"] >= fig["latency_p99_ms"] > 0
    assert "latency median" in err


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_a_sender_killed_mid_stream_loses_no_step_received(short, tmp_path):
    csv, prior = short
    res = tmp_path / "r.json"
    url = f"tcp://127.0.0.1:{_free_port()}"
    st = _quadpf("stream", "--prior", prior, "--particles", 300, "--in", url, "--result", res,
                 stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    rp = _quadpf("replay", csv, "--rate", 2, "--to", url)
    got = []
    deadline = time.monotonic() + 120
    while len(got) < 40 and time.monotonic() < deadline:
        got.append(json.loads(st.stdout.readline()))
    rp.kill()
    rp.wait()
    rest, err = st.communicate(timeout=120)
    got += _lines(rest)
    assert st.returncode == 0, err
    doc = json.loads(res.read_text())
    assert 40 <= len(got) < STEPS
    assert doc["t"] == [s["t"] for s in got] and len(doc["prob"]) == len(got)
    assert doc["stats"]["stream"]["steps"] == len(got)


def test_sigint_writes_the_result_of_every_step(short, tmp_path):
    csv, prior = short
    res = tmp_path / "r.json"
    rows = csv.read_text().splitlines()
    st = _quadpf("stream", "--prior", prior, "--particles", 300, "--result", res, stdin=subprocess.PIPE,
                 stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    st.stdin.write("\n".join(rows[:31]) + "\n")  # the header and 30 samples; the input stays open
    st.stdin.flush()
    got = [json.loads(st.stdout.readline()) for _ in range(30)]
    st.send_signal(signal.SIGINT)
    rest, err = st.communicate(timeout=120)
    assert st.returncode == 0, err
    doc = json.loads(res.read_text())
    assert len(doc["t"]) == 30 == len(got) + len(_lines(rest))


def test_garbage_truncated_and_out_of_order_lines_are_reported_and_skipped(short, tmp_path):
    csv, prior = short
    rows = csv.read_text().splitlines()
    header, good = rows[0], rows[1:8]
    lines = [header, good[0], "garbage,here", good[1][: len(good[1]) // 2], good[2], good[1],
             good[3].replace(good[3].split(",")[4], "nan", 1), "", good[4],
             json.dumps(dict(zip(header.split(",")[:14], map(float, good[5].split(",")[:14])))), "{oops", good[6]]
    res = tmp_path / "r.json"
    st = _quadpf("stream", "--prior", prior, "--particles", 200, "--result", res, stdin=subprocess.PIPE,
                 stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    out, err = st.communicate("\n".join(lines) + "\n", timeout=120)
    assert st.returncode == 0, err
    t = [s["t"] for s in _lines(out)]
    assert t == [float(good[k].split(",")[0]) for k in (0, 2, 4, 5, 6)]
    assert "line 3, column 3: 2 fields; expected 15" in err
    assert "line 4, column 9: 8 fields" in err and "line 6, column 1: column 't'" in err and "not after" in err
    assert "line 7, column 5: column 'qw'" in err and "line 11" in err
    assert json.loads(res.read_text())["stats"]["stream"]["bad_lines"] == 5


def test_the_reader_takes_lines_without_a_header_and_names_faults():
    r = SampleReader()
    s = r.read("0.5,0,0,0.1,1,0,0,0,0,0,-2,0,0,0")
    assert s.t == 0.5 and s.fz == -2.0 and s.q == (1.0, 0.0, 0.0, 0.0)
    assert r.read("0.6,0,0,0.1,1,0,0,0,0,0,-2,0,0,0,table").t == 0.6  # a label last
    with pytest.raises(SampleError, match="line 3, column 5: .*norm 2"):
        r.read("0.7,0,0,0.1,2,0,0,0,0,0,-2,0,0,0")
    with pytest.raises(SampleError, match="line 4, column 14: 13 fields; expected 14"):
        r.read("0.7,0,0,0.1,1,0,0,0,0,0,-2,0,0")
    assert r.read("0.7,0,0,0.1,1,0,0,0,0,0,-2,0,0,0").t == 0.7  # a fault leaves the reader as it was
    with pytest.raises(SampleError, match="line 6, column 2: column 'px': not a number: 'x'"):
        r.read("0.8,x,0,0.1,1,0,0,0,0,0,-2,0,0,0")


def test_the_move_budget_bounds_each_steps_move_work(demo0):
    """Spread over steps, a resample-move evaluates at most the budget a step (plus one
    chunk), and the run still finds the table."""
    demo = demo0[:STEPS]
    budget = 2000
    r = Run(demo0.prior, FilterConfig(particles=2000, move_budget=budget), seed=1)
    work, queued = [], 0
    for k in range(len(demo)):
        before = r.filter.stats["moves"]
        r.step(demo.t[k], demo.p[k], demo.q[k], demo.wrench[k])
        moved = r.filter.stats["moves"] - before
        ep = r.filter.episode
        work.append(moved * (len(ep.meas) if ep is not None else 1))
        queued += bool(r.filter.queue)
    assert queued > 10  # moves did spread over steps
    assert max(work) <= budget + 16 * 33 * 4  # the budget, and at most one minimum chunk over it
    res = r.result(refine=False)
    assert np.mean(np.array(res.map)[150:] == "table") > 0.9


def test_view_draws_a_stream(tmp_path):
    v = View(seconds=2.0)
    for k in range(300):
        p = min(1.0, k / 100)
        v.add(json.dumps({"t": k / 100, "prob": {"no_contact": 1 - p, "table": p}, "map": "table" if p > .5 else
                          "no_contact", "estimate": {"probe_length": {"mean": 0.1, "std": 1e-4},
                                                     "params": {"pz": 0.01, "thx": 0.02}}}))
    assert not v.add("not json") and v.steps == 300 and 200 <= len(v.t) <= 201  # the last 2 s
    assert v.latest["table"][1]["params"]["pz"] == 0.01
    lines = tmp_path / "s.jsonl"
    lines.write_text("\n".join(json.dumps({"t": k / 100, "prob": {"no_contact": 1.0}, "map": "no_contact",
                                           "estimate": None}) for k in range(50)) + "\n")
    png = tmp_path / "v.png"
    assert main(["view", str(lines), "--png", str(png)]) == 0
    assert png.stat().st_size > 5000


def test_the_documented_python_example_runs(short, tmp_path, monkeypatch, capsys):
    """docs/interfaces.md's Python API example, as written, on the short demonstration."""
    import re
    from pathlib import Path
    doc = (Path(__file__).resolve().parent.parent / "docs" / "interfaces.md").read_text()
    code = re.search(r"^## Python API$.*?```python\n(.*?)```", doc, re.M | re.S).group(1)
    csv, prior = short
    (tmp_path / "build").mkdir()
    (tmp_path / "build" / "demo.csv").write_text(csv.read_text())
    (tmp_path / "build" / "prior.json").write_text(prior.read_text())
    monkeypatch.chdir(tmp_path)
    exec(compile(code.replace("particles=4096", "particles=500"), "interfaces.md", "exec"), {})
    out = capsys.readouterr().out
    assert "s: table {'pz':" in out and "[('table', {'pz':" in out


def test_input_faster_than_the_filter_is_counted_late_and_said(short, tmp_path):
    """300 samples 0.1 ms apart, all at once: the filter takes longer than their 30 ms,
    so the lag grows past 50 ms, the late steps are counted in the result and stderr
    says so while it lasts."""
    csv, prior = short
    demo = read_demo(csv)
    fast = tmp_path / "fast.csv"
    write_demo(fast, dataclasses.replace(demo, t=demo.t * 0.01))
    res = tmp_path / "r.json"
    st = _quadpf("stream", "--prior", prior, "--particles", 1000, "--result", res, stdin=subprocess.PIPE,
                 stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    out, err = st.communicate(fast.read_text(), timeout=120)
    assert st.returncode == 0, err
    fig = json.loads(res.read_text())["stats"]["stream"]
    assert fig["steps"] == STEPS and fig["late"] > 0 and fig["lag_max_ms"] > 50
    assert "behind the input" in err and f"late (over 50 ms behind) {fig['late']}" in err
    assert max(s["lag_ms"] for s in _lines(out)) == pytest.approx(fig["lag_max_ms"], abs=1e-3)


def test_a_bad_input_or_output_is_refused_before_any_output(short, tmp_path, capsys):
    csv, prior = short
    out = tmp_path / "lines.jsonl"
    assert main(["stream", "--prior", str(prior), "--in", str(tmp_path / "none.csv"), "--out", str(out)]) == 2
    assert "none.csv': no such file" in capsys.readouterr().err and not out.exists()
    assert main(["stream", "--prior", str(prior), "--in", str(csv), "--result", str(tmp_path / "no" / "r.json"),
                 "--out", str(out)]) == 2
    assert "its directory does not exist" in capsys.readouterr().err and not out.exists()
