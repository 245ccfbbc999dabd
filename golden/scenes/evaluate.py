"""``make scenes``: the filter on the seeded family of scenes (golden/scenes/family.py),
judged by issue 10's criteria.

Per scene: the demonstration, the float filter with the batch refinement, and
score.score's figures, plus the refinement's honesty (every refined parameter within 3
of its std of the truth), the online estimate against the refined one, and two filter
seeds' agreement. Prints a line a scene and a summary, writes JSON, exits non-zero when
a criterion fails.
"""
import argparse
import json
import os
import sys
import time

from golden.model.estimate import Estimate
from golden.model.filter import FilterConfig, run
from golden.provenance import provenance
from golden.scenes.family import family, family_demos
from golden.scenes.score import score

# The criteria per setting: (MAP accuracy, probe length error in m or None, contact RMS
# in m or None, the truth within this many refined std).
CRITERIA = {"sensor": (0.97, 0.5e-3, 0.5e-3, 3.0), "paper": (0.97, None, None, 3.0),
            "mixed": (0.97, None, None, None)}
LOW_COUNT = (0.95, 1e-3)  # at 4,096 particles, sensor sigmas: MAP and probe length
QUARTER = 0.25  # the online check covers the parameters whose Laplace std is below this share of the width


def _widths(prior):
    return {o.name: {p: hi - lo for p, (lo, hi) in o.ranges.items()} for o in prior.objects}


def online_check(result, prior):
    """Worst |online - refined| / online std, and the range of online std / Laplace std,
    over the parameters whose Laplace std is under a quarter of their prior width."""
    widths = _widths(prior)
    z, ratios = 0.0, []
    entries = [(o.params, o.std, o.online, widths[o.name]) for o in result.objects]
    pl = result.probe_length
    entries.append(({"c": pl.mean}, {"c": pl.std},
                    Estimate({"c": pl.online.mean}, {"c": pl.online.std}) if pl.online is not None else None,
                    {"c": prior.probe_length[1] - prior.probe_length[0]}))
    for params, std, online, width in entries:
        if online is None:
            continue
        for p, v in params.items():
            w = width.get(p, 0.0)
            if not w or std[p] >= QUARTER * w or std[p] <= 0:
                continue
            s_on = max(online.std[p], 1e-12)
            z = max(z, abs(online.params[p] - v) / s_on)
            ratios.append(s_on / std[p])
    return z, (min(ratios) if ratios else None, max(ratios) if ratios else None)


def seed_agreement(a, b):
    """Largest |a - b| / (the larger reported std) over the parameters both results hold."""
    worst = abs(a.probe_length.mean - b.probe_length.mean) / max(a.probe_length.std, b.probe_length.std, 1e-12)
    for oa in a.objects:
        ob = b.object(oa.name)
        if ob is None:
            return float("inf")
        for p, v in oa.params.items():
            s = max(oa.std[p], ob.std[p], 1e-12)
            if oa.std[p] > 0 or ob.std[p] > 0:
                worst = max(worst, abs(v - ob.params[p]) / s)
    return worst


def evaluate(setting, particles, seeds=(0, 1), limit=None, progress=True):
    rows = []
    demos = list(zip([name for name, _ in family(setting)], family_demos(setting)))[:limit]
    map_min, c_max, rms_max, z_max = CRITERIA[setting]
    if particles < 10000 and setting == "sensor":
        map_min, c_max = LOW_COUNT
    for i, (name, demo) in enumerate(demos):
        t0 = time.perf_counter()
        results = [run(demo.prior, demo, FilterConfig(particles=particles), s) for s in seeds]
        m = score(demo, results[0])
        res = results[0]
        z_on, ratio = online_check(res, demo.prior)
        row = {"scene": name, "setting": setting, "particles": particles, "seconds": time.perf_counter() - t0,
               "map_accuracy": m["map_accuracy"], "missing": m["missing_objects"],
               "probe_length_error": m["probe_length_error"], "worst_sigma": m["worst_sigma"],
               "contact_rms": {n: o["contact_rms"] for n, o in m["objects"].items()},
               "online_z": z_on, "online_std_ratio": ratio,
               "seed_agreement": seed_agreement(results[0], results[1]) if len(results) > 1 else None,
               "stats": res.stats}
        ok = {"map": m["map_accuracy"] >= map_min and not m["missing_objects"]}
        if c_max is not None:
            ok["probe_length"] = abs(m["probe_length_error"]) <= c_max
        if rms_max is not None:
            ok["contact_rms"] = all(v <= rms_max for v in row["contact_rms"].values())
        if z_max is not None:
            ok["truth_within_3std"] = m["worst_sigma"] <= z_max
        row["ok"] = ok
        rows.append(row)
        if progress:
            rms = max(row["contact_rms"].values(), default=0.0)
            agree = row["seed_agreement"]
            print(f"{setting} {particles} {name}: MAP {m['map_accuracy']:.3f}, c err "
                  f"{1e3 * m['probe_length_error']:+.2f} mm, worst rms {1e3 * rms:.2f} mm, worst "
                  f"{m['worst_sigma']:.1f} std, online z {z_on:.1f}, std ratio "
                  f"{ratio[0] if ratio[0] is None else round(ratio[0], 2)}-"
                  f"{ratio[1] if ratio[1] is None else round(ratio[1], 2)}, seeds "
                  f"{'-' if agree is None else f'{agree:.2f}'} std, {row['seconds']:.0f} s: "
                  + ("PASS" if all(ok.values()) else "FAIL " + ", ".join(k for k, v in ok.items() if not v)),
                  file=sys.stderr, flush=True)
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--setting", choices=sorted(CRITERIA), nargs="+", default=["sensor", "paper", "mixed"])
    ap.add_argument("--particles", type=int, nargs="+", default=[20000])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    ap.add_argument("--limit", type=int, help="only the first N scenes")
    ap.add_argument("--out", default="build/scenes.json")
    args = ap.parse_args(argv)
    rows = [r for s in args.setting for n in args.particles
            for r in evaluate(s, n, tuple(args.seeds), args.limit)]
    os.makedirs(os.path.dirname(args.out) or ".", exist_ok=True)
    with open(args.out, "w") as f:
        json.dump({"provenance": provenance(), "runs": rows}, f, indent=1, default=float)
    passed = sum(all(r["ok"].values()) for r in rows)
    agree = [r["seed_agreement"] for r in rows if r["seed_agreement"] is not None]
    print(f"{'PASS' if passed == len(rows) else 'FAIL'}: {passed}/{len(rows)} scene runs; seeds agree within "
          f"{max(agree, default=float('nan')):.2f} std at worst; wrote {args.out}")
    return 0 if passed == len(rows) else 1


if __name__ == "__main__":
    sys.exit(main())
