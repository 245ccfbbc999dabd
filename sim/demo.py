"""The built-in demonstration through the cycle-accurate simulation of the datapath,
beside the ``float`` and ``fixed`` backends (``make sim``; its command line, which
writes the files and the plot, is ``quadpf.simulate``).

The golden filter does the resampling and the discrete state; the ``rtl`` backend
computes every measurement update's likelihoods in the simulator, on the lane of the
board's configuration (``hdl.top.BoardTop``: radix 2, deep); the move step's history
re-evaluations use the bit-accurate model, which equals the RTL bit for bit.  With
``jobs`` > 1 the float and fixed runs go to a second process while this one simulates.
"""
import time
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context

import numpy as np

from golden.fixed.model import FixedModel
from golden.model.filter import FilterConfig, run
from golden.scenes.demo import make_demo
from golden.scenes.score import param_differences

from .harness import RtlModel

BACKENDS = ("float", "fixed", "rtl")
BOARD_LANE = {"digits": 1, "deep": True}  # hdl.top.BoardTop's lane


def _strip(result):
    return {k: v for k, v in result.items() if k != "backend"}


def _run_golden(name, demo, data, progress=None):
    """One float or fixed run: ``(result, seconds)``."""
    t0 = time.perf_counter()
    model = None if name == "float" else FixedModel(demo.prior.noise, general=False)
    return run(*data, backend=model, progress=progress), time.perf_counter() - t0


def _golden(names, particles, seed, steps):
    """The float and fixed runs in a worker process: ``{name: (result, seconds)}``."""
    demo = make_demo(seed)
    data = _data(demo, particles, seed, steps)
    return {name: _run_golden(name, demo, data) for name in names}


def _data(demo, particles, seed, steps):
    K = len(demo.t) if steps is None else min(steps, len(demo.t))
    return (demo.prior, demo.t[:K], demo.p[:K], demo.q[:K], demo.wrench[:K],
            FilterConfig(particles=particles), seed)


def compare_backends(particles=20000, seed=0, steps=None, simulator="verilator", lanes=1, stall=0.0,
                     vcd=None, progress=None, jobs=1, lane=BOARD_LANE):
    """Run the demonstration (its first ``steps`` steps; all by default) through the three
    backends; ``progress(backend, k, steps)`` is called now and then (``run``'s).

    Returns ``(demo, results, summary)``: the demonstration, the result dict of each
    backend, and the figures (agreement, accuracy, cycles, wall time)."""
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
        rtl = RtlModel(demo.prior.noise, general=False, lanes=lanes, stall=stall, vcd=vcd,
                       simulator=simulator, **lane)
        seconds["rtl_build"] = time.perf_counter() - t0
        try:
            t0 = time.perf_counter()
            results["rtl"] = run(*data, backend=rtl, progress=None if progress is None
                                 else lambda k, n: progress("rtl", k, n))
            seconds["rtl"] = time.perf_counter() - t0
        finally:
            rtl.rtl.close()
        if pool is not None:
            for name, (result, sec) in golden.result().items():
                results[name], seconds[name] = result, sec
    finally:
        if pool is not None:
            pool.shutdown(wait=False, cancel_futures=True)
    seconds["total"] = time.perf_counter() - t_all

    labels = np.array(demo.labels[:K])
    maps = {k: np.array(results[k]["map"]) for k in BACKENDS}
    sim_rtl = rtl.rtl
    mm, mrad = param_differences(results["fixed"], results["float"])
    sim_s = sim_rtl.seconds
    summary = {
        "simulator": simulator, "particles": particles, "steps": K, "seed": seed, "lanes": lanes,
        "lane": {"digits": lane["digits"], "deep": lane["deep"]}, "stall": stall,
        "rtl_identical_to_fixed": _strip(results["rtl"]) == _strip(results["fixed"]),
        "map_agreement_rtl_fixed": float(np.mean(maps["rtl"] == maps["fixed"])),
        "map_agreement_fixed_float": float(np.mean(maps["fixed"] == maps["float"])),
        "map_accuracy": {k: float(np.mean(m == labels)) for k, m in maps.items()},
        "param_difference_fixed_float_mm": mm, "param_difference_fixed_float_mrad": mrad,
        "latency_cycles": sim_rtl.latency, "initiation_interval": 1,
        "rtl_evaluations": sim_rtl.evaluations, "cycles": sim_rtl.cycles,
        "cycles_per_particle": sim_rtl.cycles / max(sim_rtl.evaluations, 1),
        # the simulator's own time (the clock loop), and over the rtl run's wall time
        "cycles_per_second": sim_rtl.cycles / max(sim_s, 1e-9),
        "cycles_per_second_of_run": sim_rtl.cycles / seconds["rtl"],
        "simulator_s": sim_s,
        "wall_s": seconds, "jobs": jobs,
    }
    return demo, results, summary
