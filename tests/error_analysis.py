"""The fixed-point error analysis's figures: ``python tests/error_analysis.py [--rounds
60] [--out build/error_analysis.json]``. For each noise model of
``cases.NOISE_MODELS`` (the issue's s_d = 0.5 mm and 2.5 mm among them), the
worst distance error where |r| <= 20 mm and log-likelihood error where log L > -50
against float, per kind, over ``rounds`` batches of 2,000 particles near the surfaces
(``cases.worst_errors``, what the tests assert on 6 batches). Prints a table, writes JSON."""
import argparse
import json
import time
from pathlib import Path

from cases import NOISE_MODELS, worst_errors

from golden.model.kinds import KINDS


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rounds", type=int, default=60)
    ap.add_argument("--out", type=Path, default=Path("build/error_analysis.json"))
    args = ap.parse_args(argv)
    kinds = list(KINDS.values())
    out = {"rounds": args.rounds, "particles_per_round": 2000, "models": {}}
    print(f"{'noise model':20s} {'kind':22s} {'dist err um':>11s} {'ll err':>8s} {'n(ll>-50)':>9s}")
    for name, noise in NOISE_MODELS.items():
        t0 = time.monotonic()
        wr, wl, seen = worst_errors(noise, kinds, args.rounds)
        out["models"][name] = {k: {"distance_error_m": wr[k], "log_lik_error": wl[k], "points": seen[k]}
                               for k in wr}
        for k in wr:
            print(f"{name:20s} {k:22s} {wr[k] * 1e6:11.3f} {wl[k]:8.4f} {seen[k]:9d}")
        print(f"  ({time.monotonic() - t0:.0f} s)", flush=True)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=2) + "\n")
    print(f"written {args.out}")


if __name__ == "__main__":
    main()
