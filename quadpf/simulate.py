"""``make sim`` (``python -m quadpf.simulate``): the built-in demonstration through the
cycle-accurate simulation of the board's datapath, beside the ``float`` and ``fixed``
backends; prints the agreement, the cycles and the simulation's speed, and writes the
three results, the plot (Fig. 7 with the truth) and ``sim.json``.

The golden filter does the resampling and the discrete state; the ``rtl`` backend
computes every measurement update's likelihoods in the simulator, on the lane of the
board's configuration (``hdl.top.BoardTop``: radix 2, deep); the move step's history
re-evaluations use the bit-accurate model, which equals the RTL bit for bit. With
``jobs`` > 1 the float and fixed runs go to a second process while this one simulates.
"""
import argparse
import json
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path

import numpy as np

from golden.model.filter import FilterConfig, run
from golden.provenance import provenance
from golden.scenes.demo import make_demo
from golden.scenes.score import param_differences
from hdl.top import BOARD_LANE
from sim.harness import SIMULATORS, HarnessError
from sim.verilator import ToolMissing

from .backends import UsageError, make_backend
from .cli import progress
from .io import atomic_write, result_document, write_result
from .plot import plot_probabilities

COMPARED = ("float", "fixed", "rtl")


def _strip(doc):
    return {k: v for k, v in doc.items() if k != "backend"}


def _run_golden(name, demo, data, progress=None):
    """One float or fixed run: ``(result, seconds)``."""
    t0 = time.perf_counter()
    with make_backend(name, demo.prior) as backend:
        return run(*data, backend=backend, progress=progress), time.perf_counter() - t0


def _golden(names, particles, seed, steps):
    """The float and fixed runs in a worker process: ``{name: (result, seconds)}``."""
    demo = make_demo(seed)
    data = _data(demo, particles, seed, steps)
    return {name: _run_golden(name, demo, data) for name in names}


def _data(demo, particles, seed, steps):
    K = len(demo) if steps is None else min(steps, len(demo))
    return demo.prior, demo[:K], FilterConfig(particles=particles), seed


def compare_backends(particles=20000, seed=0, steps=None, simulator="verilator", lanes=1, stall=0.0,
                     vcd=None, progress=None, jobs=1, lane=BOARD_LANE):
    """Run the demonstration (its first ``steps`` steps; all by default) through the three
    backends; ``progress(backend, k, steps)`` is called now and then (``run``'s).

    Returns ``(demo, docs, summary)``: the demonstration, the result document of each
    backend (``quadpf.io.result_document``), and the figures (agreement, accuracy,
    cycles, wall time)."""
    t_all = time.perf_counter()
    demo = make_demo(seed)
    data = _data(demo, particles, seed, steps)
    K = len(data[1])
    pool = None
    results, seconds = {}, {}
    if jobs > 1:  # float and fixed beside the simulation
        pool = ProcessPoolExecutor(1, mp_context=get_context("spawn"))
        golden = pool.submit(_golden, ("float", "fixed"), particles, seed, steps)
    try:
        if pool is None:
            for name in ("float", "fixed"):
                results[name], seconds[name] = _run_golden(
                    name, demo, data, None if progress is None
                    else lambda k, n, name=name: progress(name, k, n))
        t0 = time.perf_counter()
        rtl = make_backend("rtl", demo.prior, lanes=lanes, vcd=vcd, simulator=simulator, stall=stall, lane=lane)
        seconds["rtl_build"] = time.perf_counter() - t0
        with rtl:
            t0 = time.perf_counter()
            results["rtl"] = run(*data, backend=rtl, progress=None if progress is None
                                 else lambda k, n: progress("rtl", k, n))
            seconds["rtl"] = time.perf_counter() - t0
            sim_rtl = rtl.counters()
        if pool is not None:
            for name, (result, sec) in golden.result().items():
                results[name], seconds[name] = result, sec
    finally:
        if pool is not None:
            pool.shutdown(wait=False, cancel_futures=True)
    seconds["total"] = time.perf_counter() - t_all

    labels = np.array(demo.labels[:K])
    maps = {k: np.array(results[k].map) for k in COMPARED}
    docs = {k: result_document(r) for k, r in results.items()}
    mm, mrad = param_differences(results["fixed"], results["float"])
    sim_s = sim_rtl["seconds"]
    summary = {
        "simulator": simulator, "particles": particles, "steps": K, "seed": seed, "lanes": lanes,
        "lane": {"digits": lane["digits"], "deep": lane["deep"]}, "stall": stall,
        "rtl_identical_to_fixed": _strip(docs["rtl"]) == _strip(docs["fixed"]),
        "map_agreement_rtl_fixed": float(np.mean(maps["rtl"] == maps["fixed"])),
        "map_agreement_fixed_float": float(np.mean(maps["fixed"] == maps["float"])),
        "map_accuracy": {k: float(np.mean(m == labels)) for k, m in maps.items()},
        "param_difference_fixed_float_mm": mm, "param_difference_fixed_float_mrad": mrad,
        "latency_cycles": sim_rtl["latency"], "initiation_interval": sim_rtl["initiation_interval"],
        "rtl_evaluations": sim_rtl["evaluations"], "cycles": sim_rtl["cycles"],
        "cycles_per_particle": sim_rtl["cycles"] / max(sim_rtl["evaluations"], 1),
        # the simulator's own time (the clock loop), and over the rtl run's wall time
        "cycles_per_second": sim_rtl["cycles"] / max(sim_s, 1e-9),
        "cycles_per_second_of_run": sim_rtl["cycles"] / seconds["rtl"],
        "simulator_s": sim_s,
        "wall_s": seconds, "jobs": jobs, "provenance": provenance(),
    }
    return demo, docs, summary


AMARANTH_STEPS = 1940  # the Python simulator's stretch: table, drum and ball, once each


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python -m quadpf.simulate",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("--particles", type=int, default=20000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--simulator", choices=SIMULATORS, default="verilator")
    ap.add_argument("--steps", type=int, default=None,
                    help=f"the stretch simulated (default: the whole demonstration; "
                         f"{AMARANTH_STEPS} steps with the amaranth simulator)")
    ap.add_argument("--lanes", type=int, default=1)
    ap.add_argument("--stall", type=float, default=0.0, help="share of cycles with o.ready low")
    ap.add_argument("--vcd", help="write the waveforms to this VCD file (amaranth; large)")
    ap.add_argument("--jobs", type=int, default=min(2, os.cpu_count() or 1),
                    help="processes: with 2 or more, float and fixed run beside the simulation")
    ap.add_argument("--out", default="build/sim")
    ap.add_argument("--quiet", action="store_true", help="no progress bars")
    args = ap.parse_args(argv)
    if args.particles < 1 or args.lanes < 1 or args.jobs < 1:
        ap.error("--particles, --lanes and --jobs must be positive")
    steps = args.steps if args.steps is not None or args.simulator == "verilator" else AMARANTH_STEPS
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    print(f"sim: demonstration seed {args.seed}, {steps or 'all'} steps, {args.particles} particles, "
          f"{args.simulator}; float and fixed {'beside it' if args.jobs > 1 else 'first'}",
          file=sys.stderr)
    bars = {}

    def step(name, k, total):  # a bar per backend (quadpf.cli's), closed at its last step
        bar = bars.get(name) or bars.setdefault(name, progress(total, args.quiet, f"sim ({name})"))
        if not bar.disable:
            bar.update(k - bar.n)
        else:  # into a log: a line every tenth of the run
            if not args.quiet and k * 10 // total > bar.n * 10 // total:
                print(f"sim ({name}): {k}/{total} steps", file=sys.stderr, flush=True)
            bar.n = k
        if k == total:
            bar.close()

    try:
        demo, results, s = compare_backends(args.particles, args.seed, steps, args.simulator,
                                            args.lanes, args.stall, args.vcd, progress=step,
                                            jobs=args.jobs)
    except (ToolMissing, HarnessError, UsageError) as e:
        print(f"sim: error: {e}", file=sys.stderr)
        return 2
    K = s["steps"]
    for name, result in results.items():
        write_result(out / f"result_{name}.json", result)
    fig = plot_probabilities(results["rtl"], out / "fig7_rtl.png", labels=list(demo.labels[:K]),
                             title=f"rtl backend ({args.simulator}), {args.particles} "
                                   f"particles, steps 0-{K - 1}")
    atomic_write(out / "sim.json", json.dumps(s, indent=2) + "\n")
    acc, sec = s["map_accuracy"], s["wall_s"]
    print(f"""
sim: {K} steps, {args.particles} particles, {args.simulator}
  rtl result identical to fixed:   {s['rtl_identical_to_fixed']}
  MAP agreement rtl/fixed:         {s['map_agreement_rtl_fixed']:.4f}
  MAP agreement fixed/float:       {s['map_agreement_fixed_float']:.4f}
  MAP = label (float/fixed/rtl):   {acc['float']:.4f} / {acc['fixed']:.4f} / {acc['rtl']:.4f}
  parameters fixed vs float:       {s['param_difference_fixed_float_mm']:.3f} mm, \
{s['param_difference_fixed_float_mrad']:.3f} mrad (largest)
  datapath: latency {s['latency_cycles']} cycles, II 1; {s['cycles_per_particle']:.3f} cycles \
per particle (the pipeline fills and drains every measurement)
  simulation: {s['cycles']} cycles, {s['cycles_per_second']:.0f} cycles/s in the simulator \
({s['simulator_s']:.0f} s), {s['cycles_per_second_of_run']:.0f} over the rtl run
  wall time: build {sec['rtl_build']:.0f} s, float {sec['float']:.0f} s, fixed {sec['fixed']:.0f} s, \
rtl {sec['rtl']:.0f} s; {sec['total']:.0f} s in all ({args.jobs} processes)
  wrote {fig}, {out / 'sim.json'}, {out}/result_*.json""")
    if not s["rtl_identical_to_fixed"]:
        print("sim: FAIL: the rtl result differs from the fixed one", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
