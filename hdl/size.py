"""A lane's size on the ECP5 without place and route: yosys ``synth_ecp5`` of the board's
datapath alone (``Lanes(build_lane(general), lanes, digits=1, deep=True, chain=..., ii=...)``), its cells
counted.  A few minutes where a bitstream takes most of an hour: the check to run
before a build when the formats or the lane change.

``python -m hdl.size [--general | --lane NAME] [--lanes N] [--chain C] [--ii K] [--out DIR]`` prints the
figures and writes ``DIR/lane_size.json`` (default ``build/lane_size``, ``build/lane_size-NAME``).
``--lane`` names a graph of ``GRAPHS``: ``closed``, ``general`` (the two lanes), ``halley``
(one pass of the general quadrics' iterating root finder, ``golden.fixed.halley``; a unit,
not a lane: its loop and reorder buffer are not in it) or ``sign-step`` (one step of the
sign bisection, ``golden.fixed.sign_bisection``: design B's, for its size).
"""
import argparse
import json
import sys
from pathlib import Path

from amaranth.back import rtlil

from golden.fixed import halley, sign_bisection
from golden.fixed.lane import build_lane
from golden.provenance import provenance

from .board import BuildError
from .lane import Lanes
from .tools import run_tool, tool_versions

__all__ = ["GRAPHS", "lane_size", "main"]

GRAPHS = {"closed": lambda: build_lane(general=False), "general": lambda: build_lane(general=True),
          "halley": halley.build_pass, "sign-step": sign_bisection.build_step}

CELLS = {"lut4": "LUT4", "ccu2c": "CCU2C", "dsp": "MULT18X18D", "dpram": "TRELLIS_DPR16X4",
         "bram": "DP16KD"}


def lane_size(lane="closed", lanes=1, build_dir=None, chain=0, ii=1):
    """Synthesise the board's lane(s) and return their cell counts: LUT4, CCU2C (two
    LUT4 each in nextpnr's count, ``lut4_equivalent``), MULT18X18D, distributed-RAM
    and block-RAM cells, flip-flops; also written to ``build_dir/lane_size.json``.
    ``chain``, ``ii``: ``hdl.lane.Lanes``' operation chaining and initiation interval
    (0 and 1: the board's today). ``lane``: a name of ``GRAPHS``."""
    if lane not in GRAPHS:
        raise ValueError(f"lane must be one of {', '.join(GRAPHS)}, not {lane!r}")
    build_dir = Path(build_dir or ("build/lane_size" + ("" if lane == "closed" else f"-{lane}")))
    build_dir.mkdir(parents=True, exist_ok=True)
    graph = GRAPHS[lane]()
    dp = Lanes(graph, lanes, digits=1, deep=True, chain=chain, ii=ii)
    (build_dir / "lane.il").write_text(rtlil.convert(dp, name="lane"))
    script = "read_rtlil lane.il; synth_ecp5 -top lane; tee -q -o stat.json stat -json"
    seconds = run_tool(["yosys", "-q", "-p", script], build_dir, build_dir / "yosys.log")
    stat = json.loads((build_dir / "stat.json").read_text())
    top = stat.get("design") or stat.get("modules", {}).get("\\lane")
    if not top or "num_cells_by_type" not in top:
        raise BuildError(f"{build_dir / 'stat.json'}: no cell counts of the top 'lane'")
    cells = top["num_cells_by_type"]
    out = {name: int(cells.get(cell, 0)) for name, cell in CELLS.items()}
    out["ff"] = sum(int(v) for k, v in cells.items() if k.startswith("TRELLIS_FF"))
    out["lut4_equivalent"] = out["lut4"] + 2 * out["ccu2c"]
    out.update(lane=lane, general=lane == "general", lanes=lanes, chain=chain, ii=ii, nodes=len(graph.nodes),
               latency_cycles=dp.latency, yosys_seconds=round(seconds, 1),
               tool_versions=tool_versions(["yosys"]), provenance=provenance())
    (build_dir / "lane_size.json").write_text(json.dumps(out, indent=1) + "\n")
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python -m hdl.size", description=__doc__.split("\n\n")[0])
    ap.add_argument("--general", action="store_true", help="the bisection lane (all nine kinds): --lane general")
    ap.add_argument("--lane", choices=sorted(GRAPHS), help="the graph (default closed, or general with --general)")
    ap.add_argument("--lanes", type=int, default=1, help="lanes side by side (default 1)")
    ap.add_argument("--chain", type=int, default=0,
                    help="additions, casts and muxes in series between registers (default 0: one each)")
    ap.add_argument("--ii", type=int, default=1,
                    help="initiation interval: a particle every II cycles, II products a multiplier (default 1)")
    ap.add_argument("--out", type=Path, help="build directory (default build/lane_size[-LANE])")
    args = ap.parse_args(argv)
    try:
        if args.general and args.lane not in (None, "general"):
            raise ValueError(f"--general and --lane {args.lane} contradict each other")
        r = lane_size(args.lane or ("general" if args.general else "closed"), args.lanes, args.out, args.chain, args.ii)
    except (BuildError, ValueError) as e:  # a missing tool, a yosys failure, bad --lanes
        print(f"{ap.prog}: error: {e}", file=sys.stderr)
        return 2
    print(f"{r['lane']} x{r['lanes']} (chain {r['chain']}, ii {r['ii']}): "
          f"{r['lut4_equivalent']:,} LUT4 in all ({r['lut4']:,} LUT4 + {r['ccu2c']:,} CCU2C), "
          f"{r['dsp']} MULT18X18D, {r['ff']:,} FF, {r['dpram']} TRELLIS_DPR16X4, "
          f"{r['bram']} DP16KD; {r['nodes']} nodes, latency {r['latency_cycles']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
