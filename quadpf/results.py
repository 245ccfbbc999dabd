"""``make results`` (``python -m quadpf.results``): ``docs/results.md`` rendered from the
JSON files the other targets write (``make sim``, ``accept``, ``scenes``, ``latency``, ``bench``,
``lane-size``, ``bitstream``), each table with the command that measured it, the
commit and the machine (``golden.provenance``). A target not run yet is named with the
command that fills its table; nothing is typed in by hand.
"""
import argparse
import json
import shutil
import sys
from pathlib import Path

from .budget import meets
from .io import atomic_write

__all__ = ["render", "main"]


def _load(path):
    try:
        return json.loads(Path(path).read_text())
    except FileNotFoundError:
        return None
    except (OSError, ValueError) as e:
        raise SystemExit(f"quadpf.results: error: {path}: {e}") from None


def _table(header, rows):
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    out += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(out)


def _measured(doc, fallback):
    """The line saying how, where and when a table was measured."""
    p = (doc or {}).get("provenance")
    if not p:
        return f"Measured by `{fallback}` (its JSON records no provenance: an older run)."
    m = p.get("machine", {})
    commit = p.get("commit") or "an unknown commit"
    dirty = " with uncommitted changes" if p.get("dirty") else ""
    return (f"Measured by `{p.get('command', fallback)}` at commit {commit}{dirty}, {p.get('date', '')}, "
            f"on {m.get('cpu', '?')}, {m.get('cores', '?')} cores, {m.get('memory_gib', '?')} GiB, "
            f"Python {m.get('python', '?')}.")


def _pct(x):
    return "-" if x is None else f"{100 * x:.2f}%"


def _mm(x):
    return "-" if x is None else f"{1e3 * x:.2f}"


def _sim(build):
    s = _load(build / "sim" / "sim.json")
    head = "## The demonstration through the simulated datapath (`make sim`)\n"
    if s is None:
        return head + "\nNot measured yet: run `make sim`.\n"
    acc, sec = s["map_accuracy"], s["wall_s"]
    rows = [("steps, particles, simulator", f"{s['steps']:,}, {s['particles']:,}, {s['simulator']}"),
            ("rtl result identical to fixed", s["rtl_identical_to_fixed"]),
            ("MAP agreement rtl/fixed, fixed/float",
             f"{_pct(s['map_agreement_rtl_fixed'])}, {_pct(s['map_agreement_fixed_float'])}"),
            ("MAP = label (float / fixed / rtl)", f"{_pct(acc['float'])} / {_pct(acc['fixed'])} / {_pct(acc['rtl'])}"),
            ("parameters fixed against float (largest)",
             f"{s['param_difference_fixed_float_mm']:.3f} mm, {s['param_difference_fixed_float_mrad']:.3f} mrad"),
            ("datapath latency, initiation interval", f"{s['latency_cycles']} cycles, {s['initiation_interval']}"),
            ("simulated cycles, per particle", f"{s['cycles']:,}, {s['cycles_per_particle']:.3f}"),
            ("simulator speed", f"{s['cycles_per_second']:,.0f} cycles/s ({s['cycles_per_second_of_run']:,.0f} "
                                f"over the rtl run)"),
            ("wall time", f"build {sec['rtl_build']:.0f} s, float {sec['float']:.0f} s, fixed {sec['fixed']:.0f} s, "
                          f"rtl {sec['rtl']:.0f} s; {sec['total']:.0f} s in all ({s['jobs']} processes)")]
    return (head + "\n" + _measured(s, "make sim") + "\n\n" + _table(("figure", "value"), rows) + "\n\n"
            "![P(O) over the demonstration, rtl backend](images/fig7_rtl.png)\n")


def _accept(build):
    a = _load(build / "accept.json")
    head = "## Acceptance on the built-in demonstration (`make accept`)\n"
    if a is None:
        return head + "\nNot measured yet: run `make accept`.\n"
    rows = []
    for r in a["runs"]:
        rms = ", ".join(f"{n} {_mm(o['contact_rms'])}" for n, o in r["objects"].items())
        rows.append((r["seed"], _pct(r["map_accuracy"]), _pct(r.get("revisit_same_object")),
                     f"{1e3 * r['probe_length_error']:+.2f}", rms, f"{r['worst_sigma']:.2f}",
                     f"{r['seconds']:.0f}", "pass" if r["pass"] else "FAIL: " + ", ".join(
                         k for k, v in r["ok"].items() if not v)))
    return (head + "\n" + _measured(a, "make accept") + f" {a['particles']:,} particles.\n\n"
            + _table(("seed", "MAP = label", "second table visit", "probe length error (mm)",
                      "contact RMS (mm)", "worst error (std)", "s", "criteria"), rows) + "\n")


def _scenes(build):
    head = "## The scene family (`make scenes`)\n"
    files = sorted(build.glob("scenes*.json"))
    if not files:
        return head + "\nNot measured yet: run `make scenes`.\n"
    parts = [head]
    for f in files:
        d = _load(f)
        groups = {}
        for r in d["runs"]:
            groups.setdefault((r["setting"], r["particles"]), []).append(r)
        rows = []
        for (setting, n), rs in groups.items():
            seeds = [x for r in rs for x in r["seeds"]]
            rms = [v for x in seeds for v in x["contact_rms"].values()]
            agree = [r["seed_agreement"] for r in rs if r.get("seed_agreement") is not None]
            fixed = [r["fixed"] for r in rs if r.get("fixed")]
            rows.append((setting, f"{n:,}", f"{sum(all(r['ok'].values()) for r in rs)}/{len(rs)}",
                         _pct(min(x["map_accuracy"] for x in seeds)),
                         _pct(max(x["confidently_wrong"] for x in seeds)),
                         f"{max(x['log_loss'] for x in seeds):.3f}",
                         f"{1e3 * max(abs(x['probe_length_error']) for x in seeds):.2f}",
                         f"{1e3 * max(rms):.2f}" if rms else "-",
                         f"{max(x['worst_sigma'] for x in seeds):.2f}",
                         f"{max(agree):.2f}" if agree else "-",
                         _pct(min(x["map_agreement_where_sure"] for x in fixed)) if fixed else "-",
                         f"{sum(x['flagged'] for x in fixed):,}" if fixed else "-"))
        detail = []
        for r in d["runs"]:
            s, fx = r["seeds"], r.get("fixed")
            detail.append((r["scene"], r["setting"], f"{r['particles']:,}",
                           " / ".join(_pct(x["map_accuracy"]) for x in s),
                           " / ".join(_pct(x["confidently_wrong"]) for x in s),
                           " / ".join(f"{1e3 * x['probe_length_error']:+.2f}" for x in s),
                           " / ".join(f"{1e3 * max(x['contact_rms'].values(), default=0):.2f}" for x in s),
                           " / ".join(f"{x['worst_sigma']:.2f}" for x in s),
                           "-" if r.get("seed_agreement") is None else f"{r['seed_agreement']:.2f}",
                           f"{_pct(fx['map_agreement_where_sure'])} ({fx['flagged']:,})" if fx else "-",
                           ", ".join(sorted({n for x in s for n in x["unreliable"]})) or "-",
                           "pass" if all(r["ok"].values()) else
                           "FAIL: " + ", ".join(k for k, v in r["ok"].items() if not v)))
        parts.append(f"\n### `{f.name}`\n\n" + _measured(d, "make scenes") + "\n\n"
                     + _table(("setting", "particles", "scenes passed", "least MAP = label",
                               "most confidently wrong", "worst mean log loss", "worst probe length error (mm)",
                               "worst contact RMS (mm)", "worst error (std)", "seeds apart at worst (std)",
                               "least fixed/float MAP agreement where float is sure", "evaluations flagged (fixed)"),
                              rows)
                     + "\n\n<details><summary>Every scene (per seed: a / b)</summary>\n\n"
                     + _table(("scene", "setting", "particles", "MAP = label", "confidently wrong",
                               "probe length error (mm)", "worst contact RMS (mm)", "worst error (std)",
                               "seeds apart (std)", "fixed/float agreement (flagged)", "flagged unreliable",
                               "criteria"), detail) + "\n\n</details>\n")
    return "".join(parts)


def _bench(build):
    head = "## Throughput (`make bench`)\n"
    b, d = _load(build / "bench.json"), _load(build / "bench_datapath.json")
    if b is None and d is None:
        return head + "\nNot measured yet: run `make bench`.\n"
    parts = [head]
    if b is not None:
        st = b["float_filter_step"]
        rows = [(f"float likelihood, {k}", f"{v / 1e6:.2f} M evaluations/s")
                for k, v in b["float_likelihood_evals_per_s"].items()]
        rows += [(f"filter step at {st['particles']:,} particles, mean / median / p95",
                  f"{st['ms_mean']:.1f} / {st['ms_median']:.1f} / {st['ms_p95']:.1f} ms"),
                 ("steps without resampling, mean", f"{st['ms_mean_without_resampling']:.1f} ms"),
                 (f"steps with a resample-move ({st['resampling_steps']}), mean",
                  "-" if st["ms_mean_with_resample_move"] is None else f"{st['ms_mean_with_resample_move']:.0f} ms"),
                 ("batch refinement after the run", f"{st['refine_s']:.2f} s")]
        parts.append("\n" + _measured(b, "make bench") + " The likelihood's kernels on every core.\n\n"
                     + _table(("figure", "value"), rows) + "\n")
    if d is not None:
        rows = [(f"fixed model, {k}", f"{v / 1e6:.3f} M evaluations/s")
                for k, v in d["fixed_model_evals_per_s"].items()]
        rows += [(f"rtl, {k}", f"latency {v['latency_cycles']} cycles, {v['lanes']} lane(s): "
                               f"{v['simulated_cycles_per_s']:,.0f} cycles/s, "
                               f"{v['simulated_evaluations_per_s']:,.0f} evaluations/s")
                 for k, v in d["rtl"].items()]
        parts.append("\n" + _measured(d, "make bench") + "\n\n" + _table(("figure", "value"), rows) + "\n")
    return "".join(parts)


# What each of hdl.size's graphs is, for the table (files before the ``lane`` field: by ``general``).
LANE_NAMES = {"closed": "closed-form", "general": "general", "halley": "Halley pass (design D)",
              "sign-step": "sign-bisection step (design B)"}


def _lane_sizes(build):
    head = "## Lane sizes on the ECP5 before place and route (`make lane-size`)\n"
    docs = [(p.parent.name, _load(p)) for p in sorted(build.glob("lane_size*/lane_size.json"))]
    if not docs:
        return head + "\nNot measured yet: run `make lane-size` (and `make lane-size LANE=general CHAIN=2 II=4`).\n"
    rows = [(name, LANE_NAMES.get(s.get("lane"), "general" if s["general"] else "closed-form"), s["lanes"],
             s["chain"], s["ii"], s["dsp"],
             f"{s['lut4_equivalent']:,}", f"{s['ff']:,}", s["bram"], s["dpram"], s["latency_cycles"], s["nodes"],
             (s.get("provenance") or {}).get("commit", "-"))
            for name, s in docs]
    return (head + "\nyosys `synth_ecp5` of the datapath alone (`python -m hdl.size`); LUT4 in all counts a "
            "CCU2C as two. The ECP5-85F has 156 MULT18X18D, 83,640 LUT4 and flip-flops, 208 DP16KD.\n\n"
            + _table(("build", "lane", "lanes", "chain", "ii", "MULT18X18D", "LUT4 in all", "flip-flops",
                      "DP16KD", "DPR16X4", "latency", "nodes", "commit"), rows) + "\n")


def _bitstreams(build):
    head = "## Bitstreams (`make bitstream`)\n"
    docs = [(p.parent.name, _load(p)) for p in sorted(build.glob("*/report.json"))]
    docs = [(n, r) for n, r in docs if r and "fmax_mhz" in r]
    if not docs:
        return head + "\nNot measured yet: run `make bitstream` (most of an hour).\n"
    parts = [head]
    for name, r in docs:
        u = r["utilisation"]
        cp = r.get("critical_path") or {}
        margin = 100 * (r["fmax_mhz"] / r["sync_mhz"] - 1)
        timing = "passed" if r["timing_passed"] else "FAILED"
        rows = [("device, top", f"{r['device']}, `{r['top']}`"),
                ("sync clock: achieved / target",
                 f"{r['fmax_mhz']:.2f} / {r['sync_mhz']:.2f} MHz ({margin:+.1f}%), timing {timing}"),
                ("placement seed", r.get("seed")),
                ("critical path", f"{cp.get('from_cell')} to {cp.get('to_cell')}, {cp.get('delay_ns')} ns "
                                  f"({cp.get('routing_ns')} routing)" if cp else "-")]
        rows += [(k, f"{v['used']:,} of {v['available']:,} {v['cell']}") for k, v in u.items() if v["used"] is not None]
        for key in ("lanes", "particle_capacity", "initiation_interval", "likelihood_evaluations_per_second",
                    "general_evaluations_per_second", "datapath_particles_at_100hz", "link_particles_at_100hz",
                    "link_particles_at_100hz_stored", "uart_baud"):
            if key in r:
                v = r[key]
                rows.append((key, f"{v:,.0f}" if isinstance(v, float) else v))
        rows.append(("build time", f"{r['build_seconds'] / 60:.0f} min"))
        parts.append(f"\n### `{name}`\n\n" + _measured(r, "make bitstream") + "\n\n"
                     + _table(("figure", "value"), rows) + "\n")
    return "".join(parts)


def _latency(build):
    doc = _load(build / "latency.json")
    head = "## Live use at 100 Hz (`make latency`)\n"
    if doc is None:
        return head + "\nNot measured yet: run `make latency`.\n"
    parts = [head, _measured(doc, "make latency") + f" `quadpf replay` at {doc['rate']:g} times the recorded "
             f"rate into `quadpf stream`; the budget: 99th percentile within {doc['p99_ms']:g} ms, none over "
             f"{doc['max_ms']:g} ms, none late.\n"]
    for backend, r in doc["backends"].items():
        rows = [(f"{x['particles']:,}", f"{x['latency_median_ms']:.2f}", f"{x['latency_p99_ms']:.2f}",
                 f"{x['latency_max_ms']:.2f}", f"{x['work_median_ms']:.2f}", f"{x['work_p99_ms']:.2f}",
                 f"{x['lag_max_ms']:.1f}", x["late"], "within" if x["meets"] else "over") for x in r["ladder"]]
        parts.append(f"**{backend}**: the largest particle count within the budget is "
                     f"**{r['largest'] if r['largest'] is not None else 'none of the ladder'}**.\n\n"
                     + _table(("particles", "latency median (ms)", "p99", "max", "work median (ms)", "work p99",
                               "lag max (ms)", "late steps", "budget"), rows) + "\n")
        for t in r.get("tried", []):
            if not t["meets"]:
                over = [j["scene"] for j in t["judged"] if not meets(j["stream"], doc["p99_ms"], doc["max_ms"])]
                over += [] if meets(t["tcp"], doc["p99_ms"], doc["max_ms"]) else ["the demonstration through TCP"]
                parts.append(f"At {t['particles']:,} particles over the budget on: {', '.join(over)}.\n")
        if r.get("judged"):
            rows = [(j["scene"], _pct(j["map_accuracy"]), f"{1e3 * j['probe_length_error']:+.2f}",
                     f"{j['worst_sigma']:.2f}", _pct(j["confidently_wrong"]),
                     f"{j['stream']['latency_p99_ms']:.2f} / {j['stream']['latency_max_ms']:.2f}",
                     "pass" if j["pass"] else "FAIL: " + ", ".join(k for k, v in j["ok"].items() if not v))
                    for j in r["judged"]]
            parts.append(f"At {r['largest']:,} particles, streamed and judged by `make accept`'s criteria:\n\n"
                         + _table(("scene", "MAP = label", "probe length error (mm)", "worst error (std)",
                                   "confidently wrong", "latency p99 / max (ms)", "criteria"), rows) + "\n")
        if r.get("tcp"):
            t = r["tcp"]
            parts.append(f"Through `tcp://127.0.0.1`: latency median {t['latency_median_ms']:.2f} ms, 99th "
                         f"percentile {t['latency_p99_ms']:.2f} ms, max {t['latency_max_ms']:.2f} ms, "
                         f"{t['late']} late of {t['steps']:,} steps.\n")
    return "\n".join(parts)


SECTIONS = (_sim, _accept, _scenes, _latency, _bench, _lane_sizes, _bitstreams)


def render(build):
    """docs/results.md's text from the JSON files under ``build``."""
    build = Path(build)
    body = "\n".join(section(build) for section in SECTIONS)
    return ("# Measured results\n\n"
            "Generated by `make results` from the JSON files the targets write under `build/`; do not edit "
            "by hand. Each table says the command, the commit and the machine that measured it. The "
            "figures' meaning is in [interfaces.md](interfaces.md) and the design notes.\n\n" + body)


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python -m quadpf.results", description=__doc__.split("\n\n")[0])
    ap.add_argument("--build", type=Path, default=Path("build"), help="where the targets wrote their JSON")
    ap.add_argument("--out", type=Path, default=Path("docs/results.md"))
    args = ap.parse_args(argv)
    text = render(args.build)
    fig = args.build / "sim" / "fig7_rtl.png"
    if fig.exists():
        (args.out.parent / "images").mkdir(parents=True, exist_ok=True)
        shutil.copyfile(fig, args.out.parent / "images" / "fig7_rtl.png")
    atomic_write(args.out, text)
    print(f"wrote {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
