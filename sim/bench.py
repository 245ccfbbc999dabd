"""``make bench`` (datapath half): the bit-accurate model's evaluations per second, and
the datapath's latency, initiation interval and simulated cycles per second.

Particles are the demonstration prior's draws at samples of the demonstration in
contact, and general quadrics around the ball (as ``golden.bench``). Prints the figures
and writes them to a JSON file.
"""
import argparse
import json
import os
import time

import numpy as np

from golden.bench import best_rate
from golden.model.backend import Geometry
from golden.provenance import provenance


def _sets(n, seed):
    from golden.model.filter import FilterConfig, ParticleFilter
    from golden.model.frames import euler_to_R
    from golden.model.kinds import KINDS, shape_terms
    from golden.model.likelihood import Measurement
    from golden.scenes.demo import make_demo
    demo = make_demo(seed)
    pf = ParticleFilter(demo.prior, FilterConfig(particles=n), seed)
    contact = np.flatnonzero(np.array(demo.labels) != "no_contact")
    meas = [Measurement.from_sample(demo.p[k], demo.q[k], demo.wrench[k]) for k in contact[::50][:4]]
    sel = pf.obj > 0
    sets = {"demo prior (plane, sphere, cylinder)":
            [a[sel].copy() for a in (pf.kind, pf.R_e, pf.p_e, pf.l, pf.delta, pf.c)]}
    rng = np.random.default_rng(seed)
    m = n // 4
    row = np.zeros((m, 9))
    row[:, :3] = rng.uniform([0.07, 0.11, 0.0], [0.23, 0.27, 0.16], (m, 3))
    row[:, 3:6] = rng.uniform(-0.2, 0.2, (m, 3))
    row[:, 6:] = rng.uniform(0.02, 0.1, (m, 3))
    code = np.full(m, KINDS["ellipsoid"].code)
    l, d = shape_terms(code, row)
    sets["ellipsoid (bisection)"] = [code, euler_to_R(row[:, 3], row[:, 4], row[:, 5]),
                                     row[:, :3].copy(), l, d, rng.uniform(0.07, 0.17, m)]
    return sets, meas, pf.const, demo.prior.noise


def bench_model(n=40_000, seed=0):
    """Evaluations per second of FixedModel.log_lik (host preparation included) and of
    the integer graph alone."""
    from golden.fixed.host import prepare_measurement, prepare_particles
    from golden.fixed.model import FixedModel
    sets, meas, const, noise = _sets(n, seed)
    model = FixedModel(noise)
    out = {}
    for label, args in sets.items():
        count = args[0].size * len(meas)
        out[label], _ = best_rate(lambda: [model.log_lik(Geometry(*args), m, const) for m in meas], count, 3)
        regs = prepare_particles(*args)
        mregs = [prepare_measurement(m, const) for m in meas]
        out[label + ", graph only"], _ = best_rate(
            lambda: [model.evaluate_regs(regs, r) for r in mregs], count, 3)
    return out


def bench_rtl(seed=0):
    """Latency, II and simulation speed of the closed-form lane and of the full lane, in
    Amaranth's simulator and in Verilator (whose build, cached, is not timed)."""
    from golden.fixed.host import prepare_measurement, prepare_particles
    from golden.fixed.model import FixedModel
    from sim.harness import RtlDatapath
    sets, meas, const, noise = _sets(20000, seed)
    out = {}
    for label, general, n, lanes, simulator, lane in (
            ("closed-form lane", False, 3000, 1, "amaranth", {}),
            ("closed-form lane x4", False, 3000, 4, "amaranth", {}),
            ("full lane (bisection)", True, 400, 1, "amaranth", {}),
            ("board lane (radix 2, deep)", False, 20000, 1, "verilator", {"digits": 1, "deep": True}),
            ("closed-form lane x4", False, 20000, 4, "verilator", {}),
            ("full lane (bisection) x2", True, 4000, 2, "verilator", {})):
        label = f"{simulator}: {label}"
        args = sets["demo prior (plane, sphere, cylinder)"] if not general else \
            sets["ellipsoid (bisection)"]
        args = [a[:n] for a in args]
        n = len(args[0])
        model = FixedModel(noise, general=general)
        regs, mregs = prepare_particles(*args, general=general), prepare_measurement(meas[0], const)
        with RtlDatapath(model.graph, lanes=lanes, simulator=simulator, **lane) as rtl:
            rtl.run({k: v[:8] for k, v in regs.items()}, mregs)  # compile the simulation
            t0 = time.perf_counter()
            _, _, _, cycles = rtl.run(regs, mregs)
            dt = time.perf_counter() - t0
            out[label] = {"lanes": lanes, "latency_cycles": rtl.latency, "initiation_interval": 1,
                          "graph_nodes": len(model.graph.nodes), "particles": n,
                          "cycles": cycles, "simulated_cycles_per_s": cycles / dt,
                          "simulated_evaluations_per_s": n / dt}
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="build/bench_datapath.json")
    args = ap.parse_args(argv)
    model = bench_model()
    rtl = bench_rtl()
    for k, v in model.items():
        print(f"fixed model, {k:48s}: {v / 1e6:6.3f} M evaluations/s")
    for k, v in rtl.items():
        print(f"rtl {k:40s}: latency {v['latency_cycles']} cycles, II {v['initiation_interval']}, "
              f"{v['lanes']} lane(s); simulated {v['simulated_cycles_per_s']:.0f} cycles/s "
              f"({v['simulated_evaluations_per_s']:.0f} evaluations/s)")
    report = {"provenance": provenance(), "cores_used": 1,
              "fixed_model_evals_per_s": model, "rtl": rtl}
    os.makedirs(os.path.dirname(args.out) or ".", exist_ok=True)
    with open(args.out, "w") as f:
        json.dump(report, f, indent=2)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
