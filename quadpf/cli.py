"""The ``quadpf`` command line (``docs/interfaces.md``): ``run``, ``demo``, ``synth``, and for
live use ``stream``, ``replay`` and ``view``."""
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
from .live import LIVE_BUDGET


def progress(total, quiet=False, desc="quadpf"):
    """A tqdm progress bar on stderr over ``total`` steps (``bar.update(k - bar.n)`` when
    step k is done): off with ``quiet`` and when stderr is not a terminal (a log or a
    pipe then gets only the run's summary line), redrawn at most every 0.5 s."""
    return tqdm(total=total, desc=desc, unit="step", file=sys.stderr, mininterval=0.5,
                disable=True if quiet else None, dynamic_ncols=True)


def _cmd_run(args):
    demo = read_demo(args.demo)
    prior = read_prior(args.prior)
    config = FilterConfig(particles=args.particles, resampler=args.resampler, move_budget=_budget(args))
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


def _budget(args):
    """--move-budget B (evaluations per step, as a multiple of --particles), 0 for none."""
    b = args.move_budget
    if b is not None and not b >= 0:
        raise UsageError(f"--move-budget must be at least 0, got {b}")
    return None if not b else max(1, int(round(b * args.particles)))


def _cmd_stream(args):
    from pathlib import Path

    from .stream import check_input, stream
    prior = read_prior(args.prior)  # the input checked before any output is opened
    try:
        check_input(args.input)
    except ValueError as e:
        raise UsageError(str(e)) from None
    for what, path in (("--out", None if args.out == "-" else args.out), ("--result", args.result)):
        if path is not None and not Path(path).resolve().parent.is_dir():
            raise UsageError(f"{what} {path}: its directory does not exist")
    budget = _budget(args)
    out = sys.stdout if args.out == "-" else open(args.out, "w", encoding="utf-8")
    try:
        stream(prior, args.input, out, args.result, particles=args.particles, backend=args.backend,
               seed=args.seed, move_budget=budget, refine=not args.no_refine)
    except ValueError as e:
        raise UsageError(str(e)) from None
    finally:
        if out is not sys.stdout:
            out.close()
    return 0


def _cmd_replay(args):
    from .stream import replay
    try:
        replay(args.demo, rate=args.rate, to=args.to)
    except ValueError as e:
        if isinstance(e, InputError):
            raise
        raise UsageError(str(e)) from None
    return 0


def _cmd_view(args):
    from .view import view
    view(args.input, seconds=args.seconds, png=args.png)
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
    r.add_argument("--move-budget", type=float, default=None,
                   help="resample-move work per step, in likelihood evaluations per particle (the rest "
                        "carried to the next steps; default: every move at once)")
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
    st = sub.add_parser("stream", help="run the filter on samples as they come, a JSON line out per step")
    st.add_argument("--prior", required=True, help="prior JSON")
    st.add_argument("--in", dest="input", default="-",
                    help="-, tcp://HOST:PORT (listen there), udp://HOST:PORT or a file (default -: stdin)")
    st.add_argument("--out", default="-", help="the per-step JSON lines (default -: stdout)")
    st.add_argument("--result", help="result JSON written at the end of the input or on SIGINT/SIGTERM")
    st.add_argument("--particles", type=int, default=4096)
    st.add_argument("--seed", type=int, default=0)
    st.add_argument("--backend", choices=("float", "fixed"), default="float")
    st.add_argument("--move-budget", type=float, default=LIVE_BUDGET,
                    help=f"resample-move work per step, in likelihood evaluations per particle "
                         f"(default {LIVE_BUDGET:g}; 0: every move at once, as quadpf run)")
    st.add_argument("--no-refine", action="store_true", help="the result without the batch refinement")
    st.set_defaults(func=_cmd_stream)
    rp = sub.add_parser("replay", help="play a demonstration file as a live sensor would, at its time stamps")
    rp.add_argument("demo", help="demonstration CSV")
    rp.add_argument("--rate", type=float, default=1.0, help="times faster than recorded (default 1)")
    rp.add_argument("--to", default="-", help="-, tcp://HOST:PORT or udp://HOST:PORT (default -: stdout)")
    rp.set_defaults(func=_cmd_replay)
    v = sub.add_parser("view", help="draw a stream's probabilities and estimates as they come")
    v.add_argument("input", nargs="?", default="-", help="quadpf stream's JSON lines (default -: stdin)")
    v.add_argument("--seconds", type=float, default=10.0, help="the window of P(O) drawn (default 10 s)")
    v.add_argument("--png", help="also write the last picture to this PNG (no window: for a log or a test)")
    v.set_defaults(func=_cmd_view)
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
