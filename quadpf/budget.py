"""The live budget ``make latency`` judges a stream by, and ``make results`` renders."""

__all__ = ["MAX_MS", "P99_MS", "meets"]

P99_MS, MAX_MS = 10.0, 50.0  # a 100 Hz sample period, and no step later than 50 ms


def meets(fig, p99_ms=P99_MS, max_ms=MAX_MS):
    """Whether a stream's figures (``stats.stream``) are within the budget: the 99th
    percentile latency within ``p99_ms``, none over ``max_ms`` and no step late."""
    return fig["latency_p99_ms"] <= p99_ms and fig["latency_max_ms"] <= max_ms and not fig["late"]
