"""The build flow's SMOKE DESIGN: a small real circuit to exercise ``hdl.build``.

Not part of the particle filter.  It stands in for the real top level until that
exists, so the flow (PLL, resources, synthesis, place and route, timing, the report)
can be built and measured on each board.  What it does:

* the UART rx pin goes through a 2-flip-flop synchroniser and a shift register;
* a 64-bit LFSR (x^64 + x^63 + x^61 + x^60 + 1, maximal length) mixed with the shift
  register feeds ``n_mul`` registered signed 18x18 multiplies (:class:`hdl.arith.SatMul`,
  one DSP tile each on the ECP5), each with its own operand bits;
* all products are XOR-reduced into a register that drives the UART tx pin and the
  first LED, so yosys cannot remove any of it; the last LED blinks at about 1 Hz
  from the ``sync`` clock, showing the PLL runs.
"""
import math

from amaranth.hdl import Cat, Module, Signal
from amaranth.lib import io, wiring

from .arith import SatMul

__all__ = ["SmokeTop"]

_LFSR_TAPS = (63, 62, 60, 59)   # x^64 + x^63 + x^61 + x^60 + 1 (Fibonacci, bit numbers)


class SmokeTop(wiring.Component):
    """The flow's smoke design for ``board`` (a :class:`hdl.board.Board`).

    Parameters
    ----------
    board : hdl.board.Board
        Uses its ``uart`` and ``leds`` resources and its ``sync_hz``.
    n_mul : int, 1..64, optional
        18x18 multiplies; default 8 on an ECP5, 2 on an iCE40 (8 SB_MAC16 in all, and
        an 18x18 multiply takes 3 of them).
    """

    def __init__(self, board, n_mul=None):
        if n_mul is None:
            n_mul = 2 if board.family == "ice40" else 8
        if isinstance(n_mul, bool) or not isinstance(n_mul, int) or not 1 <= n_mul <= 64:
            raise ValueError(f"n_mul must be an integer in [1, 64], not {n_mul!r}")
        self.board = board
        self.n_mul = n_mul
        super().__init__({})

    def report_fields(self):
        """Extra report.json fields (the flow's report hook)."""
        return {"design": "hdl.smoke (build-flow smoke design, not the particle filter)",
                "multipliers_18x18": self.n_mul}

    def elaborate(self, platform):
        m = Module()
        uart = self.board.request(platform, "uart")
        m.submodules.rx = rx = io.Buffer("i", uart.rx)
        m.submodules.tx = tx = io.Buffer("o", uart.tx)
        leds = [io.Buffer("o", port) for port in self.board.request(platform, "leds")]
        for k, led in enumerate(leds):
            m.submodules[f"led{k}"] = led

        # rx: synchroniser, then a shift register the operands are mixed with
        rx_sync = Signal(2, init=0b11)
        rx_hist = Signal(36)
        m.d.sync += [rx_sync.eq(Cat(rx.i, rx_sync[0])),
                     rx_hist.eq(Cat(rx_sync[1], rx_hist[:-1]))]

        lfsr = Signal(64, init=0x9E37_79B9_7F4A_7C15)
        feedback = 0
        for tap in _LFSR_TAPS:
            feedback ^= lfsr[tap]
        m.d.sync += lfsr.eq(Cat(feedback, lfsr[:-1]))

        acc = 0
        for k in range(self.n_mul):
            mul = m.submodules[f"mul{k}"] = SatMul(18, 18, shift=17, out_width=18)
            # operands: two 18-bit windows of the LFSR rotated by k, mixed with rx
            rot = Cat(lfsr, lfsr).bit_select((7 * k) % 64, 36)
            m.d.comb += [
                mul.i.valid.eq(1),
                mul.i.payload.a.eq(rot[:18] ^ rx_hist[:18]),
                mul.i.payload.b.eq(rot[18:] ^ rx_hist[18:]),
                mul.o.ready.eq(1),
            ]
            acc ^= mul.o.payload.value.xor() ^ mul.o.payload.ovf

        out = Signal()
        m.d.sync += out.eq(acc)
        m.d.comb += [tx.o.eq(out), leds[0].o.eq(out)]

        if len(leds) > 1:  # heartbeat: the MSB of a counter wrapping every 0.7..1.4 s
            beat = Signal(max(1, round(math.log2(self.board.sync_hz))))
            m.d.sync += beat.eq(beat + 1)
            m.d.comb += leds[-1].o.eq(beat[-1])
        return m
