"""``make bench``: throughput of the float contact model and of the filter step.

Prints the figures and writes them to a JSON file. The likelihood's kernels run on every
core (Numba's prange over particles); the rest of the filter step is one core's Python.
The particles are draws from the built-in demonstration's prior, evaluated at
real samples of it, so the mix of kinds, distances and hard cases is the filter's own.
"""
import argparse
import json
import os
import time

import numpy as np

from golden.provenance import provenance


def best_rate(fn, count, repeat=5):
    """``count`` items per second of ``fn``'s best of ``repeat`` runs, and that time."""
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return count / best, best


def bench_likelihood(n=200_000, seed=0):
    """Evaluations per second of the contact model: the demonstration prior's own kinds
    (sphere and cylinder take their closed forms) and general quadrics (the bracketed
    Newton solver), at samples of the demonstration in contact."""
    from golden.model.filter import FilterConfig, ParticleFilter
    from golden.model.kinds import KINDS, shape_terms
    from golden.model.likelihood import Measurement, log_lik
    from golden.scenes.demo import make_demo
    demo = make_demo(seed)
    pf = ParticleFilter(demo.prior, FilterConfig(particles=n), seed)
    contact = np.flatnonzero(np.array(demo.labels) != "no_contact")
    meas = [Measurement.from_sample(demo.p[k], demo.q[k], demo.wrench[k]) for k in contact[::50][:8]]
    cases = [("demo prior, all kinds", pf.obj > 0)] + [
        (o.kind, pf.obj == j) for j, o in enumerate(demo.prior.objects, start=1)]
    sets = [(label, [a[sel].copy() for a in (pf.kind, pf.R_e, pf.p_e, pf.l, pf.delta, pf.c)])
            for label, sel in cases]
    rng = np.random.default_rng(seed)
    for kind in ("ellipsoid", "hyperboloid1", "cone"):  # general quadrics around the ball
        m = n // 4
        row = np.zeros((m, 9))
        row[:, :3] = rng.uniform([0.07, 0.11, 0.0], [0.23, 0.27, 0.16], (m, 3))
        row[:, 3:6] = rng.uniform(-0.2, 0.2, (m, 3))
        row[:, 6:] = rng.uniform(0.02, 0.1, (m, 3))
        code = np.full(m, KINDS[kind].code)
        l, d = shape_terms(code, row)
        from golden.model.frames import euler_to_R
        sets.append((kind + " (solver)", [code, euler_to_R(row[:, 3], row[:, 4], row[:, 5]),
                                          row[:, :3].copy(), l, d, rng.uniform(0.07, 0.17, m)]))
    out = {}
    for label, args in sets:
        log_lik(*[a[:10] for a in args], meas[0], pf.const)  # compile outside the timing
        count = args[0].size * len(meas)
        out[label], _ = best_rate(lambda: [log_lik(*args, m, pf.const) for m in meas], count)
    return out


def bench_step(n=80_000, seed=0, progress=True):
    """Milliseconds per filter step over the whole demonstration; steps with and
    without a resample-move are reported apart (the paper's filter has no move)."""
    import sys

    from golden.model.filter import FilterConfig, ParticleFilter
    from golden.model.likelihood import Measurement
    from golden.model.refine import refine_environment
    from golden.scenes.demo import make_demo
    demo = make_demo(seed)
    pf = ParticleFilter(demo.prior, FilterConfig(particles=n), seed)
    ms, moved, meas, prob = [], [], [], []
    for k in range(len(demo.t)):
        m = Measurement.from_sample(demo.p[k], demo.q[k], demo.wrench[k])
        meas.append(m)
        before = pf.stats["resamples"]
        t0 = time.perf_counter()
        prob.append(pf.step(m)[0])
        ms.append(1e3 * (time.perf_counter() - t0))
        moved.append(pf.stats["resamples"] > before)
        if progress and k % 500 == 0:
            print(f"bench: filter step {k}/{len(demo.t)}", file=sys.stderr)
    t0 = time.perf_counter()  # the batch refinement of the environment model, after the run
    refine_environment(demo.prior, pf.const, meas, np.array(prob), *pf.environment())
    refine_s = time.perf_counter() - t0
    ms, moved = np.array(ms[5:]), np.array(moved[5:])
    return {"particles": n, "steps": int(ms.size), "ms_mean": float(ms.mean()),
            "ms_median": float(np.median(ms)), "ms_p95": float(np.percentile(ms, 95)),
            "ms_mean_without_resampling": float(ms[~moved].mean()),
            "ms_mean_with_resample_move": float(ms[moved].mean()) if moved.any() else None,
            "resampling_steps": int(moved.sum()), "steps_per_s": float(1e3 / ms.mean()),
            "moves": pf.stats["moves"], "acceptance": pf.stats["accepted"] / max(1, pf.stats["moves"]),
            "refine_s": refine_s}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", default="build/bench.json")
    ap.add_argument("--particles", type=int, default=80_000)
    args = ap.parse_args(argv)
    os.environ.setdefault("NUMBA_NUM_THREADS", "1")
    lik = bench_likelihood()
    step = bench_step(args.particles)
    report = {"provenance": provenance(), "cores_used": 1,
              "float_likelihood_evals_per_s": lik, "float_filter_step": step}
    for k, v in lik.items():
        print(f"float contact model, {k:22s}: {v / 1e6:6.2f} M likelihood evaluations/s")
    print(f"float filter step at {step['particles']} particles over the demonstration "
          f"({step['steps']} steps): {step['ms_mean']:.1f} ms mean ({step['steps_per_s']:.1f} steps/s), "
          f"{step['ms_median']:.1f} ms median, {step['ms_p95']:.1f} ms p95")
    print(f"  without resampling {step['ms_mean_without_resampling']:.1f} ms; with a resample-move "
          f"{step['ms_mean_with_resample_move']:.1f} ms on {step['resampling_steps']} steps")
    print(f"batch refinement of the environment model after the run: {step['refine_s']:.2f} s")
    os.makedirs(os.path.dirname(args.out) or ".", exist_ok=True)
    with open(args.out, "w") as f:
        json.dump(report, f, indent=2)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
