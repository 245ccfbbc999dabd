"""``make sim`` (``python -m quadpf.simulate``): the built-in demonstration through the
cycle-accurate simulation of the datapath, beside the ``float`` and ``fixed`` backends
(``sim.demo``); prints the agreement, the cycles per particle and the simulation's
speed, and writes the three results, the plot (Fig. 7 with the truth) and ``sim.json``.
"""
import argparse
import json
import sys
from pathlib import Path

from sim.demo import compare_backends

from .cli import progress
from .io import atomic_write, write_result
from .plot import plot_probabilities


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python -m quadpf.simulate",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("--particles", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--steps", type=int, default=1940,
                    help="the stretch simulated (default: table, drum and ball, once each)")
    ap.add_argument("--lanes", type=int, default=1)
    ap.add_argument("--stall", type=float, default=0.0, help="share of cycles with o.ready low")
    ap.add_argument("--vcd", help="write the waveforms to this VCD file (large)")
    ap.add_argument("--out", default="build/sim")
    ap.add_argument("--quiet", action="store_true", help="no progress bars")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    print(f"sim: demonstration seed {args.seed}, {args.steps} steps at most, "
          f"{args.particles} particles", file=sys.stderr)
    bars = {}

    def step(name, k, total):  # a bar per backend (quadpf.cli's), closed at its last step
        bar = bars.get(name) or bars.setdefault(name, progress(total, args.quiet, f"sim ({name})"))
        bar.update(k - bar.n)
        if k == total:
            bar.close()

    demo, results, s = compare_backends(args.particles, args.seed, args.steps, args.lanes,
                                        args.stall, args.vcd, progress=step)
    K = s["steps"]
    for name, result in results.items():
        write_result(out / f"result_{name}.json", result)
    fig = plot_probabilities(results["rtl"], out / "fig7_rtl.png", labels=list(demo.labels[:K]),
                             title=f"rtl backend (Amaranth simulation), {args.particles} "
                                   f"particles, steps 0-{K - 1}")
    atomic_write(out / "sim.json", json.dumps(s, indent=2) + "\n")
    acc, sec = s["map_accuracy"], s["seconds"]
    print(f"""
sim: {K} steps, {args.particles} particles
  rtl result identical to fixed:   {s['rtl_identical_to_fixed']}
  MAP agreement rtl/fixed:         {s['map_agreement_rtl_fixed']:.4f}
  MAP agreement fixed/float:       {s['map_agreement_fixed_float']:.4f}
  MAP = label (float/fixed/rtl):   {acc['float']:.4f} / {acc['fixed']:.4f} / {acc['rtl']:.4f}
  parameters fixed vs float:       {s['param_difference_fixed_float_mm']:.3f} mm, \
{s['param_difference_fixed_float_mrad']:.3f} mrad (largest)
  datapath: latency {s['latency_cycles']} cycles, II 1; {s['cycles_per_particle']:.2f} cycles \
per particle
    with {args.particles} particles a step (the pipeline fills and drains every measurement)
  simulation: {s['rtl_cycles']} cycles, {s['simulated_cycles_per_second']:.0f} cycles/s;
    float {sec['float']:.1f} s, fixed {sec['fixed']:.1f} s, rtl {sec['rtl']:.1f} s
  wrote {fig}, {out / 'sim.json'}, {out}/result_*.json""")
    if not s["rtl_identical_to_fixed"]:
        print("sim: FAIL: the rtl result differs from the fixed one", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
