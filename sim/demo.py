"""The built-in demonstration through the cycle-accurate simulation of the datapath,
beside the ``float`` and ``fixed`` backends (``make sim``; its command line, which
writes the files and the plot, is ``quadpf.simulate``).

The golden filter does the resampling and the discrete state; the ``rtl`` backend
computes every measurement update's likelihoods in the simulator (the move step's
history re-evaluations use the bit-accurate model, which equals the RTL bit for bit).
"""
import time

import numpy as np

from golden.fixed.datapath import FixedModel
from golden.model.filter import FilterConfig, run
from golden.scenes.demo import make_demo
from golden.scenes.score import param_differences

from .harness import RtlModel

BACKENDS = ("float", "fixed", "rtl")


def _strip(result):
    return {k: v for k, v in result.items() if k != "backend"}


def compare_backends(particles=100, seed=0, steps=1940, lanes=1, stall=0.0, vcd=None,
                     progress=None):
    """Run the demonstration's first ``steps`` steps through the three backends;
    ``progress(backend, k, steps)`` is called now and then (``golden.model.filter.run``'s).

    Returns ``(demo, results, summary)``: the demonstration, the result dict of each
    backend, and the figures (agreement, accuracy, cycles, wall time)."""
    demo = make_demo(seed)
    K = min(steps, len(demo.t))
    config = FilterConfig(particles=particles)
    data = (demo.prior, demo.t[:K], demo.p[:K], demo.q[:K], demo.wrench[:K], config, seed)
    rtl = RtlModel(demo.prior.noise, general=False, lanes=lanes, stall=stall, vcd=vcd)
    models = {"float": None, "fixed": FixedModel(demo.prior.noise), "rtl": rtl}
    results, seconds = {}, {}
    try:
        for name in BACKENDS:
            t0 = time.perf_counter()
            results[name] = run(*data, backend=models[name], progress=None if progress is None
                                else lambda k, n, name=name: progress(name, k, n))
            seconds[name] = time.perf_counter() - t0
    finally:
        rtl.rtl.close()

    labels = np.array(demo.labels[:K])
    maps = {k: np.array(r["map"]) for k, r in results.items()}
    sim_rtl = rtl.rtl
    mm, mrad = param_differences(results["fixed"], results["float"])
    summary = {
        "steps": K, "particles": particles, "seed": seed, "lanes": lanes, "stall": stall,
        "rtl_identical_to_fixed": _strip(results["rtl"]) == _strip(results["fixed"]),
        "map_agreement_rtl_fixed": float(np.mean(maps["rtl"] == maps["fixed"])),
        "map_agreement_fixed_float": float(np.mean(maps["fixed"] == maps["float"])),
        "map_accuracy": {k: float(np.mean(m == labels)) for k, m in maps.items()},
        "param_difference_fixed_float_mm": mm, "param_difference_fixed_float_mrad": mrad,
        "latency_cycles": sim_rtl.latency, "initiation_interval": 1,
        "rtl_evaluations": sim_rtl.evaluations, "rtl_cycles": sim_rtl.cycles,
        "cycles_per_particle": sim_rtl.cycles / max(sim_rtl.evaluations, 1),
        "simulated_cycles_per_second": sim_rtl.cycles / seconds["rtl"],
        "seconds": seconds,
    }
    return demo, results, summary
