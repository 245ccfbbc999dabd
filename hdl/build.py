# amaranth: UnusedElaboratable=no
# (a build that stops before elaboration, e.g. on a bad report hook, leaves the clock
# domain and the top unused; the error says why, the warning would only add noise)
"""Bitstream build flow: any top-level design, one board, the YoWASP tools.

``build(top_factory, board, build_dir)`` loads ``constraints/<board>.toml``, makes the
``sync`` clock domain with the board's PLL (:class:`hdl.pll.PLLDomain`), asks the
top-level factory for the design, lets the board's amaranth-boards platform write the
build files, runs yosys, nextpnr (with ``--report``) and the bitstream packer, and
writes ``<build_dir>/report.json``: device, target and achieved clock, whether timing
passed, utilisation, tool versions, build time, and whatever the top adds through its
report hook.  Command line: ``python -m hdl.build --board ulx3s-85f --out build/ulx3s-85f``.

Its parts: ``hdl.board`` (the board files), ``hdl.tools`` (the venv's tools, run from the
platform's build plan, ``build_top.json``, with no shell and no system-installed tool;
each tool's output in ``<build_dir>/<tool>.log``), ``hdl.nextpnr`` (its report read).

The top-level factory is called as ``top_factory(board)`` with the :class:`Board`
(its ``request(platform, role)`` gives the board's resources, its ``sync_hz`` the
clock frequency) and returns an Elaboratable clocked by ``sync``.  Report hook: if
the top has ``report_fields`` (a dict, or a method returning one), its JSON-able
entries are added to report.json; they may not reuse a key of the flow's own.
"""
import argparse
import inspect
import json
import sys
import time
from pathlib import Path

from amaranth.hdl import ClockDomain, Module

from golden.provenance import provenance

from .board import Board, BuildConfigError, BuildError, import_object, load_board
from .nextpnr import parse_nextpnr_report, timing_message
from .tools import PROGRAMMERS, ToolEnv, progress, run_tool, tool_versions

__all__ = ["DEFAULT_TOP", "REPORT_HOOK", "REPORT_KEYS", "TimingError", "write_report", "build", "make_parser",
           "run", "main"]

#: The top built when none is named: the flow's smoke design (``make bitstream`` names
#: the particle engine's, ``hdl.top:make_top``).
DEFAULT_TOP = "hdl.smoke:SmokeTop"
#: Attribute or method of the top whose dict is merged into report.json.
REPORT_HOOK = "report_fields"
#: The flow's own report.json keys, in order (a report hook may not reuse them).
REPORT_KEYS = ("board", "board_file", "device", "top", "pll", "target_mhz", "sync_mhz",
               "fmax_mhz", "timing_passed", "sync_clock_net", "critical_path", "clocks",
               "utilisation",
               "seed", "bitstream", "tool_versions", "step_seconds", "build_seconds", "provenance")


class TimingError(BuildError):
    """Routing finished but a clock misses its target; ``report`` is what was written."""

    def __init__(self, message, report):
        self.report = report
        super().__init__(message)


def _report_fields(top):
    """The top's report hook, checked: a dict of JSON values under new keys."""
    hook = getattr(top, REPORT_HOOK, None)
    if hook is None:
        return {}
    fields = hook() if callable(hook) else hook
    where = f"{type(top).__qualname__}.{REPORT_HOOK}"
    if not isinstance(fields, dict) or not all(isinstance(k, str) for k in fields):
        raise BuildError(f"{where} must give a dict with str keys, not {fields!r}")
    try:
        json.dumps(fields, allow_nan=False)
    except (TypeError, ValueError) as e:
        raise BuildError(f"{where}: not JSON-serialisable: {e}") from None
    clash = sorted(set(fields) & set(REPORT_KEYS))
    if clash:
        raise BuildError(f"{where} reuses the flow's report keys {clash}")
    return fields


def _write_json(path, data):
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(data, indent=2, sort_keys=False) + "\n")
    tmp.replace(path)


# --- the build -------------------------------------------------------------------------

def build(top_factory, board, build_dir, target_mhz=None, *, seed=None, check_timing=True,
          constraints_dir=None, name="top", top_options=None):
    """Build a bitstream of ``top_factory(board)`` for ``board`` into ``build_dir``.

    Parameters
    ----------
    top_factory : callable or str
        ``top_factory(board) -> Elaboratable`` (clocked by ``sync``), or its
        ``"package.module:name"``.
    board : str or Board
        A board file name in ``constraints/`` (``"ulx3s-85f"``, ``"icebreaker"``), a
        path ending in ``.toml``, or a loaded :class:`Board`.
    build_dir : path
        Gets the build files, ``<tool>.log`` per tool, the bitstream
        (``top.bit`` on ECP5, ``top.bin`` on iCE40) and ``report.json``.
    target_mhz : float, optional
        Overrides the board file's ``[clock] target_mhz``.
    seed : int, optional
        nextpnr placement seed.
    check_timing : bool
        Raise :class:`TimingError` (after writing report.json) when a clock misses
        its target.
    top_options : dict, optional
        Keyword arguments for the factory (``quadpf.bitstream --prior`` gives
        ``{"noise": Noise}``).

    Returns the report (also written to ``<build_dir>/report.json``).  Raises
    :class:`BuildConfigError`, :class:`ToolError`, :class:`TimingError`.
    """
    start = time.monotonic()
    if not isinstance(board, Board):
        board = load_board(board, constraints_dir)
    if target_mhz is not None:
        board = board.with_target(target_mhz)
    if isinstance(top_factory, str):
        top_path, top_factory = top_factory, import_object(top_factory, "top")
    else:
        top_path = (f"{getattr(top_factory, '__module__', '?')}:"
                    f"{getattr(top_factory, '__qualname__', repr(top_factory))}")
    options = dict(top_options or {})
    try:
        inspect.signature(top_factory).bind(board, **options)
    except TypeError as e:
        raise BuildConfigError(f"top {top_path} does not take the options {sorted(options)}: "
                          f"{e}") from None
    build_dir = Path(build_dir)
    build_dir.mkdir(parents=True, exist_ok=True)
    report_path = build_dir / "report.json"
    nextpnr_report = build_dir / "nextpnr-report.json"
    for stale in (report_path, nextpnr_report, build_dir / f"{name}.bit",
                  build_dir / f"{name}.bin"):
        stale.unlink(missing_ok=True)

    platform = board.make_platform()
    family = board.family
    clocking = board.clock_domain()
    progress(f"{board.name}: {platform.device}, sync {clocking.config.describe()}")
    top = top_factory(board, **options)
    extra = _report_fields(top)

    m = Module()
    m.domains.sync = ClockDomain("sync")  # defined here, around its clock and its users
    m.submodules.clocking = clocking
    m.submodules.top = top
    tools = [t for t in platform.required_tools if t not in PROGRAMMERS]
    nextpnr_opts = [*board.nextpnr_opts, "--report", nextpnr_report.name,
                    "--timing-allow-fail"]
    if seed is not None:
        nextpnr_opts += ["--seed", str(int(seed))]
    steps = {}
    with ToolEnv(tools):
        t0 = time.monotonic()
        progress(f"elaborating {top_path}")
        plan = platform.prepare(m, name, synth_opts=list(board.synth_opts),
                                nextpnr_opts=nextpnr_opts)
        plan.extract(build_dir)
        steps["elaborate"] = round(time.monotonic() - t0, 2)
        commands = json.loads((build_dir / f"{plan.script}.json").read_text())["commands"]
        for argv in commands:
            steps[argv[0]] = round(run_tool(argv, build_dir, build_dir / f"{argv[0]}.log"), 2)
        versions = tool_versions(tools)

    try:
        pnr = json.loads(nextpnr_report.read_text())
    except (OSError, ValueError) as e:
        raise BuildError(f"{nextpnr_report}: cannot read the nextpnr report: {e}") from None
    netlist = None
    if family == "ice40":  # LUTs and flip-flops are counted in the synthesised netlist
        netlist = json.loads((build_dir / f"{name}.json").read_text())
    parsed = parse_nextpnr_report(pnr, family, board.sync_hz, netlist)

    device = (f"{platform.device}-{platform.speed}{platform.package}" if family == "ecp5"
              else f"{platform.device}-{platform.package}")
    report = {
        "board": board.name,
        "board_file": str(board.file),
        "device": device,
        "top": top_path,
        "pll": board.pll_config.describe(),
        "target_mhz": board.target_mhz,
        "sync_mhz": board.sync_hz / 1e6,
        **{k: parsed[k] for k in ("fmax_mhz", "timing_passed", "sync_clock_net",
                                  "critical_path", "clocks", "utilisation")},
        "seed": seed,
        "bitstream": str(build_dir / (f"{name}.bit" if family == "ecp5" else f"{name}.bin")),
        "tool_versions": versions,
        "step_seconds": steps,
        "build_seconds": round(time.monotonic() - start, 2),
        "provenance": provenance(),
        **extra,
    }
    return write_report(build_dir, report, check_timing=check_timing)


def write_report(build_dir, report, *, check_timing=True):
    """Write ``<build_dir>/report.json``; then, if ``check_timing`` and timing failed,
    raise :class:`TimingError` naming the achieved and the target frequency."""
    path = Path(build_dir) / "report.json"
    _write_json(path, report)
    progress(f"{report['board']}: Fmax {report['fmax_mhz']:.2f} MHz for "
              f"{report['sync_mhz']:.2f} MHz, timing "
              f"{'passed' if report['timing_passed'] else 'FAILED'}, "
              f"{report['build_seconds']:.0f} s; report {path}")
    if check_timing and not report["timing_passed"]:
        raise TimingError(
            timing_message(report["board"], report["clocks"], report["sync_clock_net"])
            + f"; report {path}; the bitstream {report['bitstream']} is not safe to use",
            report)
    return report


def make_parser(prog="python -m hdl.build"):
    """The build's command line (``python -m hdl.build``; the application adds
    ``--prior`` to it in ``quadpf.bitstream``)."""
    parser = argparse.ArgumentParser(prog=prog, description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--board", default="ulx3s-85f",
                        help="board file in constraints/ (or a .toml path); default "
                             "%(default)s")
    parser.add_argument("--out", type=Path, default=None,
                        help="build directory; default build/<board>")
    parser.add_argument("--top", default=DEFAULT_TOP,
                        help="top-level factory 'package.module:name', called with the "
                             "board; default %(default)s")
    parser.add_argument("--target-mhz", type=float, default=None,
                        help="override the board file's clock target")
    parser.add_argument("--seed", type=int, default=None, help="nextpnr placement seed")
    return parser


def run(args, top_options=None, prog="hdl.build"):
    """Build from parsed ``args``: exit 0 on success, 1 when timing fails, 2 on any
    other failure (bad board file, tool failure), with the reason on stderr."""
    out = args.out if args.out is not None else Path("build") / Path(args.board).stem
    try:
        build(args.top, args.board, out, args.target_mhz, seed=args.seed,
              top_options=top_options)
    except TimingError as e:
        print(f"{prog}: error: {e}", file=sys.stderr)
        return 1
    except BuildError as e:  # anything else is a bug, with its traceback
        print(f"{prog}: error: {e}", file=sys.stderr)
        return 2
    return 0


def main(argv=None):
    """``python -m hdl.build``: see :func:`run` for the exit codes."""
    return run(make_parser().parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
