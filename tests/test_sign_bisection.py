# amaranth: UnusedElaboratable=no
"""golden/fixed/sign_bisection.py, one step of design B (built for its size): 30 steps
from the finite bracket reach the float model's distance in the band, and its RTL
equals its model bit for bit."""
import numpy as np
from test_halley import _sample, distance

import golden.fixed.dataflow as D
from golden.fixed import halley as H
from golden.fixed import sign_bisection as SB
from golden.model.contact import quadric_closest

GRAPH = SB.build_step()


def _registers(n, seed):
    q, l, delta, regs = _sample(n, seed)
    qn, ln = H.normalise(q, l)
    out = {f"u{i}": SB.FORMATS["u"].quantise(ln[:, i] * qn[:, i] ** 2) for i in range(3)}
    out.update({k: regs[k] for k in ("l0", "l1", "l2", "delta", "lo", "hi")})
    return q, l, delta, out


def test_thirty_steps_reach_the_float_distance_in_the_band():
    q, l, delta, regs = _registers(600, 7)
    ovf = np.zeros(regs["lo"].size, bool)
    for _ in range(30):
        out, o = D.evaluate(GRAPH, regs, {"unused": 0})
        regs["lo"], regs["hi"] = out["lo"], out["hi"]
        ovf |= o
    lam = SB.FORMATS["lam"].real(regs["lo"] + regs["hi"]) / 2 / np.max(np.abs(l), axis=1)
    err = [abs(distance(lam[i], q[i], l[i], delta[i]) - abs(quadric_closest(*q[i], *l[i], delta[i])[3]))
           for i in range(lam.size)]
    assert not ovf.any() and max(err) < 1e-5


def test_rtl_step_equals_model():
    from sim.harness import RtlDatapath
    _, _, _, regs = _registers(200, 8)
    rng = np.random.default_rng(9)
    f = SB.FORMATS["lam"]
    regs["lo"][:40] = rng.integers(f.lo, f.hi, 40)  # any bracket, saturations included
    regs["hi"][:40] = rng.integers(f.lo, f.hi, 40)
    want, ovf = D.evaluate(GRAPH, regs, {"unused": 0})
    with RtlDatapath(GRAPH, stall=0.3, digits=1, deep=True, chain=2, ii=2) as rtl:
        ll, r, flags, _ = rtl.run(regs, {"unused": 0})
    assert np.array_equal(ll, want["lo"]) and np.array_equal(r, want["hi"])
    assert np.array_equal(flags, ovf * 2 + want["flag_4"] * 4)
