"""The datapath in Amaranth's cycle-accurate simulator.

``RtlDatapath`` builds ``hdl.lane.Lanes`` for a graph, keeps one simulation alive and
runs batches through it: per batch it sets the measurement registers (the pipeline is
empty between batches), streams the particles ``lanes`` at a time, holds ``o.ready``
low on a random share of the cycles (``stall``) and collects the results in order.
``RtlModel`` is the ``rtl`` backend of the golden filter on top of it.
"""
from dataclasses import dataclass

import numpy as np
from amaranth.sim import Simulator

from golden.fixed.datapath import KIND_NONE, FixedModel
from hdl.lane import Lanes
from hdl.wire import meas_layout, pack_words, particle_layout, result_layout, unpack_words


def start_simulator(dut, testbench, vcd=None):
    """Amaranth's simulator of ``dut`` at a 100 MHz clock with ``testbench``, writing
    ``vcd`` when given: ``(sim, writer)``; close the writer with ``writer.__exit__``."""
    sim = Simulator(dut)
    sim.add_clock(1e-8)
    sim.add_testbench(testbench)
    writer = None
    if vcd:
        writer = sim.write_vcd(str(vcd))
        writer.__enter__()
    return sim, writer


class HarnessError(ValueError):
    """Input the harness cannot run (names what is wrong)."""


class RtlDatapath:
    """A live simulation of ``lanes`` lanes of ``graph``; ``run`` a batch at a time."""

    def __init__(self, graph, lanes=1, stall=0.0, seed=0, vcd=None, digits=2, deep=False):
        if not 0.0 <= stall < 1.0:
            raise HarnessError(f"stall must be in [0, 1), not {stall!r}")
        self.graph, self.lanes, self.stall = graph, lanes, stall
        self.dut = Lanes(graph, lanes, digits, deep)
        self._rng = np.random.default_rng(seed)
        self._p_layout, self._m_layout = particle_layout(graph), meas_layout(graph)
        self._names = list(self._p_layout.members)
        self._r_layout = result_layout(graph)
        self._r_width = self._r_layout.size
        self._r_mask = (1 << self._r_width) - 1
        self._i_bits = self.dut.i.payload.as_value()
        self._o_bits = self.dut.o.payload.as_value()
        self._job = None
        self._closed = self._bench_done = False
        self.cycles = 0  # simulated clock cycles so far
        self.evaluations = 0
        self.sim, self._vcd = start_simulator(self.dut, self._bench, vcd)

    @property
    def latency(self):
        return self.dut.latency

    def close(self):
        """End the testbench (and write out the VCD)."""
        if not self._closed:
            self._closed = True
            for _ in range(8):  # the testbench returns at its next cycle
                if self._bench_done:
                    break
                self.sim.advance()
        if self._vcd is not None:
            self._vcd.__exit__(None, None, None)
            self._vcd = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def _check(self, particle, meas):
        n = None
        for name in self._names:
            if name not in particle:
                raise HarnessError(f"particle input {name!r} is missing")
            v = np.asarray(particle[name])
            if not np.issubdtype(v.dtype, np.integer):
                raise HarnessError(f"particle input {name!r} must be integers, not {v.dtype}")
            if v.ndim != 1 or (n is not None and v.shape[0] != n):
                raise HarnessError(f"particle input {name!r} must have shape ({n or 'N'},), "
                                   f"not {v.shape}")
            n = v.shape[0]
            fmt = self.graph.inputs[name].fmt
            if v.size and (v.min() < fmt.lo or v.max() > fmt.hi):
                raise HarnessError(f"particle input {name!r} has values outside {fmt}")
        for name in self._m_layout.members:
            if name not in meas:
                raise HarnessError(f"measurement input {name!r} is missing")
            fmt = self.graph.inputs[name].fmt
            if not fmt.lo <= int(meas[name]) <= fmt.hi:
                raise HarnessError(f"measurement input {name!r} = {meas[name]} is outside {fmt}")
        return n

    def run(self, particle, meas):
        """Integer registers in (as ``golden.fixed.datapath.prepare_*`` make them); returns
        (ll, r, flags) int arrays (N,) and the cycles the batch took."""
        if self._closed:
            raise HarnessError("the simulation is closed")
        n = self._check(particle, meas)
        if n == 0:
            return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.uint8), 0
        beats = -(-n // self.lanes)
        cols = {k: np.asarray(particle[k], dtype=np.int64) for k in self._names}
        pad = beats * self.lanes - n
        if pad:
            for k in cols:
                fill = KIND_NONE if k == "kind" else 0
                cols[k] = np.concatenate([cols[k], np.full(pad, fill, np.int64)])
        # payloads packed into integers through the wire codec (setting a View field by
        # field is slow): a beat is its lanes' records side by side, lane 0 at bit 0
        packed = pack_words(self._p_layout, cols)
        width = self._p_layout.size
        payloads = [sum(packed[b * self.lanes + j] << (j * width) for j in range(self.lanes))
                    for b in range(beats)]
        job = _Job(payloads, self._m_layout.const({k: int(meas[k]) for k in self._m_layout.members}))
        self._job = job
        start = self.cycles
        limit = 4 * (beats + self.latency) / (1.0 - self.stall) + 1000
        while not job.done:
            self.sim.advance()
            if self.cycles - start > limit:
                raise RuntimeError(f"the datapath stalled: {len(job.results)} of {beats} results "
                                   f"after {self.cycles - start} cycles")
        self._job = None
        words = [(w >> (j * self._r_width)) & self._r_mask for w in job.results for j in range(self.lanes)]
        out = unpack_words(self._r_layout, words[:n])
        ll, rr, fl = out["ll"], out["r"], out["flags"].astype(np.uint8)
        self.evaluations += n
        return ll, rr, fl, self.cycles - start

    async def _bench(self, ctx):
        dut = self.dut
        while not self._closed:
            job = self._job
            if job is None or job.done:
                ctx.set(dut.i.valid, 0)
                ctx.set(dut.o.ready, 0)
                await ctx.tick()
                self.cycles += 1
                continue
            if not job.started:
                ctx.set(dut.meas, job.meas)
                job.started = True
            ready = bool(self._rng.random() >= self.stall)
            ctx.set(dut.o.ready, ready)
            sending = job.sent < len(job.payloads)
            ctx.set(dut.i.valid, sending)
            if sending:
                ctx.set(self._i_bits, job.payloads[job.sent])
            accepted = sending and ctx.get(dut.i.ready)
            if ready and ctx.get(dut.o.valid):
                job.results.append(ctx.get(self._o_bits))
            await ctx.tick()
            self.cycles += 1
            if accepted:
                job.sent += 1
        self._bench_done = True


class _Job:
    def __init__(self, payloads, meas):
        self.payloads, self.meas = payloads, meas
        self.sent, self.results, self.started = 0, [], False

    @property
    def done(self):
        return len(self.results) == len(self.payloads)


@dataclass
class RtlModel(FixedModel):
    """The ``rtl`` backend: ``FixedModel``'s host side, the simulated datapath's numbers."""
    lanes: int = 1
    stall: float = 0.0
    vcd: str = None
    name = "rtl"

    def __post_init__(self):
        super().__post_init__()
        self.rtl = RtlDatapath(self.graph, self.lanes, self.stall, vcd=self.vcd)

    def evaluate_regs(self, particle, meas_regs):
        ll, r, flags, _ = self.rtl.run(particle, meas_regs)
        return ll, r, flags
