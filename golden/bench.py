"""``make bench``: throughput of the float contact model and of the filter step.

Prints the figures and writes them to a JSON file. One core (Numba runs single-threaded
here). The particles are draws from the built-in demonstration's prior, evaluated at
real samples of it, so the mix of kinds, distances and hard cases is the filter's own.
"""
import argparse
import json
import os
import platform
import time

import numpy as np


def _best_rate(fn, count, repeat=5):
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return count / best, best


def bench_likelihood(n=200_000, seed=0):
    from golden.demo import make_demo
    from golden.filter import FilterConfig, ParticleFilter
    from golden.likelihood import Measurement, log_lik
    demo = make_demo(seed)
    pf = ParticleFilter(demo.prior, FilterConfig(particles=n), seed)
    contact = np.flatnonzero(np.array(demo.labels) != "no_contact")
    meas = [Measurement.from_sample(demo.p[k], demo.q[k], demo.wrench[k]) for k in contact[::50][:8]]
    out = {}
    for label, sel in [("mixed prior", pf.obj > 0)] + [
            (o.kind, pf.obj == j) for j, o in enumerate(demo.prior.objects, start=1)]:
        args = [a[sel].copy() for a in (pf.kind, pf.R_e, pf.p_e, pf.l, pf.delta, pf.c)]
        log_lik(*[a[:10] for a in args], meas[0], pf.const)  # compile outside the timing
        count = sel.sum() * len(meas)
        rate, _ = _best_rate(lambda: [log_lik(*args, m, pf.const) for m in meas], count)
        out[label] = rate
    return out


def bench_step(n=80_000, steps=200, seed=0):
    """Milliseconds per filter step over a stretch of the demonstration with contact."""
    from golden.demo import make_demo
    from golden.filter import FilterConfig, ParticleFilter
    from golden.likelihood import Measurement
    demo = make_demo(seed)
    pf = ParticleFilter(demo.prior, FilterConfig(particles=n), seed)
    ms = []
    for k in range(steps):
        m = Measurement.from_sample(demo.p[k], demo.q[k], demo.wrench[k])
        t0 = time.perf_counter()
        pf.step(m)
        ms.append(1e3 * (time.perf_counter() - t0))
    ms = np.array(ms[5:])
    return {"particles": n, "steps": steps, "ms_mean": float(ms.mean()),
            "ms_median": float(np.median(ms)), "ms_p95": float(np.percentile(ms, 95)),
            "steps_per_s": float(1e3 / ms.mean()), "resamples": pf.stats["resamples"],
            "resets": pf.stats["resets"]}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", default="build/bench.json")
    ap.add_argument("--particles", type=int, default=80_000)
    args = ap.parse_args(argv)
    os.environ.setdefault("NUMBA_NUM_THREADS", "1")
    lik = bench_likelihood()
    step = bench_step(args.particles)
    report = {"machine": {"cpu": platform.processor() or platform.machine(),
                          "python": platform.python_version(), "cores_used": 1},
              "float_likelihood_evals_per_s": lik, "float_filter_step": step}
    for k, v in lik.items():
        print(f"float contact model, {k:12s}: {v / 1e6:6.2f} M likelihood evaluations/s")
    print(f"float filter step at {step['particles']} particles: {step['ms_mean']:.1f} ms mean, "
          f"{step['ms_median']:.1f} ms median, {step['ms_p95']:.1f} ms p95 "
          f"({step['steps_per_s']:.1f} steps/s)")
    os.makedirs(os.path.dirname(args.out) or ".", exist_ok=True)
    with open(args.out, "w") as f:
        json.dump(report, f, indent=2)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
