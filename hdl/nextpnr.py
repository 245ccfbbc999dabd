"""nextpnr's ``--report`` JSON read into the flow's report: each clock's achieved and
target frequency, the critical path of the ``sync`` clock, the utilisation per FPGA
family's primitives."""
import math

from .board import BuildError

__all__ = ["parse_nextpnr_report", "timing_message"]

# Utilisation entries per FPGA family: (primitive, nextpnr cell type counted).  On the
# iCE40 a logic cell (ICESTORM_LC) holds one LUT4 and one flip-flop, so LUTs and
# flip-flops are counted in the synthesised netlist (type None here) and share the
# logic cells' capacity.
_CELLS = {
    "ecp5": {"lut4": ("TRELLIS_COMB", "TRELLIS_COMB"), "ff": ("TRELLIS_FF", "TRELLIS_FF"),
             "dsp": ("MULT18X18D", "MULT18X18D"), "bram": ("DP16KD", "DP16KD"),
             "io": ("TRELLIS_IO", "TRELLIS_IO"), "pll": ("EHXPLLL", "EHXPLLL")},
    "ice40": {"lut4": ("SB_LUT4", None), "ff": ("SB_DFF*", None),
              "logic_cells": ("ICESTORM_LC", "ICESTORM_LC"),
              "dsp": ("SB_MAC16", "ICESTORM_DSP"), "bram": ("SB_RAM40_4K", "ICESTORM_RAM"),
              "spram": ("SB_SPRAM256KA", "ICESTORM_SPRAM"), "io": ("SB_IO", "SB_IO"),
              "pll": ("SB_PLL40_*", "ICESTORM_PLL")},
}
_ICE40_LC = "ICESTORM_LC"


def _count_netlist_cells(netlist, pattern):
    """Cells of the yosys JSON netlist whose type matches ``pattern`` (``*`` at the end
    matches any suffix)."""
    prefix = pattern[:-1] if pattern.endswith("*") else None
    count = 0
    for module in netlist.get("modules", {}).values():
        for cell in module.get("cells", {}).values():
            kind = cell.get("type", "")
            count += kind.startswith(prefix) if prefix is not None else kind == pattern
    return count


def parse_nextpnr_report(report, family, sync_hz=None, netlist=None):
    """Clocks, timing and utilisation from a nextpnr ``--report`` JSON (a dict).

    Returns ``fmax_mhz``, ``timing_passed``, ``sync_clock_net``, ``critical_path``,
    ``clocks`` and ``utilisation``.  ``clocks`` maps each constrained clock net to its
    achieved and target MHz; the ``sync`` clock is the one constrained to ``sync_hz``
    (the slowest clock when that cannot be told), and ``fmax_mhz`` is its achieved
    post-route frequency; timing passes when every clock meets its target.
    ``critical_path`` is the worst ``sync`` path: end cells, total, logic and routing
    ns (None when the report lists none).  ``utilisation`` has ``lut4``, ``ff``,
    ``dsp``, ``bram``, ``io``, ``pll`` (iCE40: also ``logic_cells``, ``spram``), each
    with the primitive ``cell``, ``used`` and ``available``; on the iCE40 LUTs and
    flip-flops are counted in the synthesised ``netlist`` (yosys JSON; None without
    it) against the logic cells' capacity.  Raises :class:`BuildError` on a malformed
    report.
    """
    if family not in _CELLS:
        raise ValueError(f"unknown family {family!r}")
    try:
        fmax = report["fmax"]
        util = report["utilization"]
        clocks = {net: {"achieved_mhz": float(v["achieved"]),
                        "target_mhz": float(v["constraint"])} for net, v in fmax.items()}
        util = {cell: (int(v["used"]), int(v["available"])) for cell, v in util.items()}
    except (KeyError, TypeError, ValueError) as e:
        raise BuildError(f"malformed nextpnr report: {type(e).__name__}: {e}") from None
    if not clocks:
        raise BuildError("the nextpnr report has no clock: the design is not clocked, or "
                         "its clock constraint did not reach nextpnr")

    sync = None
    if sync_hz is not None:
        near = [net for net, c in clocks.items()
                if math.isclose(c["target_mhz"], sync_hz / 1e6, rel_tol=1e-3)]
        if len(near) == 1:
            sync = near[0]
    if sync is None:
        sync = min(clocks, key=lambda net: clocks[net]["achieved_mhz"])

    utilisation = {}
    for entry, (primitive, cell) in _CELLS[family].items():
        if cell is None:
            used = _count_netlist_cells(netlist, primitive) if netlist is not None else None
            available = util.get(_ICE40_LC, (0, 0))[1]
        else:
            used, available = util.get(cell, (0, 0))
        utilisation[entry] = {"cell": primitive, "used": used, "available": available}

    return {
        "fmax_mhz": clocks[sync]["achieved_mhz"],
        "sync_clock_net": sync,
        "critical_path": _critical_path(report.get("critical_paths") or [], sync),
        "timing_passed": all(c["achieved_mhz"] >= c["target_mhz"] for c in clocks.values()),
        "clocks": clocks,
        "utilisation": utilisation,
    }


def _critical_path(paths, net):
    """The worst ``net`` to ``net`` path: end cells and delays, or None."""
    for entry in paths:
        if (isinstance(entry, dict) and entry.get("from", "").endswith(f" {net}")
                and entry.get("to", "").endswith(f" {net}") and entry.get("path")):
            steps = entry["path"]
            delay = {kind: sum(float(s.get("delay", 0)) for s in steps if s.get("type") == kind)
                     for kind in ("logic", "routing")}
            return {"from_cell": steps[0].get("from", {}).get("cell"),
                    "to_cell": steps[-1].get("to", {}).get("cell"),
                    "delay_ns": round(sum(float(s.get("delay", 0)) for s in steps), 3),
                    "logic_ns": round(delay["logic"], 3),
                    "routing_ns": round(delay["routing"], 3)}
    return None


def timing_message(board_name, clocks, sync_net=None):
    """The timing failure: each clock that misses its target, achieved and target MHz."""
    failing = [f"{'sync clock' if net == sync_net else 'clock'} {net} reached "
               f"{c['achieved_mhz']:.2f} MHz, target {c['target_mhz']:.2f} MHz"
               for net, c in clocks.items() if c["achieved_mhz"] < c["target_mhz"]]
    return (f"timing failed on {board_name}: " + "; ".join(failing)
            + " (lower --target-mhz or shorten the critical path)")
