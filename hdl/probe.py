"""A TIMING PROBE of the bisection's steps on the board: how much ``hdl.lane``'s operation
chaining the clock allows, measured by place and route rather than guessed.

``bisection_slice(steps)`` is a graph of ``steps`` Bernstein steps
(``golden.fixed.bisection.bisect_step``) on seven coefficients; ``ProbeTop`` puts it on
the board as the lane builds it (deep, radix 2, ``chain``): a 384-bit linear cellular
automaton (rules 90 and 150, so no two input bits are equal and yosys merges none of the
lane's input registers) feeds a particle a clock, and every result bit is XOR-reduced by
a registered tree into the UART's tx pin, so none of it can be removed and the probe's
own logic stays off the lane's paths. Not part of the particle filter.

``python -m hdl.probe --chain C [--steps K] [--seed S] [--out DIR]`` builds it with
``hdl.build`` (report.json: Fmax, the critical path, the lane's latency); default
directory ``build/probe-chainC``.
"""
import sys
from pathlib import Path

from amaranth.hdl import Cat, Module, Signal
from amaranth.lib import io, wiring

from golden.fixed.bisection import bisect_step, step_fmt
from golden.fixed.dataflow import BOOL, Fmt, Graph

from . import build as hb
from .lane import Lanes

__all__ = ["ProbeTop", "bisection_slice", "make_top", "main"]

STATE_BITS = 384
XOR_FAN_IN = 16


def bisection_slice(steps=4):
    """``steps`` bisection steps from coefficients b0..b6 (``step_fmt(0)``) and the
    ``outside`` bit; outputs ``ll``, the sum of the last coefficients, and ``r``, the
    last go bits (so every coefficient and every step's choice reaches a pin)."""
    g = Graph()
    b = [g.input(f"b{m}", step_fmt(0)) for m in range(7)]
    outside = g.input("outside", BOOL)
    g.input("unused", BOOL, "meas")
    gos = []
    for k in range(1, steps + 1):
        b, go = bisect_step(g, b, outside, k)
        gos.append(go)
    f, gf = b[0].fmt, Fmt(steps + 2, 0)
    g.output("ll", g.sum(b, Fmt(f.width + 3, f.frac), "ll"))
    g.output("r", g.sum([g.mux(go, g.const(2.0**k, gf), g.zero(gf)) for k, go in enumerate(gos)], gf, "r"))
    return g


class ProbeTop(wiring.Component):
    """The slice's lane on ``board`` (a :class:`hdl.board.Board`), fed and observed."""

    def __init__(self, board, chain=2, steps=4):
        self.board, self.chain, self.steps = board, chain, steps
        self.dp = Lanes(bisection_slice(steps), 1, digits=1, deep=True, chain=chain)
        super().__init__({})

    def report_fields(self):
        return {"design": "hdl.probe (bisection steps' timing probe, not the particle filter)",
                "probe_chain": self.chain, "probe_steps": self.steps,
                "probe_latency_cycles": self.dp.latency}

    def elaborate(self, platform):
        m = Module()
        m.submodules.dp = dp = self.dp
        m.submodules.tx = tx = io.Buffer("o", self.board.request(platform, "uart").tx)
        s = Signal(STATE_BITS, init=int.from_bytes(bytes((37 * i + 11) % 251 for i in range(STATE_BITS // 8)),
                                                   "little") | 1)
        nxt = [s[i - 1] ^ s[(i + 1) % STATE_BITS] ^ (s[i] if (i * 2654435761) >> 7 & 1 else 0)
               for i in range(STATE_BITS)]
        m.d.sync += s.eq(Cat(*nxt))
        width = len(dp.i.payload.as_value())
        assert width <= STATE_BITS, width
        m.d.comb += [dp.i.payload.eq(s[:width]), dp.i.valid.eq(1), dp.o.ready.eq(1)]
        v, level = Cat(dp.o.payload.as_value(), dp.o.valid), 0
        while len(v) > 1:  # a register a level, XOR_FAN_IN bits into one
            q = Signal(-(-len(v) // XOR_FAN_IN), name=f"xor_l{level}", reset_less=True)
            m.d.sync += q.eq(Cat(*[v[i:i + XOR_FAN_IN].xor() for i in range(0, len(v), XOR_FAN_IN)]))
            v, level = q, level + 1
        m.d.comb += tx.o.eq(v)
        return m


def make_top(board, chain=2, steps=4):
    return ProbeTop(board, chain, steps)


def main(argv=None):
    parser = hb.make_parser(prog="python -m hdl.probe")
    parser.set_defaults(top="hdl.probe:make_top")
    parser.add_argument("--chain", type=int, default=2, help="chained operations (default 2)")
    parser.add_argument("--steps", type=int, default=4, help="bisection steps (default 4)")
    args = parser.parse_args(argv)
    if args.chain < 0 or not 1 <= args.steps <= 40:
        parser.error(f"--chain must be >= 0 and --steps 1-40, not {args.chain} and {args.steps}")
    if args.out is None:
        args.out = Path("build") / f"probe-chain{args.chain}"
    return hb.run(args, {"chain": args.chain, "steps": args.steps}, prog="hdl.probe")


if __name__ == "__main__":
    sys.exit(main())
