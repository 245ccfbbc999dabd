"""Stream helpers for the HDL tests (Amaranth 0.5 ships none)."""
import pytest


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
