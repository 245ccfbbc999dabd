# amaranth: UnusedElaboratable=no
"""sim/verilator.py and the simulated link: a missing C++ compiler is named with what to
install (Amaranth's simulator still works), builds are cached, and the link's response
timeout counts from the end of the request, so long frames at the board's real baud
ratio get their answer."""
import os
import subprocess
import sys

import numpy as np
import pytest
from common import MODEL, NOISE, batch

import sim.verilator as V
from hdl.top import ParticleEngine
from hdl.wire import graph_id
from quadpf.driver import Driver
from sim.transport import SimTransport


def test_missing_compiler_says_what_to_install(monkeypatch):
    monkeypatch.delenv("CXX", raising=False)
    real = V.shutil.which
    monkeypatch.setattr(V.shutil, "which", lambda name: None if name in ("g++", "clang++") else real(name))
    with pytest.raises(V.VerilatorError, match=r"needs a C\+\+ compiler.*apt install g\+\+.*--simulator amaranth"):
        V.find_compiler()


def test_command_line_without_a_compiler(tmp_path):
    """With no g++ on PATH, ``--backend rtl`` (Verilator) fails with exit 2 and the
    message; ``--simulator amaranth`` runs."""
    from quadpf.cli import main
    csv, prior = tmp_path / "d.csv", tmp_path / "p.json"
    assert main(["demo", str(csv), "--prior-out", str(prior)]) == 0
    from quadpf.io import read_demo, write_demo
    d = read_demo(csv)
    write_demo(csv, d[60:66])
    bare = tmp_path / "bin"
    bare.mkdir()
    env = {k: v for k, v in os.environ.items() if k != "CXX"}
    env["PATH"] = str(bare)  # nothing: no compiler, no make
    env["QUADPF_CACHE"] = str(tmp_path / "cache")  # no cached build to fall back on
    cmd = [sys.executable, "-m", "quadpf.cli", "run", str(csv), "--prior", str(prior), "--particles", "20",
           "--backend", "rtl", "--quiet", "--out"]
    p = subprocess.run(cmd + [str(tmp_path / "v.json")], env=env, capture_output=True, text=True)
    assert p.returncode == 2 and "C++ compiler" in p.stderr and "install" in p.stderr
    assert not (tmp_path / "v.json").exists()
    p = subprocess.run(cmd + [str(tmp_path / "a.json"), "--simulator", "amaranth"], env=env,
                       capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    assert (tmp_path / "a.json").exists()


def test_second_build_is_a_cache_hit(monkeypatch):
    """The same design again: no yosys, no Verilator (the library is loaded)."""
    from hdl.lane import Lanes
    flat = V.FlatLane(Lanes(MODEL.graph, 1, 2, False))
    key = ("lane", hex(graph_id(MODEL.graph)), 1, 2, False)  # the rtl backend's (shared)
    lib = V.build(flat, flat.ports, "lane", key, flat.defines)
    monkeypatch.setattr(V, "_build", lambda *a, **k: pytest.fail("rebuilt"))
    again = V.FlatLane(Lanes(MODEL.graph, 1, 2, False))
    assert V.build(again, again.ports, "lane", key, again.defines) == lib


def _load_run_read(t, seed):
    """5 particles loaded, run and read back through the Driver: the model's numbers."""
    drv = Driver(t, noise=NOISE)
    regs, mregs = batch(seed, 5)
    drv.load_particles(regs)
    drv.set_measurement(mregs)
    drv.run(5)
    got = drv.read_results(0, 5)
    want = MODEL.evaluate_regs(regs, mregs)
    assert all(np.array_equal(a, b) for a, b in zip(got, want))


@pytest.mark.parametrize("simulator", ["amaranth", "verilator"])
def test_long_request_over_a_slow_uart_gets_its_answer(simulator):
    """A LOAD of 5 records at divisor 4 is ~9,400 cycles on the line, more than the
    response timeout's cycles: counted from the end of the request it is answered."""
    engine = ParticleEngine(MODEL.graph, 1, 8, 256, timeout=400, freeze_idle=True)
    t = SimTransport(engine, uart_divisor=4, simulator=simulator)
    assert t.idle_cycles < 9400
    _load_run_read(t, 21)


@pytest.mark.slow
def test_the_boards_baud_ratio_in_verilator():
    """Divisor 521 (115,200 baud at 60 MHz): a 5-record LOAD is 1.2 M cycles on the line."""
    engine = ParticleEngine(MODEL.graph, 1, 8, 256, timeout=20000, freeze_idle=True)
    t = SimTransport(engine, uart_divisor=521, simulator="verilator")
    _load_run_read(t, 22)
    assert t.cycles > 5210 * t.sent
