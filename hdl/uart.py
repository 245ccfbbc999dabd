"""8N1 UART receiver and transmitter with ``lib.stream`` byte interfaces.

``divisor`` is the number of clock cycles per bit (>= 4); :func:`uart_divisor` derives
it from the clock and the baud rate.  One byte is 10 bits: a start bit (0), 8 data bits
LSB first and a stop bit (1); the line idles high.

``UARTRx`` samples each bit once, in its middle, timed from the start bit's falling
edge (resolved to one cycle), so it tolerates the usual +-2 % baud mismatch for divisors
of about 16 and more; small divisors are for simulation.  It has a one-byte output
register and no FIFO: a byte completes 10 bit times after the previous one at the
earliest, and if the previous one has not been taken by then the new byte is dropped
and ``overrun`` pulses.
"""
from amaranth.hdl import Cat, Module, Signal
from amaranth.lib import stream, wiring
from amaranth.lib.cdc import FFSynchronizer
from amaranth.lib.wiring import In, Out

__all__ = ["UARTRx", "UARTTx", "uart_divisor"]

MIN_DIVISOR = 4


def _check_divisor(divisor):
    if isinstance(divisor, bool) or not isinstance(divisor, int):
        raise TypeError(f"divisor must be an integer number of clock cycles per bit, "
                        f"not {divisor!r}")
    if divisor < MIN_DIVISOR:
        raise ValueError(f"divisor must be at least {MIN_DIVISOR} clock cycles per bit "
                         f"(mid-bit sampling needs them), not {divisor}")


def uart_divisor(clk_hz, baud, tolerance=0.02):
    """Clock cycles per bit for ``baud`` at ``clk_hz``, rounded; ValueError if the rate
    it gives is off by more than ``tolerance`` (relative) or the divisor is below 4."""
    if not clk_hz > 0 or not baud > 0:
        raise ValueError(f"clk_hz and baud must be positive, not {clk_hz!r}, {baud!r}")
    divisor = round(clk_hz / baud)
    if divisor < MIN_DIVISOR:
        raise ValueError(f"{clk_hz} Hz is too slow for {baud} baud: {clk_hz / baud:.2f} "
                         f"cycles per bit, at least {MIN_DIVISOR} needed")
    error = abs(clk_hz / divisor - baud) / baud
    if error > tolerance:
        raise ValueError(f"divisor {divisor} gives {clk_hz / divisor:.0f} baud, "
                         f"{100 * error:.2f} % off {baud} (tolerance {100 * tolerance:g} %)")
    return divisor


class UARTRx(wiring.Component):
    """8N1 receiver: bytes from the ``rx`` pin to the stream ``o``.

    ``rx`` goes through a two-flop synchroniser.  A falling edge starts a byte; the start
    bit is checked again at mid-bit (a shorter low glitch is ignored), the data bits and
    the stop bit are sampled at mid-bit.  The receiver is ready for the next start bit
    right after sampling the stop bit.

    * a low stop bit: ``framing_error`` pulses for one cycle, the byte is dropped and the
      receiver waits for the line to go high again (a break gives one error, not many);
    * a byte completes while ``o`` still holds the previous, untaken one: ``overrun``
      pulses, the new byte is dropped, the old one stays valid.

    Latency: ``o.valid`` rises ``9 * divisor + divisor // 2 + 3`` cycles after ``rx``
    falls for the start bit (2 synchroniser cycles, the stop bit's mid-point, the
    output register).

    Members
    -------
    rx : In(1), init 1
    o : Out(stream.Signature(8))
    framing_error, overrun : Out(1)
        One-cycle pulses.
    """

    def __init__(self, divisor):
        _check_divisor(divisor)
        self.divisor = divisor
        super().__init__({
            "rx": In(1, init=1),
            "o": Out(stream.Signature(8)),
            "framing_error": Out(1),
            "overrun": Out(1),
        })

    def elaborate(self, platform):
        m = Module()
        d = self.divisor
        rx = Signal(init=1)
        m.submodules.rx_sync = FFSynchronizer(self.rx, rx, init=1)

        timer = Signal(range(d))
        bit = Signal(range(8))
        shreg = Signal(8)

        m.d.sync += [self.framing_error.eq(0), self.overrun.eq(0)]
        with m.If(self.o.valid & self.o.ready):
            m.d.sync += self.o.valid.eq(0)
        with m.If(timer != 0):
            m.d.sync += timer.eq(timer - 1)

        with m.FSM():
            with m.State("IDLE"):
                with m.If(~rx):
                    m.d.sync += timer.eq(d // 2 - 1)
                    m.next = "START"
            with m.State("START"):
                with m.If(timer == 0):
                    with m.If(rx):
                        m.next = "IDLE"  # a glitch, not a start bit
                    with m.Else():
                        m.d.sync += [timer.eq(d - 1), bit.eq(0)]
                        m.next = "DATA"
            with m.State("DATA"):
                with m.If(timer == 0):
                    m.d.sync += [shreg.eq(Cat(shreg[1:], rx)), bit.eq(bit + 1),
                                 timer.eq(d - 1)]
                    with m.If(bit == 7):
                        m.next = "STOP"
            with m.State("STOP"):
                with m.If(timer == 0):
                    with m.If(~rx):
                        m.d.sync += self.framing_error.eq(1)
                        m.next = "BREAK"
                    with m.Else():
                        with m.If(self.o.valid & ~self.o.ready):
                            m.d.sync += self.overrun.eq(1)
                        with m.Else():
                            m.d.sync += [self.o.payload.eq(shreg), self.o.valid.eq(1)]
                        m.next = "IDLE"
            with m.State("BREAK"):
                with m.If(rx):
                    m.next = "IDLE"
        return m


class UARTTx(wiring.Component):
    """8N1 transmitter: bytes from the stream ``i`` to the ``tx`` pin.

    ``i.ready`` is high while idle and in the last cycle of a stop bit, so back-to-back
    bytes take exactly ``10 * divisor`` cycles each.  The start bit begins the cycle
    after the byte is accepted; ``tx`` is a register (no glitches on the pin).

    Members
    -------
    i : In(stream.Signature(8))
    tx : Out(1), init 1
    """

    def __init__(self, divisor):
        _check_divisor(divisor)
        self.divisor = divisor
        super().__init__({
            "i": In(stream.Signature(8)),
            "tx": Out(1, init=1),
        })

    def elaborate(self, platform):
        m = Module()
        d = self.divisor
        busy = Signal()
        timer = Signal(range(d))
        bits = Signal(range(10))   # bits still to put on the line after the current one
        shreg = Signal(9)          # data bits then the stop bit

        last = Signal()  # last cycle of the stop bit
        m.d.comb += [last.eq(busy & (bits == 0) & (timer == 0)),
                     self.i.ready.eq(~busy | last)]

        with m.If(self.i.valid & self.i.ready):
            m.d.sync += [self.tx.eq(0), shreg.eq(Cat(self.i.payload, 1)), bits.eq(9),
                         timer.eq(d - 1), busy.eq(1)]
        with m.Elif(last):
            m.d.sync += busy.eq(0)
        with m.Elif(busy & (timer != 0)):
            m.d.sync += timer.eq(timer - 1)
        with m.Elif(busy):
            m.d.sync += [self.tx.eq(shreg[0]), shreg.eq(shreg >> 1), bits.eq(bits - 1),
                         timer.eq(d - 1)]
        return m
