"""``make accept``: issue 2's acceptance run on the built-in demonstration.

For each seed: the demonstration of that seed, the float filter with that seed, and the
checks of golden/scenes/score.py. Prints a table, writes JSON, exits non-zero on a failure.
"""
import argparse
import json
import os
import sys
import time

from golden.model.filter import FilterConfig, run
from golden.provenance import provenance
from golden.scenes.demo import make_demo
from golden.scenes.score import score


def accept(seeds, particles, progress=True):
    rows = []
    for s in seeds:
        demo = make_demo(s)
        t0 = time.perf_counter()
        res = run(demo.prior, demo, FilterConfig(particles=particles), s)
        m = score(demo, res)
        m.update(seed=s, seconds=time.perf_counter() - t0, stats=res.stats,
                 estimate={o.name: o.to_json() for o in res.objects}, probe_length=res.probe_length.to_json())
        rows.append(m)
        if progress:
            failed = [k for k, v in m["ok"].items() if not v]
            print(f"seed {s}: MAP {m['map_accuracy']:.4f}, probe length err "
                  f"{1e3 * m['probe_length_error']:+.2f} mm, worst {m['worst_sigma']:.2f} sigma, "
                  + ", ".join(f"{n} rms {1e3 * o['contact_rms']:.2f} mm" for n, o in m["objects"].items())
                  + f", {m['seconds']:.0f} s: " + ("PASS" if m["pass"] else "FAIL " + ", ".join(failed)),
                  file=sys.stderr)
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--particles", type=int, default=20000)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    ap.add_argument("--out", default="build/accept.json")
    args = ap.parse_args(argv)
    rows = accept(args.seeds, args.particles)
    os.makedirs(os.path.dirname(args.out) or ".", exist_ok=True)
    with open(args.out, "w") as f:
        json.dump({"provenance": provenance(), "particles": args.particles, "runs": rows}, f, indent=1)
    ok = all(r["pass"] for r in rows)
    print(f"{'PASS' if ok else 'FAIL'}: {sum(r['pass'] for r in rows)}/{len(rows)} seeds; wrote {args.out}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
