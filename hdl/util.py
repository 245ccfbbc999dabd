"""Small helpers shared by the gateware: parameter checks, saturating counters, copies
of a register to share out its fan-out."""
from amaranth.hdl import Mux, Signal

__all__ = ["check_int", "copies", "saturating_increment"]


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


def copies(m, name, shape, n, value, en=1):
    """``n`` equal registers (all start at 0) taking ``value`` where ``en``, to share
    out its fan-out.  Synthesis merges identical registers, so each also XORs in itself
    and its neighbour (equal: the XOR is 0), which keeps them apart without a select
    net shared by all (a reset or an enable would be one)."""
    regs = [Signal(shape, name=f"{name}{g}", reset_less=True) for g in range(n)]
    for g, r in enumerate(regs):
        new = Mux(en, value, r)
        m.d.sync += r.eq(new if n == 1 else new ^ r ^ regs[(g + 1) % n])
    return regs
