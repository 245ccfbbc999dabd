"""The ``quadpf`` command line (``docs/interfaces.md``): ``run``, ``demo`` and ``synth``."""
import argparse
import sys
import warnings
from pathlib import Path

from tqdm import tqdm

from golden.model.filter import ConfigError, FilterConfig
from golden.model.filter import run as run_float
from golden.model.resample import RESAMPLERS

from .backends import BACKENDS, UsageError, make_backend
from .io import (
    InputError,
    read_demo,
    read_prior,
    result_document,
    synthesize_scene,
    write_demo,
    write_prior,
    write_result,
)


def progress(total, quiet=False, desc="quadpf"):
    """A tqdm progress bar on stderr over ``total`` steps (``bar.update(k - bar.n)`` when
    step k is done): off with ``quiet`` and when stderr is not a terminal (a log or a
    pipe then gets only the run's summary line), redrawn at most every 0.5 s."""
    return tqdm(total=total, desc=desc, unit="step", file=sys.stderr, mininterval=0.5,
                disable=True if quiet else None, dynamic_ncols=True)


def _cmd_run(args):
    demo = read_demo(args.demo)
    prior = read_prior(args.prior)
    config = FilterConfig(particles=args.particles, resampler=args.resampler)
    timings = {}
    with make_backend(args.backend, prior, lanes=args.lanes, vcd=args.vcd, port=args.port, baud=args.baud,
                      simulator=args.simulator) as backend:
        with progress(len(demo), args.quiet, f"quadpf run ({args.backend})") as bar:
            result = run_float(prior, demo, config, args.seed,
                               progress=None if bar.disable else lambda k, n: bar.update(k - bar.n),
                               backend=backend, refine=not args.no_refine, timings=timings)
    doc = result_document(result)
    write_result(args.out, doc)
    if args.plot:
        from .plot import plot_probabilities
        plot_probabilities(doc, args.plot, labels=demo.labels,
                           title=f"{args.demo}: {args.backend}, {args.particles} particles, seed {args.seed}")
    if not args.quiet:
        s = result.stats
        touched = ", ".join(o.name for o in result.objects) or "none"
        ref = result.refinement
        refined = (f"refined in {timings['refine_s']:.1f} s ({ref['iterations']} iterations"
                   f"{'' if ref['converged'] else ', not converged'})" if ref else "not refined")
        print(f"quadpf: {len(demo)} steps in {timings['filter_s']:.1f} s; objects touched: {touched}; "
              f"{refined}; resets {s['resets']}, resamples {s['resamples']}; wrote {args.out}", file=sys.stderr)
        for o in result.objects:
            if not o.reliable:
                print(f"quadpf: warning: {o.name}'s estimate is unreliable: {'; '.join(o.notes)}", file=sys.stderr)
    return 0


def _cmd_demo(args):
    from golden.scenes.demo import make_demo
    demo = make_demo(args.seed)
    write_prior(args.prior_out, demo.prior)
    write_demo(args.out, demo)
    return 0


def _cmd_synth(args):
    demo = synthesize_scene(args.scene, args.seed)  # the whole scene checked before anything is written
    write_prior(args.prior_out, demo.prior)
    try:
        write_demo(args.out, demo)
    except BaseException:  # leave no prior without its demonstration
        Path(args.prior_out).unlink(missing_ok=True)
        raise
    return 0


def parser():
    ap = argparse.ArgumentParser(prog="quadpf", description=__doc__)
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="run the filter over a demonstration file")
    r.add_argument("demo", help="demonstration CSV (docs/interfaces.md)")
    r.add_argument("--prior", required=True, help="prior JSON")
    r.add_argument("--out", required=True, help="result JSON to write")
    r.add_argument("--particles", type=int, default=20000)
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--backend", choices=BACKENDS, default="float")
    r.add_argument("--resampler", choices=sorted(RESAMPLERS), default="systematic")
    r.add_argument("--lanes", type=int, default=1, help="rtl: datapath lanes simulated")
    r.add_argument("--vcd", help="rtl: write the simulation's waveforms to this VCD file "
                                 "(--simulator amaranth)")
    r.add_argument("--simulator", choices=("verilator", "amaranth"), default=None,
                   help="rtl (default verilator): the simulator of the datapath; board: simulate "
                        "the board's engine behind its UART instead of using --port")
    r.add_argument("--port", help="board: the serial port of the board (e.g. /dev/ttyUSB0)")
    r.add_argument("--baud", type=int, default=115200,
                   help="board: the UART's baud rate (a simulated board runs at the ratio of its "
                        "60 MHz clock to it)")
    r.add_argument("--no-refine", action="store_true",
                   help="skip the batch refinement: the result is the filter's online estimate")
    r.add_argument("--plot", help="write the probability plot (Fig. 7) to this PNG")
    r.add_argument("--quiet", action="store_true", help="no progress on stderr")
    r.set_defaults(func=_cmd_run)
    d = sub.add_parser("demo", help="write the built-in demonstration and its prior")
    d.add_argument("out", help="demonstration CSV to write")
    d.add_argument("--prior-out", required=True, help="prior JSON to write")
    d.add_argument("--seed", type=int, default=0)
    d.set_defaults(func=_cmd_demo)
    s = sub.add_parser("synth", help="write the labelled demonstration of a scene file "
                                     "(docs/interfaces.md, 'Scene file') and its prior")
    s.add_argument("scene", help="scene JSON to read")
    s.add_argument("out", help="demonstration CSV to write")
    s.add_argument("--prior-out", required=True, help="prior JSON to write")
    s.add_argument("--seed", type=int, default=0)
    s.set_defaults(func=_cmd_synth)
    return ap


def main(argv=None):
    args = parser().parse_args(argv)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("default")
            warnings.showwarning = lambda m, c, f, l, file=None, line=None: print(
                f"quadpf: warning: {m}", file=sys.stderr)
            return args.func(args)
    except (InputError, ConfigError, UsageError, OSError) as e:  # the user's to fix
        print(f"quadpf: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
