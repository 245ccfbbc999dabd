"""``make scenes``: the filter on the seeded family of scenes (golden/scenes/family.py),
judged against the scenes' truth.

Per scene, setting and particle count: the float filter with the batch refinement for
each filter seed, and per seed score.score's figures: MAP = label, calibration (the
mean log loss of P(truth), the share of steps confidently wrong, P(truth) < 0.1, and
those stretches with their batch evidence, golden/scenes/evidence.py: the criterion
counts the stretches whose data do not favour the wrong hypothesis), the refined model
against the truth (every parameter within 3 of its std; the probe length and the
contact RMS with the sensors' sigmas), no estimate at its prior box's edge without its
``reliable`` flag down; the two seeds' agreement; with
``--fixed``, the bit-accurate model against float on seed 0 (MAP agreement where float
is sure, P(MAP) >= 0.9, and the flagged evaluations). Prints a line a run and a summary,
writes JSON, exits non-zero when a criterion fails.
"""
import argparse
import json
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context

import numpy as np

from golden.model.estimate import Estimate
from golden.model.filter import FilterConfig, run
from golden.provenance import provenance
from golden.scenes.evidence import stretch_evidence
from golden.scenes.family import FAMILY_SIZE, family, family_demos
from golden.scenes.score import score, scored_steps

# The criteria per setting: (MAP accuracy, probe length error in m or None, contact RMS
# in m or None, the truth within this many refined std), at every particle count.
CRITERIA = {"sensor": (0.97, 0.5e-3, 0.5e-3, 3.0), "paper": (0.97, None, None, 3.0),
            "mixed": (0.97, None, None, 3.0)}
CONFIDENTLY_WRONG_MAX = 0.01  # of the scored steps
SEEDS_APART_MAX = 1.0  # std: two filter seeds' refined estimates
FIXED_AGREEMENT_MIN = 0.995  # fixed/float MAP agreement where float is sure
SURE = 0.9  # float's P(MAP) at least this: a step where the float filter is sure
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


def unflagged_edges(result):
    """The objects whose refined estimate sits at its prior box's edge although the
    result calls it reliable."""
    at_edge = (result.refinement or {}).get("at_edge", {})
    return sorted(name for name in at_edge if (o := result.object(name)) is not None and o.reliable)


def fixed_agreement(demo, flt, fixed):
    """fixed/float MAP agreement over the scored steps where float's P(MAP) >= SURE."""
    prob = np.asarray(flt.prob)
    sure = (prob.max(axis=1) >= SURE) & scored_steps(demo.t, demo.labels)
    same = np.array(flt.map) == np.array(fixed.map)
    return float(np.mean(same[sure])) if sure.any() else 1.0


def _criteria(setting):
    return CRITERIA[setting]


def evaluate_one(index, setting, particles, seeds, with_fixed=False):
    """One scene at one setting and particle count: its row (figures and ``ok``)."""
    t0 = time.perf_counter()
    name = family(setting)[index][0]
    demo = family_demos(setting)[index]
    results = [run(demo.prior, demo, FilterConfig(particles=particles), s) for s in seeds]
    scores = [score(demo, r) for r in results]
    map_min, c_max, rms_max, z_max = _criteria(setting)
    per_seed = []
    scored = int(np.count_nonzero(scored_steps(demo.t, demo.labels)))
    for s, r, m in zip(seeds, results, scores):
        z_on, ratio = online_check(r, demo.prior)
        stretches = [{**w, "evidence": stretch_evidence(demo, r, w)} for w in m["wrong_stretches"]]
        row = {"seed": s, "map_accuracy": m["map_accuracy"], "log_loss": m["log_loss"],
               "confidently_wrong": m["confidently_wrong"],
               "confidently_wrong_against_data": sum(w["steps"] for w in stretches
                                                     if w["evidence"]["data_favour"] != w["given_to"]) / max(scored, 1),
               "wrong_stretches": stretches,
               "missing": m["missing_objects"], "probe_length_error": m["probe_length_error"],
               "worst_sigma": m["worst_sigma"], "contact_rms": {n: o["contact_rms"] for n, o in m["objects"].items()},
               "unreliable": [o.name for o in r.objects if not o.reliable],
               "unflagged_edges": unflagged_edges(r), "online_z": z_on, "online_std_ratio": ratio,
               "flagged": r.stats["flagged"], "stats": r.stats}
        ok = {"map": row["map_accuracy"] >= map_min and not row["missing"],
              "confidently_wrong": row["confidently_wrong_against_data"] <= CONFIDENTLY_WRONG_MAX,
              "no_unflagged_edge": not row["unflagged_edges"]}
        if c_max is not None:
            ok["probe_length"] = abs(row["probe_length_error"]) <= c_max
        if rms_max is not None:
            ok["contact_rms"] = all(v <= rms_max for v in row["contact_rms"].values())
        if z_max is not None:
            ok["truth_within_3std"] = row["worst_sigma"] <= z_max
        row["ok"] = ok
        per_seed.append(row)
    out = {"scene": name, "index": index, "setting": setting, "particles": particles, "seeds": per_seed,
           "seed_agreement": seed_agreement(results[0], results[1]) if len(results) > 1 else None}
    ok = {f"seed {r['seed']}: {k}": v for r in per_seed for k, v in r["ok"].items()}
    if out["seed_agreement"] is not None:
        ok["seeds_within_1std"] = out["seed_agreement"] <= SEEDS_APART_MAX
    if with_fixed:
        from golden.fixed.census import FlagCensus
        from golden.fixed.lane import general_objects
        from golden.fixed.model import FixedModel
        census = FlagCensus(FixedModel(demo.prior.noise, general=bool(general_objects(demo.prior))))
        fx = run(demo.prior, demo, FilterConfig(particles=particles), seeds[0], backend=census)
        out["fixed"] = {"map_agreement_where_sure": fixed_agreement(demo, results[0], fx),
                        "flagged": fx.stats["flagged"], "map_accuracy": score(demo, fx)["map_accuracy"],
                        **census.to_json()}
        ok["fixed_agrees"] = out["fixed"]["map_agreement_where_sure"] >= FIXED_AGREEMENT_MIN
    out["ok"], out["seconds"] = ok, time.perf_counter() - t0
    return out


def _line(r):
    s = r["seeds"]
    fx = r.get("fixed")
    return (f"{r['setting']} {r['particles']} {r['scene']}: MAP " + "/".join(f"{x['map_accuracy']:.3f}" for x in s)
            + ", wrong " + "/".join(f"{100 * x['confidently_wrong']:.1f}%" for x in s)
            + " (against the data " + "/".join(f"{100 * x['confidently_wrong_against_data']:.1f}%" for x in s) + ")"
            + ", log loss " + "/".join(f"{x['log_loss']:.2f}" for x in s)
            + ", c err " + "/".join(f"{1e3 * x['probe_length_error']:+.2f}" for x in s)
            + " mm, rms " + "/".join(f"{1e3 * max(x['contact_rms'].values(), default=0):.2f}" for x in s)
            + " mm, worst " + "/".join(f"{x['worst_sigma']:.1f}" for x in s) + " std"
            + (f", seeds {r['seed_agreement']:.2f} std" if r["seed_agreement"] is not None else "")
            + (f", fixed {100 * fx['map_agreement_where_sure']:.2f}% ({fx['flagged']} flagged: "
               + ", ".join(f"{k} {v}" for k, v in fx["bits"].items() if v) + ")" if fx else "")
            + f", {r['seconds']:.0f} s: " + ("PASS" if all(r["ok"].values()) else
                                            "FAIL " + ", ".join(k for k, v in r["ok"].items() if not v)))


def evaluate(settings, particle_counts, seeds=(0, 1), scenes=None, with_fixed=False, jobs=1, progress=True):
    """Every (scene, setting, particle count) run, in parallel over ``jobs`` processes."""
    scenes = list(range(FAMILY_SIZE)) if scenes is None else list(scenes)
    tasks = [(i, s, n) for s in settings for n in particle_counts for i in scenes]
    rows = []
    if jobs > 1:
        with ProcessPoolExecutor(jobs, mp_context=get_context("spawn")) as pool:
            futures = [pool.submit(evaluate_one, i, s, n, tuple(seeds), with_fixed) for i, s, n in tasks]
            for f in futures:
                rows.append(f.result())
                if progress:
                    print(_line(rows[-1]), file=sys.stderr, flush=True)
    else:
        for i, s, n in tasks:
            rows.append(evaluate_one(i, s, n, tuple(seeds), with_fixed))
            if progress:
                print(_line(rows[-1]), file=sys.stderr, flush=True)
    return rows


def _indices(spec):
    """Scene indices from "0-5,9,24-47"."""
    out = []
    for part in spec.split(","):
        a, _, b = part.partition("-")
        out += list(range(int(a), int(b) + 1)) if b else [int(a)]
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--setting", choices=sorted(CRITERIA), nargs="+", default=["sensor", "paper", "mixed"])
    ap.add_argument("--particles", type=int, nargs="+", default=[20000])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    ap.add_argument("--scenes", help=f"scene indices, e.g. 0-5,9 (default all {FAMILY_SIZE})")
    ap.add_argument("--fixed", action="store_true", help="also run the fixed backend on the first seed")
    ap.add_argument("--jobs", type=int, default=1, help="processes (scenes in parallel)")
    ap.add_argument("--out", default="build/scenes.json")
    args = ap.parse_args(argv)
    rows = evaluate(args.setting, args.particles, args.seeds, _indices(args.scenes) if args.scenes else None,
                    args.fixed, args.jobs)
    os.makedirs(os.path.dirname(args.out) or ".", exist_ok=True)
    with open(args.out, "w") as f:
        json.dump({"provenance": provenance(), "runs": rows}, f, indent=1, default=float)
    passed = sum(all(r["ok"].values()) for r in rows)
    wrong = max((x["confidently_wrong"] for r in rows for x in r["seeds"]), default=float("nan"))
    agree = [r["seed_agreement"] for r in rows if r["seed_agreement"] is not None]
    print(f"{'PASS' if passed == len(rows) else 'FAIL'}: {passed}/{len(rows)} scene runs; confidently wrong on "
          f"{100 * wrong:.2f}% of the steps at worst; "
          + (f"seeds agree within {max(agree):.2f} std at worst; " if agree else "one seed; ")
          + f"wrote {args.out}")
    return 0 if passed == len(rows) else 1


if __name__ == "__main__":
    sys.exit(main())
