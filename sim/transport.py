"""The simulated board behind a byte transport (the host driver's ``SimTransport``).

``SimTransport(engine)`` runs ``hdl.top.ParticleEngine`` in Amaranth's simulator with
the request bytes fed straight into its ``rx`` stream, or, with ``uart_divisor``,
through a UART pair and the engine's own UART wrapper (``hdl.top.SerialEngine``).  It
has the transport interface of ``quadpf.driver.SerialTransport`` (``write``, ``read``,
``discard_input``, ``settle``, ``close``), so ``quadpf.driver.Driver`` drives the
simulated board as it drives the real one.
"""
import ctypes
from collections import deque

from amaranth.hdl import Module
from amaranth.lib import stream, wiring
from amaranth.lib.wiring import In, Out, connect, flipped

from hdl.top import SerialEngine
from hdl.uart import UARTRx, UARTTx

from . import verilator as V
from .harness import check_simulator, graph_key, start_simulator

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
    """``hdl.top.ParticleEngine`` in a simulator behind a byte transport.

    Written bytes go into the engine's ``rx`` stream (one per cycle, as it is always
    ready) or, with ``uart_divisor``, through a UART at that many cycles per bit;
    ``read(n)`` runs the clock until ``n`` response bytes are in or ``idle_cycles``
    cycles have passed without one since the request's last byte was taken (a long
    request at a slow baud rate is on the line for a long time).  ``simulator``:
    ``"amaranth"`` or ``"verilator"`` (the clock loop in C++, ``cpp/link.cpp``; the
    same cycles).  ``cycles`` counts the simulated clock cycles, ``sent`` and
    ``received`` the bytes.
    """

    def __init__(self, engine, *, uart_divisor=None, idle_cycles=None, turnaround=2,
                 vcd=None, simulator="amaranth"):
        check_simulator(simulator, vcd)
        self.engine, self.simulator = engine, simulator
        self.dut = engine if uart_divisor is None else HostUart(engine, uart_divisor)
        byte_cycles = 1 if uart_divisor is None else 10 * uart_divisor
        if idle_cycles is None:  # a whole run's worth of cycles besides the link's
            idle_cycles = (4 * engine.timeout + 64 * byte_cycles + 4 * engine.latency
                           + 2 * engine.capacity // engine.lanes + 1000)
        self.idle_cycles, self.turnaround = idle_cycles, turnaround
        self.name = f"simulated engine ({simulator}" + (f", UART divisor {uart_divisor})"
                                                        if uart_divisor else ")")
        self._out, self._in = bytearray(), deque()
        self._quiet = 0          # cycles to hold the line idle before sending
        self.cycles = self.sent = self.received = 0
        self._vcd = None
        if simulator == "verilator":
            flat = V.FlatLink(self.dut)
            key = ("link", *graph_key(engine.graph), engine.lanes, engine.capacity,
                   engine.max_payload, engine.timeout, engine.freeze_idle,
                   *engine.datapath.timing_options, uart_divisor)
            self._so = V.load(V.build(flat, flat.ports, "link", key, flat.defines))
            self._handle = self._so.qpf_new()
        else:
            self._rx_payload = self.dut.rx.payload
            self._tx_payload = self.dut.tx.payload
            self.sim, self._vcd = start_simulator(self.dut, self._bench, vcd)

    # -- the clock loop: until `want` bytes are in, `idle` quiet cycles or `limit` cycles --
    def _run(self, want, idle_limit, limit):
        if self.simulator == "verilator":
            return self._run_verilator(want, idle_limit, limit)
        idle = c = 0
        while len(self._in) < want and idle < idle_limit and c < limit:
            before = len(self._in)
            start = self.cycles
            while self.cycles == start:
                self.sim.advance()
            c += 1
            idle = 0 if len(self._in) > before or self._out else idle + 1

    def _run_verilator(self, want, idle_limit, limit):
        i64 = ctypes.c_int64
        n_out = len(self._out)
        out = (ctypes.c_uint8 * max(n_out, 1)).from_buffer_copy(bytes(self._out) or b"\0")
        chunk = max(1, min(want - len(self._in), 1 << 16))
        buf = (ctypes.c_uint8 * (chunk + 1))()
        sent, quiet, cycles = i64(0), i64(self._quiet), i64(0)
        while True:
            got = i64(0)
            goal = max(0, min(chunk, want - len(self._in)))
            self._so.qpf_link(self._handle, out, n_out, ctypes.byref(sent), ctypes.byref(quiet),
                              buf, goal, ctypes.byref(got), idle_limit, limit - cycles.value,
                              ctypes.byref(cycles))
            self._in.extend(bytes(buf[:got.value]))
            self.received += got.value
            if got.value < goal or goal == 0 or cycles.value >= limit:
                break  # idle or out of cycles, or every byte wanted is in
        del self._out[:sent.value]
        self.sent += sent.value
        self._quiet = quiet.value
        self.cycles += cycles.value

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
                self.received += 1
            await ctx.tick()
            self.cycles += 1
            if self._quiet:
                self._quiet -= 1
            if sent:
                del self._out[0]
                self.sent += 1

    def write(self, data):
        if not self._out:
            self._quiet = self.turnaround
        self._out.extend(bytes(data))

    def read(self, n):
        self._run(n, self.idle_cycles, 1 << 62)
        k = min(n, len(self._in))
        return bytes(self._in.popleft() for _ in range(k))

    def idle(self, cycles):
        """Run ``cycles`` clock cycles (sending what is queued)."""
        self._run(1 << 62, 1 << 62, cycles)

    def settle(self):
        """Send what is queued, then stay quiet until the engine's receiver has timed
        out (after an over-long frame, whose end it skips to)."""
        if self._out:
            self._run(1 << 62, 1, len(self._out) * self.idle_cycles)
        self.idle(2 * self.engine.timeout + 16)

    def discard_input(self):
        self._in.clear()

    def close(self):
        if self.simulator == "verilator":
            if self._handle:
                self._so.qpf_free(self._handle)
                self._handle = None
            return
        if self._vcd is not None:
            self._vcd.__exit__(None, None, None)
            self._vcd = None
