"""The bisection's root against the exact root of the same integers: ``python
tests/root_error.py [--rounds 6] [--out build/root_error.json]``. On ``rounds`` batches
of ``cases.surface_batch`` (the general quadrics of 2,000 particles each), the lane's
u is compared with the root that exact integer arithmetic finds by 44 bisection steps
on the sign of P(u) = (1-u)^2 sum_i a_i prod_(j!=i) T_j^2 - [not cone] prod_j T_j^2 for
the lane's own a_i, w_j and uhi: the error of the root step's arithmetic alone, apart
from the inputs' rounding. Prints the largest, 99.9% and median |u - u_exact|, writes JSON."""
import argparse
import copy
import json
from pathlib import Path

import numpy as np
from cases import surface_batch

from golden.fixed import formats as FX
from golden.fixed.dataflow import evaluate
from golden.fixed.host import anchor_point, prepare_measurement, prepare_particles
from golden.fixed.lane import GENERAL_CODES
from golden.fixed.model import FixedModel
from golden.model.kinds import KINDS
from golden.model.likelihood import Constants
from golden.model.prior import Noise

F = FX.FORMATS
NODES = ["u", "uhi", "outside", "a0", "a1", "a2", "w0", "w1", "w2"]


def lane_roots(rounds, seed=7):
    """The lane's named intermediates (Python ints) and cone flags on the general rows."""
    model, const = FixedModel(Noise()), Constants.from_noise(Noise())
    g = copy.copy(model.graph)
    g.outputs = dict(g.outputs)
    nodes = {n.name: n for n in g.nodes if n.name in NODES}
    for name, n in nodes.items():
        g.outputs["x_" + name] = n
    rng = np.random.default_rng(seed)
    got = {name: [] for name in NODES + ["cone"]}
    for _ in range(rounds):
        batch = surface_batch(rng, 2000, list(KINDS.values()))
        regs = prepare_particles(*batch[:-1], anchor=anchor_point(batch[-1].p_m))
        out, _ = evaluate(g, regs, prepare_measurement(batch[-1], const), tables=model.tables)
        rows = np.isin(batch[0], GENERAL_CODES) & (regs["unsup"] == 0)
        for name in NODES:
            got[name] += [int(v) for v in out["x_" + name][rows]]
        got["cone"] += [bool(v) for v in regs["cone"][rows]]
    return {k: np.array(v, dtype=object) for k, v in got.items()}, {k: n.fmt.frac for k, n in nodes.items()}


def exact_roots(v, frac, steps=44):
    """u by bisection on the exact sign of P at u = uhi s, s to 2**-steps."""
    fa, fw, fu = frac["a0"], frac["w0"], frac["uhi"]
    outside, cone = v["outside"].astype(bool), v["cone"].astype(bool)
    a, w = [v[f"a{i}"] for i in range(3)], [v[f"w{i}"] for i in range(3)]
    lo = np.zeros(len(cone), dtype=object)
    for k in range(1, steps + 1):
        mid = 2 * lo + 1
        fu_k = fu + k
        u = v["uhi"] * mid  # frac fu_k
        T = [(1 << (fu_k + fw)) + u * wj for wj in w]  # frac fu_k + fw
        T2 = [t * t for t in T]
        one_u = (1 << fu_k) - u
        E = a[0] * T2[1] * T2[2] + a[1] * T2[0] * T2[2] + a[2] * T2[0] * T2[1]
        # both terms at frac fa + 6 (fu_k + fw): (1-u)^2 E needs 2**(2 fw), the product 2**fa
        P = one_u * one_u * E * (1 << (2 * fw)) - np.where(cone, 0, T2[0] * T2[1] * T2[2] * (1 << fa))
        sign = np.array([(p > 0) - (p < 0) for p in P])
        go = np.where(outside, sign > 0, sign < 0)
        lo = np.where(go, mid, 2 * lo)
    s = np.array([float(x) for x in lo]) * 2.0**-steps
    return np.array([float(x) for x in v["uhi"]]) * 2.0**-fu * s


def root_errors(rounds):
    """|u - u_exact| of the lane on ``rounds`` batches' general particles."""
    v, frac = lane_roots(rounds)
    u = np.array([float(x) for x in v["u"]]) * 2.0**-frac["u"]
    return np.abs(u - exact_roots(v, frac))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rounds", type=int, default=6)
    ap.add_argument("--out", type=Path, default=Path("build/root_error.json"))
    args = ap.parse_args(argv)
    err = root_errors(args.rounds)
    fig = {"rows": len(err), "max": float(err.max()), "q999": float(np.quantile(err, 0.999)),
           "median": float(np.median(err)), "bisection_steps": FX.BISECTION_STEPS}
    print(f"{fig['rows']} general particles: |u - u_exact| largest {fig['max']:.2e}, "
          f"99.9% {fig['q999']:.2e}, median {fig['median']:.1e}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(fig, indent=2) + "\n")
    print(f"written {args.out}")


if __name__ == "__main__":
    main()
