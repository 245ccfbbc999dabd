"""Small helpers shared by the gateware: parameter checks, saturating counters."""

__all__ = ["check_int", "saturating_increment"]


def check_int(name, value, lo, hi=None):
    """Raise TypeError unless ``value`` is an int (not a bool), ValueError unless
    ``lo <= value`` (and ``value <= hi`` when ``hi`` is given); return ``value``."""
    if isinstance(value, bool) or not isinstance(value, int):
        raise TypeError(f"{name} must be an integer, not {value!r}")
    if value < lo or (hi is not None and value > hi):
        bound = f"at least {lo}" if hi is None else f"in [{lo}, {hi}]"
        raise ValueError(f"{name} must be {bound}, not {value}")
    return value


def saturating_increment(m, counter, cond=None):
    """In module ``m``: ``counter`` counts up by one on each clock edge (where ``cond``
    holds, if given) and stays at its top value."""
    top = (1 << len(counter)) - 1
    with m.If((counter != top) if cond is None else (cond & (counter != top))):
        m.d.sync += counter.eq(counter + 1)
