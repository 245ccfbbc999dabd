"""The datapath in a cycle-accurate simulator: Amaranth's or Verilator.

``RtlDatapath`` builds ``hdl.lane.Lanes`` for a graph, keeps one simulation alive and
runs batches through it: per batch it sets the measurement registers (the pipeline is
empty between batches), streams the particles ``lanes`` at a time, holds ``o.ready``
low on a random share of the cycles (``stall``) and collects the results in order.
With ``simulator="verilator"`` the same clock loop runs in C++ (``cpp/lane.cpp``) on
the Verilog that yosys writes (``sim.verilator``); the ready bits come from the same
random stream, so both simulators take the same cycles and give the same results.
``RtlModel`` is the ``rtl`` backend of the golden filter on top of it.
"""
import ctypes
import time
from dataclasses import dataclass

import numpy as np
from amaranth.lib import data
from amaranth.sim import Simulator

from golden.fixed.lane import KIND_NONE
from golden.fixed.model import FixedModel
from hdl.lane import Lanes
from hdl.wire import (
    graph_id,
    meas_layout,
    pack_records,
    pack_words,
    particle_layout,
    record_bytes,
    result_layout,
    unpack_records,
    unpack_words,
)

from . import verilator as V

SIMULATORS = ("verilator", "amaranth")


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


def check_simulator(simulator, vcd=None):
    """A HarnessError unless ``simulator`` is known and can write the ``vcd`` asked for."""
    if simulator not in SIMULATORS:
        raise HarnessError(f"unknown simulator {simulator!r}; available: {', '.join(SIMULATORS)}")
    if vcd and simulator != "amaranth":
        raise HarnessError("a VCD is written by the amaranth simulator only")


def graph_key(graph):
    """What of a lane graph decides its Verilog: its id and the outputs' overflow floors."""
    return hex(graph_id(graph)), sorted(graph.overflow_floor.items())


def beat_layout(layout, lanes):
    """A beat of ``lanes`` records side by side, lane 0 at bit 0, as one flat layout
    (the wire codec packs it): field ``name`` of lane j is ``f"{name}.{j}"``."""
    layout = data.Layout.cast(layout)
    fields = {f"{name}.{j}": data.Field(f.shape, j * layout.size + f.offset)
              for j in range(lanes) for name, f in layout}
    return data.FlexibleLayout(lanes * layout.size, fields)


class RtlDatapath:
    """A live simulation of ``lanes`` lanes of ``graph``; ``run`` a batch at a time.

    ``simulator``: ``"amaranth"`` (Amaranth's Python simulator, with an optional VCD)
    or ``"verilator"`` (compiled; built once per design and cached, ``sim.verilator``)."""

    def __init__(self, graph, lanes=1, stall=0.0, seed=0, vcd=None, digits=2, deep=False,
                 simulator="amaranth", tables=None, chain=0, ii=1):
        if not 0.0 <= stall < 1.0:
            raise HarnessError(f"stall must be in [0, 1), not {stall!r}")
        check_simulator(simulator, vcd)
        self.graph, self.lanes, self.stall, self.simulator = graph, lanes, stall, simulator
        self.dut = Lanes(graph, lanes, digits, deep, chain, ii)
        self._rng = np.random.default_rng(seed)
        self._p_layout, self._m_layout = particle_layout(graph), meas_layout(graph)
        self._names = list(self._p_layout.members)
        self._r_layout = result_layout(graph)
        self._r_width = self._r_layout.size
        self._r_mask = (1 << self._r_width) - 1
        self._closed = self._bench_done = False
        self.cycles = self._bench_cycles = 0  # simulated clock cycles so far (batches')
        self.evaluations = 0
        self.seconds = 0.0  # wall time in the batches (the clock loop and the packing)
        if simulator == "verilator":
            self._start_verilator()
        else:
            self._i_bits = self.dut.i.payload.as_value()
            self._o_bits = self.dut.o.payload.as_value()
            self._job = None
            self.sim, self._vcd = start_simulator(self.dut, self._bench, vcd)
        for name, values in (tables or {}).items():
            self.load_table(name, values)

    @property
    def latency(self):
        return self.dut.latency

    def load_table(self, name, values):
        """Write the loadable table ``name``'s contents (int array) into every lane, one
        entry a cycle, between batches (its cycles are not a batch's)."""
        if self._closed:
            raise HarnessError("the simulation is closed")
        try:
            index, = self.graph.check_tables({name: values})
        except ValueError as e:
            raise HarnessError(str(e)) from None
        v = np.asarray(values, dtype=np.int64)
        raw = (v & ((1 << self.graph.nodes[index].fmt.width) - 1)).astype(np.uint32)
        if self.simulator == "verilator":
            raw = np.ascontiguousarray(raw)
            if self._so.qpf_table(self._handle, raw.ctypes.data, raw.size) != 0:
                raise HarnessError("this design has no table port")
            return
        job = _TableJob([int(x) for x in v])  # (the port is signed)
        self._job = job
        while not job.finished:
            self.sim.advance()
        self._job = None

    def close(self):
        """End the simulation (and write out the VCD)."""
        if self.simulator == "verilator":
            if not self._closed and self._handle:
                self._so.qpf_free(self._handle)
                self._handle = None
            self._closed = True
            return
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
        """Integer registers in (as ``golden.fixed.host.prepare_*`` make them); returns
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
        limit = int(4 * (beats * self.dut.ii + self.latency) / (1.0 - self.stall) + 1000)
        run = self._run_verilator if self.simulator == "verilator" else self._run_amaranth
        t0 = time.perf_counter()
        out, cycles = run(cols, meas, beats, limit)
        self.seconds += time.perf_counter() - t0
        out = {k: v[:n] for k, v in out.items()}
        self.cycles += cycles
        self.evaluations += n
        return out["ll"], out["r"], out["flags"].astype(np.uint8), cycles

    # -- Amaranth's simulator: the testbench below runs the clock loop ---------------------
    def _run_amaranth(self, cols, meas, beats, limit):
        # payloads packed into integers through the wire codec (setting a View field by
        # field is slow): a beat is its lanes' records side by side, lane 0 at bit 0
        packed = pack_words(self._p_layout, cols)
        width = self._p_layout.size
        payloads = [sum(packed[b * self.lanes + j] << (j * width) for j in range(self.lanes))
                    for b in range(beats)]
        job = _Job(payloads, self._m_layout.const({k: int(meas[k]) for k in self._m_layout.members}))
        self._job = job
        start = self._bench_cycles = self.cycles
        while not job.finished:  # through the tick that takes the last result
            self.sim.advance()
            if not job.finished and self._bench_cycles - start > limit:
                raise RuntimeError(f"the datapath stalled: {len(job.results)} of {beats} results "
                                   f"after {self._bench_cycles - start} cycles")
        self._job = None
        words = [(w >> (j * self._r_width)) & self._r_mask for w in job.results for j in range(self.lanes)]
        return unpack_words(self._r_layout, words), self._bench_cycles - start

    async def _bench(self, ctx):
        dut = self.dut
        while not self._closed:
            job = self._job
            if isinstance(job, _TableJob):
                if not job.finished:
                    ctx.set(dut.i.valid, 0)
                    ctx.set(dut.o.ready, 0)
                    ctx.set(dut.table.addr, job.sent)
                    ctx.set(dut.table.data, job.values[job.sent])
                    ctx.set(dut.table.en, 1)
                    await ctx.tick()
                    self._bench_cycles += 1
                    job.sent += 1
                    if job.sent == len(job.values):
                        ctx.set(dut.table.en, 0)
                        job.finished = True
                    continue
                job = None
            if job is None or job.done:
                ctx.set(dut.i.valid, 0)
                ctx.set(dut.o.ready, 0)
                await ctx.tick()
                self._bench_cycles += 1
                continue
            if not job.started:
                ctx.set(dut.meas, job.meas)
                job.started = True
            ready = bool(self._rng.random() >= self.stall) if self.stall else True
            ctx.set(dut.o.ready, ready)
            sending = job.sent < len(job.payloads)
            ctx.set(dut.i.valid, sending)
            if sending:
                ctx.set(self._i_bits, job.payloads[job.sent])
            accepted = sending and ctx.get(dut.i.ready)
            if ready and ctx.get(dut.o.valid):
                job.results.append(ctx.get(self._o_bits))
            await ctx.tick()
            self._bench_cycles += 1
            if accepted:
                job.sent += 1
            job.finished = job.done
        self._bench_done = True

    # -- Verilator: cpp/lane.cpp runs the same loop ---------------------------------------
    def _start_verilator(self):
        flat = V.FlatLane(self.dut)
        key = ("lane", *graph_key(self.graph), self.lanes, *self.dut.timing_options)
        self._so = V.load(V.build(flat, flat.ports, "lane", key, flat.defines))
        self._words = flat.defines
        self._beat_in = beat_layout(self._p_layout, self.lanes)
        self._beat_out = beat_layout(self._r_layout, self.lanes)
        self._ready = np.zeros(0, np.uint8)  # drawn ready bits not used yet
        self._handle = self._so.qpf_new()

    def _words_of(self, layout, cols, nwords):
        raw = pack_records(layout, cols)
        nb = record_bytes(layout)
        rows = len(raw) // nb
        buf = np.zeros((rows, 4 * nwords), np.uint8)
        buf[:, :nb] = np.frombuffer(raw, np.uint8).reshape(rows, nb)
        return buf.view(np.uint32)

    def _run_verilator(self, cols, meas, beats, limit):
        L = self.lanes
        beat_cols = {f"{k}.{j}": v[j::L] for k, v in cols.items() for j in range(L)}
        words_in = np.ascontiguousarray(self._words_of(self._beat_in, beat_cols, self._words["IN_WORDS"]))
        mvals = {k: int(meas[k]) for k in self._m_layout.members}
        words_m = np.ascontiguousarray(self._words_of(self._m_layout, mvals, self._words["MEAS_WORDS"]))
        nwo = self._words["OUT_WORDS"]
        words_out = np.zeros((beats, nwo), np.uint32)
        if self.stall and self._ready.size < limit:  # the same draws as the testbench's
            more = (self._rng.random(limit) >= self.stall).astype(np.uint8)
            self._ready = np.concatenate([self._ready, more])
        ready = self._ready if self.stall else None
        cycles, used = ctypes.c_int64(0), ctypes.c_int64(0)
        rc = self._so.qpf_run(self._handle, words_m.ctypes.data, words_in.ctypes.data, beats,
                              words_out.ctypes.data, None if ready is None else ready.ctypes.data,
                              0 if ready is None else ready.size, limit, ctypes.byref(cycles),
                              ctypes.byref(used))
        if ready is not None:
            self._ready = self._ready[used.value:]
        if rc != 0:
            raise RuntimeError(f"the datapath stalled: not every result of {beats} beats after "
                               f"{cycles.value} cycles")
        nb = record_bytes(self._beat_out)
        raw = words_out.view(np.uint8).reshape(beats, 4 * nwo)[:, :nb].tobytes()
        got = unpack_records(self._beat_out, raw, beats)
        out = {k: np.stack([got[f"{k}.{j}"] for j in range(L)], axis=1).reshape(-1)
               for k in self._r_layout.members}
        return out, cycles.value


class _TableJob:
    def __init__(self, values):
        self.values, self.sent, self.finished = values, 0, False


class _Job:
    def __init__(self, payloads, meas):
        self.payloads, self.meas = payloads, meas
        self.sent, self.results, self.started, self.finished = 0, [], False, False

    @property
    def done(self):
        return len(self.results) == len(self.payloads)


@dataclass
class RtlModel(FixedModel):
    """The ``rtl`` backend: ``FixedModel``'s host side, the simulated datapath's numbers."""
    lanes: int = 1
    stall: float = 0.0
    vcd: str = None
    simulator: str = "verilator"
    digits: int = 2
    deep: bool = False
    name = "rtl"

    def __post_init__(self):
        super().__post_init__()
        self.rtl = RtlDatapath(self.graph, self.lanes, self.stall, vcd=self.vcd, digits=self.digits,
                               deep=self.deep, simulator=self.simulator, tables=self.tables)

    def evaluate_regs(self, particle, meas_regs):
        ll, r, flags, _ = self.rtl.run(particle, meas_regs)
        return ll, r, flags

    def counters(self):
        """The simulation's figures so far: the datapath's latency, the clock cycles and
        the evaluations simulated, and the wall seconds in its batches."""
        return {"latency": self.rtl.latency, "initiation_interval": self.rtl.dut.ii, "cycles": self.rtl.cycles,
                "evaluations": self.rtl.evaluations, "seconds": self.rtl.seconds}

    def close(self):
        """End the simulation (and write out its VCD)."""
        self.rtl.close()
