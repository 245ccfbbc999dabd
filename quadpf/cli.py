"""The ``quadpf`` command line (INTERFACES.md): ``run``, ``demo`` and ``synth``."""
import argparse
import sys
import warnings
from pathlib import Path

from tqdm import tqdm

from golden.model.filter import ConfigError, FilterConfig
from golden.model.filter import run as run_float
from golden.model.resample import RESAMPLERS

from .io import InputError, read_demo, read_prior, synthesize_scene, write_demo, write_prior, write_result

BACKENDS = ("float", "fixed", "rtl", "board")


class UsageError(ValueError):
    """A request the command line cannot serve (named in the message)."""


def progress(total, quiet=False, desc="quadpf"):
    """A tqdm progress bar on stderr over ``total`` steps (``bar.update(k - bar.n)`` when
    step k is done): off with ``quiet`` and when stderr is not a terminal (a log or a
    pipe then gets only the run's summary line), redrawn at most every 0.5 s."""
    return tqdm(total=total, desc=desc, unit="step", file=sys.stderr, mininterval=0.5,
                disable=True if quiet else None, dynamic_ncols=True)


def make_backend(name, prior, lanes=1, vcd=None, port=None, baud=115200, simulator=None):
    """The likelihood of a backend name: None (float), the bit-accurate model, the
    simulated datapath (with the bisection lane only if the prior has a general
    quadric: plane, sphere and cylinder need only the closed forms; ``simulator``
    verilator, the default, or amaranth), or a board (``hdl/top.py``; its lane must be
    the one this prior's noise builds) on a serial port or, with ``simulator``, the
    board's whole engine simulated behind its UART at ``baud``."""
    if name not in BACKENDS:
        raise UsageError(f"unknown backend {name!r}; available: {', '.join(BACKENDS)}")
    if (lanes != 1 or vcd) and name != "rtl":
        raise UsageError("--lanes and --vcd apply to the rtl backend only")
    if simulator is not None and name not in ("rtl", "board"):
        raise UsageError("--simulator applies to the rtl and board backends only")
    if name == "board" and (port is None) == (simulator is None):
        raise UsageError("the board backend needs --port (a real board) or --simulator "
                         "(the board's engine simulated), not both")
    if port is not None and name != "board":
        raise UsageError("--port is only used by the board backend")
    if not isinstance(lanes, int) or lanes < 1:
        raise UsageError(f"--lanes must be a positive integer, not {lanes!r}")
    if vcd and (simulator or "verilator") == "verilator":
        raise UsageError("--vcd needs --simulator amaranth (the Verilator build writes no waveforms)")
    if name == "float":
        return None
    from golden.fixed.lane import GENERAL_CODES
    from golden.fixed.model import FixedModel
    from golden.model.kinds import KINDS
    general = any(KINDS[o.kind].code in GENERAL_CODES for o in prior.objects)
    from golden.fixed.host import DatapathInputError, check_noise
    try:
        check_noise(prior.noise)
    except DatapathInputError as e:
        raise UsageError(f"{name} backend: {e}") from None
    if name == "fixed":  # the closed forms alone give the same numbers, faster
        return FixedModel(prior.noise, general=general)
    if name == "board" and port is not None:
        from .driver import Driver, SerialTransport
        return _carrying(Driver(SerialTransport(port, baud), noise=prior.noise), prior)
    from sim.harness import HarnessError
    from sim.verilator import ToolMissing
    try:
        if name == "board":
            return _simulated_board(prior, simulator, baud)
        from sim.harness import RtlModel
        return RtlModel(prior.noise, general=general, lanes=lanes, vcd=vcd,
                        simulator=simulator or "verilator")
    except (ToolMissing, HarnessError) as e:  # the user's to fix (a failed build is not)
        raise UsageError(str(e)) from None


def _simulated_board(prior, simulator, baud):
    """The ULX3S-85F's engine (``hdl.top.BoardTop``, its closed-form lane) in a simulator
    behind its UART pair at ``baud``, through the ``Driver`` (which loads the prior's
    noise model). One lane, where the bitstream has ``hdl.top.DEFAULT_LANES``: the
    results are the same bit for bit (tests/test_top.py), the simulation half the size."""
    from golden.fixed.lane import build_lane
    from hdl.board import load_board
    from hdl.top import BoardTop
    from sim.transport import SimTransport

    from .driver import Driver
    top = BoardTop(load_board("ulx3s-85f"), graph=build_lane(general=False), baud=baud)
    top._MustUse__silence = True  # its engine is simulated, not the pins around it
    transport = SimTransport(top.engine, uart_divisor=top.divisor, simulator=simulator)
    return _carrying(Driver(transport, noise=prior.noise), prior)


def _carrying(board, prior):
    """``board`` if its lane carries every kind of ``prior``, else a UsageError naming them."""
    from .driver import LinkError
    try:
        board.check_kinds(prior)
    except LinkError as e:
        board.close()
        raise UsageError(str(e)) from None
    return board


def _cmd_run(args):
    demo = read_demo(args.demo)
    prior = read_prior(args.prior)
    config = FilterConfig(particles=args.particles, resampler=args.resampler)
    backend = make_backend(args.backend, prior, lanes=args.lanes, vcd=args.vcd, port=args.port,
                           baud=args.baud, simulator=args.simulator)
    timings = {}
    try:
        with progress(len(demo.t), args.quiet, f"quadpf run ({args.backend})") as bar:
            result = run_float(prior, demo.t, demo.p, demo.q, demo.wrench, config, args.seed,
                               progress=None if bar.disable else lambda k, n: bar.update(k - bar.n),
                               backend=backend, refine=not args.no_refine, timings=timings)
    finally:
        if hasattr(backend, "rtl"):
            backend.rtl.close()
        elif hasattr(backend, "transport"):
            backend.transport.close()
    write_result(args.out, result)
    if args.plot:
        from .plot import plot_probabilities
        plot_probabilities(result, args.plot, labels=demo.labels,
                           title=f"{args.demo}: {args.backend}, {args.particles} particles, seed {args.seed}")
    if not args.quiet:
        s = result["stats"]
        touched = ", ".join(o["name"] for o in result["objects"]) or "none"
        ref = result.get("refinement")
        refined = (f"refined in {timings['refine_s']:.1f} s ({ref['iterations']} iterations"
                   f"{'' if ref['converged'] else ', not converged'})" if ref else "not refined")
        print(f"quadpf: {len(demo.t)} steps in {timings['filter_s']:.1f} s; objects touched: {touched}; "
              f"{refined}; resets {s['resets']}, resamples {s['resamples']}; wrote {args.out}", file=sys.stderr)
    return 0


def _cmd_demo(args):
    from golden.scenes.demo import make_demo
    demo = make_demo(args.seed)
    write_prior(args.prior_out, demo.prior)
    write_demo(args.out, demo.t, demo.p, demo.q, demo.wrench, demo.labels)
    return 0


def _cmd_synth(args):
    demo = synthesize_scene(args.scene, args.seed)  # the whole scene checked before anything is written
    write_prior(args.prior_out, demo.prior)
    try:
        write_demo(args.out, demo.t, demo.p, demo.q, demo.wrench, demo.labels)
    except BaseException:  # leave no prior without its demonstration
        Path(args.prior_out).unlink(missing_ok=True)
        raise
    return 0


def parser():
    ap = argparse.ArgumentParser(prog="quadpf", description=__doc__)
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="run the filter over a demonstration file")
    r.add_argument("demo", help="demonstration CSV (INTERFACES.md)")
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
    s = sub.add_parser("synth", help="write the labelled demonstration of a scene file (README, 'Scene format') "
                                     "and its prior")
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
