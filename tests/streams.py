"""Simulation helpers for the HDL tests: driving ``lib.stream`` interfaces (Amaranth 0.5
ships no stream helpers), bounded runs, the one ``simulate`` of a design and its benches."""
import pytest
from amaranth.sim import Simulator


async def stream_put(ctx, s, payload):
    """Offer ``payload`` on stream ``s`` until it is transferred."""
    ctx.set(s.valid, 1)
    ctx.set(s.payload, payload)
    await ctx.tick().until(s.ready)
    ctx.set(s.valid, 0)


async def stream_get(ctx, s):
    """Accept one transfer from stream ``s`` and return its payload."""
    ctx.set(s.ready, 1)
    payload, = await ctx.tick().sample(s.payload).until(s.valid)
    ctx.set(s.ready, 0)
    return payload


def run_bounded(sim, max_cycles):
    """``sim.run()``, but fail instead of hanging if the testbenches are not done."""
    for _ in range(4 * max_cycles):  # a 1 us clock takes 2 time steps per cycle
        if not sim.advance():
            return
    pytest.fail(f"simulation not finished after {max_cycles} cycles: hung or lost data")


def simulate(dut, *testbenches, cycles=None, background=(), period=1e-6):
    """Run ``testbenches`` (and the ``background`` ones) on ``dut`` with a clock of
    ``period``: to the end (``cycles`` None), or failing after ``cycles`` cycles when
    they are not done (``run_bounded``)."""
    sim = Simulator(dut)
    if period is not None:
        sim.add_clock(period)
    for bench in testbenches:
        sim.add_testbench(bench)
    for bench in background:
        sim.add_testbench(bench, background=True)
    if cycles is None:
        sim.run()
    else:
        run_bounded(sim, cycles)
