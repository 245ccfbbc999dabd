"""The simulated board behind a byte transport (the host driver's ``SimTransport``).

``SimTransport(engine)`` runs ``hdl.top.ParticleEngine`` in Amaranth's simulator with
the request bytes fed straight into its ``rx`` stream, or, with ``uart_divisor``,
through a UART pair and the engine's own UART wrapper (``hdl.top.SerialEngine``).  It
has the transport interface of ``quadpf.driver.SerialTransport`` (``write``, ``read``,
``discard_input``, ``settle``, ``close``), so ``quadpf.driver.Driver`` drives the
simulated board as it drives the real one.
"""
from collections import deque

from amaranth.hdl import Module
from amaranth.lib import stream, wiring
from amaranth.lib.wiring import In, Out, connect, flipped

from hdl.top import SerialEngine
from hdl.uart import UARTRx, UARTTx

from .harness import start_simulator

__all__ = ["HostUart", "SimTransport"]


class HostUart(wiring.Component):
    """Simulation only: the host's UART pair around ``hdl.top.SerialEngine``, so the
    testbench still sees byte streams (``rx`` to the board, ``tx`` from it)."""
    rx: In(stream.Signature(8))
    tx: Out(stream.Signature(8))

    def __init__(self, engine, divisor):
        self.engine, self.divisor = engine, divisor
        super().__init__()

    def elaborate(self, platform):
        m = Module()
        m.submodules.host_tx = htx = UARTTx(self.divisor)
        m.submodules.host_rx = hrx = UARTRx(self.divisor)
        m.submodules.board = board = SerialEngine(self.engine, self.divisor)
        connect(m, flipped(self.rx), htx.i)
        connect(m, hrx.o, flipped(self.tx))
        m.d.comb += [board.rx_pin.eq(htx.tx), hrx.rx.eq(board.tx_pin)]
        return m


class SimTransport:
    """``hdl.top.ParticleEngine`` in Amaranth's simulator behind a byte transport.

    Written bytes go into the engine's ``rx`` stream (one per cycle, as it is always
    ready) or, with ``uart_divisor``, through a UART at that many cycles per bit;
    ``read(n)`` runs the clock until ``n`` response bytes are in or ``idle_cycles``
    cycles have passed without one.  ``cycles`` counts the simulated clock cycles,
    ``sent`` and ``received`` the bytes.
    """

    def __init__(self, engine, *, uart_divisor=None, idle_cycles=None, turnaround=2,
                 vcd=None):
        self.engine = engine
        self.dut = engine if uart_divisor is None else HostUart(engine, uart_divisor)
        byte_cycles = 1 if uart_divisor is None else 10 * uart_divisor
        if idle_cycles is None:
            idle_cycles = 4 * engine.timeout + 64 * byte_cycles + 4 * engine.latency + 1000
        self.idle_cycles, self.turnaround = idle_cycles, turnaround
        self.name = "simulated engine" + (f" (UART, divisor {uart_divisor})" if uart_divisor
                                          else "")
        self._out, self._in = deque(), deque()
        self._quiet = 0          # cycles to hold the line idle before sending
        self.cycles = self.sent = self.received = 0
        self._rx_payload = self.dut.rx.payload
        self._tx_payload = self.dut.tx.payload
        self.sim, self._vcd = start_simulator(self.dut, self._bench, vcd)

    async def _bench(self, ctx):
        dut = self.dut
        ctx.set(dut.tx.ready, 1)
        valid = False
        while True:
            want = bool(self._out) and self._quiet == 0
            if want != valid:
                ctx.set(dut.rx.valid, want)
                valid = want
            if want:
                ctx.set(self._rx_payload, self._out[0])
            sent = want and ctx.get(dut.rx.ready)
            got = ctx.get(dut.tx.valid)
            if got:
                self._in.append(ctx.get(self._tx_payload))
            await ctx.tick()
            self.cycles += 1
            if self._quiet:
                self._quiet -= 1
            if sent:
                self._out.popleft()
                self.sent += 1
            if got:
                self.received += 1

    def _step(self):
        start = self.cycles
        while self.cycles == start:
            self.sim.advance()

    def write(self, data):
        if not self._out:
            self._quiet = self.turnaround
        self._out.extend(bytes(data))

    def read(self, n):
        idle = 0
        while len(self._in) < n and idle < self.idle_cycles:
            before = len(self._in)
            self._step()
            idle = 0 if len(self._in) > before else idle + 1
        k = min(n, len(self._in))
        return bytes(self._in.popleft() for _ in range(k))

    def idle(self, cycles):
        """Run ``cycles`` clock cycles (sending what is queued)."""
        for _ in range(cycles):
            self._step()

    def settle(self):
        """Send what is queued, then stay quiet until the engine's receiver has timed
        out (after an over-long frame, whose end it skips to)."""
        for _ in range(len(self._out) * self.idle_cycles):
            if not self._out:
                break
            self._step()
        self.idle(2 * self.engine.timeout + 16)

    def discard_input(self):
        self._in.clear()

    def close(self):
        if self._vcd is not None:
            self._vcd.__exit__(None, None, None)
            self._vcd = None
