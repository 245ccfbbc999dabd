"""``make sim`` (``python -m quadpf.simulate``): the built-in demonstration through the
cycle-accurate simulation of the board's datapath (``sim.demo``), beside the ``float``
and ``fixed`` backends; prints the agreement, the cycles and the simulation's speed,
and writes the three results, the plot (Fig. 7 with the truth) and ``sim.json``.
"""
import argparse
import json
import os
import sys
from pathlib import Path

from sim.demo import compare_backends
from sim.harness import SIMULATORS, HarnessError
from sim.verilator import ToolMissing

from .cli import progress
from .io import atomic_write, write_result
from .plot import plot_probabilities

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
    except (ToolMissing, HarnessError) as e:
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
