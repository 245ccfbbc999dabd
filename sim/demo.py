"""``make sim``: the built-in demonstration through the cycle-accurate simulation of
the datapath, against the ``float`` and ``fixed`` backends.

The golden filter does the resampling and the discrete state; the ``rtl`` backend
computes every measurement update's likelihoods in Amaranth's simulator (the move
step's history re-evaluations use the bit-accurate model, which equals the RTL bit
for bit). Prints the agreement, the cycles per particle and the simulation speed;
writes the three results, the plot (Fig. 7 with the truth) and a summary JSON.
"""
import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from golden.fixed.datapath import FixedModel
from golden.scenes.demo import make_demo
from golden.model.filter import FilterConfig, run
from quadpf.cli import Progress
from quadpf.io import write_result
from quadpf.plot import plot_probabilities
from sim.harness import RtlModel

ANGLES = ("thx", "thy", "thz")


def param_differences(a, b):
    """Largest |a - b| over the objects both results hold: (mm, mrad)."""
    mm = mrad = 0.0
    for oa in a["objects"]:
        ob = next((o for o in b["objects"] if o["name"] == oa["name"]), None)
        if ob is None:
            return float("inf"), float("inf")
        for k, v in oa["params"].items():
            d = abs(v - ob["params"][k]) * 1e3
            if k in ANGLES:
                mrad = max(mrad, d)
            else:
                mm = max(mm, d)
    return mm, mrad


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python -m sim.demo", description=__doc__.splitlines()[0])
    ap.add_argument("--particles", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--steps", type=int, default=1940,
                    help="the stretch simulated (default: table, drum and ball, once each)")
    ap.add_argument("--lanes", type=int, default=1)
    ap.add_argument("--stall", type=float, default=0.0, help="share of cycles with o.ready low")
    ap.add_argument("--vcd", help="write the waveforms to this VCD file (large)")
    ap.add_argument("--out", default="build/sim")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    demo = make_demo(args.seed)
    K = min(args.steps, len(demo.t))
    touched = sorted(set(demo.labels[:K]) - {"no_contact"})
    print(f"sim: demonstration seed {args.seed}, steps 0..{K - 1} ({K / 100:.1f} s; contacts: "
          f"{', '.join(touched)}), {args.particles} particles, seed {args.seed}", file=sys.stderr)
    config = FilterConfig(particles=args.particles)
    data = (demo.prior, demo.t[:K], demo.p[:K], demo.q[:K], demo.wrench[:K], config, args.seed)
    results, seconds = {}, {}
    rtl = RtlModel(demo.prior.noise, general=False, lanes=args.lanes, stall=args.stall, vcd=args.vcd)
    backends = {"float": None, "fixed": FixedModel(demo.prior.noise), "rtl": rtl}
    try:
        for name, backend in backends.items():
            t0 = time.perf_counter()
            results[name] = run(*data, progress=Progress(f"sim ({name})"), backend=backend)
            seconds[name] = time.perf_counter() - t0
            write_result(out / f"result_{name}.json", results[name])
    finally:
        rtl.rtl.close()

    labels = np.array(demo.labels[:K])
    maps = {k: np.array(r["map"]) for k, r in results.items()}
    strip = lambda r: {k: v for k, v in r.items() if k != "backend"}
    sim_rtl = rtl.rtl
    mm, mrad = param_differences(results["fixed"], results["float"])
    summary = {
        "steps": K, "particles": args.particles, "seed": args.seed, "lanes": args.lanes,
        "stall": args.stall,
        "rtl_identical_to_fixed": strip(results["rtl"]) == strip(results["fixed"]),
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
    fig = plot_probabilities(results["rtl"], out / "fig7_rtl.png", labels=list(labels),
                             title=f"rtl backend (Amaranth simulation), {args.particles} particles, "
                                   f"steps 0-{K - 1}")
    (out / "sim.json").write_text(json.dumps(summary, indent=2) + "\n")
    print(f"""
sim: {K} steps, {args.particles} particles
  rtl result identical to fixed:   {summary['rtl_identical_to_fixed']}
  MAP agreement rtl/fixed:         {summary['map_agreement_rtl_fixed']:.4f}
  MAP agreement fixed/float:       {summary['map_agreement_fixed_float']:.4f}
  MAP = label (float/fixed/rtl):   {summary['map_accuracy']['float']:.4f} / {summary['map_accuracy']['fixed']:.4f} / {summary['map_accuracy']['rtl']:.4f}
  parameters fixed vs float:       {mm:.3f} mm, {mrad:.3f} mrad (largest)
  datapath: latency {sim_rtl.latency} cycles, II 1; {summary['cycles_per_particle']:.2f} cycles per particle
    with {args.particles} particles a step (the pipeline fills and drains every measurement)
  simulation: {sim_rtl.cycles} cycles, {summary['simulated_cycles_per_second']:.0f} cycles/s;
    float {seconds['float']:.1f} s, fixed {seconds['fixed']:.1f} s, rtl {seconds['rtl']:.1f} s
  wrote {fig}, {out / 'sim.json'}, {out}/result_*.json""")
    ok = summary["rtl_identical_to_fixed"]
    if not ok:
        print("sim: FAIL: the rtl result differs from the fixed one", file=sys.stderr)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
