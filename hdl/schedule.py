"""The HDL's timing of a dataflow graph: each operation's latency and the cycle at which
its register holds its value (as soon as possible), so ``hdl.lane`` can delay operands
to meet. The graph's values are ``golden.fixed.dataflow``'s; only the timing is here."""
from typing import NamedTuple

from golden.fixed.dataflow import div_quotient_bits, sqrt_root_bits
from golden.fixed.ops import CHAINABLE, COMBINATIONAL, Op


def combinational(node):
    """Whether a node is wiring or a single gate (latency 0, no chain slot): the
    ``COMBINATIONAL`` operations (``golden.fixed.ops``), and a ``scale`` built as
    fitting that only shifts left (no clamp, no rounding: its bits, moved)."""
    if node.op in COMBINATIONAL:
        return True
    return (node.op is Op.SCALE and node.attrs.get("fits", False)
            and node.args[0].fmt.frac - node.attrs["k"] <= node.fmt.frac)


def latency(node, digits=1, deep=False):
    """Clock cycles an operation takes in the HDL (0: combinational, else its output
    is a register); dividers and square roots resolve ``digits`` result bits a stage.
    ``deep``: sums and products get a register before their round/saturate, and a
    product is split into 18 x 18 partial products, each with its own operand
    registers and two product registers (placement: the multipliers sit in rows across
    the die, so the nets to and from them get a cycle each)."""
    if node.op in (Op.INPUT, Op.CONST) or combinational(node):
        return 0
    if node.op is Op.MUL:
        if not deep:
            return 2  # registered product, then round/saturate
        a, b = (operand_bits(x.fmt) for x in node.args)
        # operands, partials, their copies, the adder tree, cast
        return 3 + (mul_chunks(a) * mul_chunks(b) - 1).bit_length() + 1
    if node.op in (Op.ADD, Op.SUB):
        return 2 if deep else 1
    if node.op is Op.SQRT:
        return -(-sqrt_root_bits(node) // digits) + 1
    if node.op is Op.DIV:
        return -(-div_quotient_bits(node) // digits) + 2
    return 1


def mul_chunks(width):
    """18 x 18 tiles a signed operand takes: 17-bit unsigned chunks, the top one signed."""
    return 1 + max(0, -(-(width - 18) // 17))


def operand_bits(fmt):
    """A product operand's width as a multiplier takes it: signed, so an unsigned one
    gets a zero bit on top."""
    return fmt.width + (not fmt.signed)


def wider_first(node):
    """A product's operand positions, the one with more 18 x 18 chunks first (a shared
    multiplier's operand order; ``tiling``'s)."""
    a, b = (mul_chunks(operand_bits(x.fmt)) for x in node.args)
    return (1, 0) if a < b else (0, 1)


class Timing(NamedTuple):
    """A graph's schedule: ``time`` (node index -> the cycle its value is there; None
    for the measurement's inputs and constants, always there), ``lat`` (the cycles its
    operation takes: it reads its operands at ``time - lat``), ``tile`` (a product's
    multiplier, shared with the other products of its group: (group, members, slot),
    slot = the cycle it reads its operands, modulo ii)."""
    time: dict
    lat: dict
    tile: dict


def schedule(graph, digits=1, deep=False, chain=0, ii=1):
    """The graph's ``Timing``, each operation as soon as possible.

    ``chain``: up to this many ``CHAINABLE`` operations in series between registers
    (operation chaining: the ones before the last are combinational, latency 0; with
    ``deep``, the last is one register, not deep's sum and saturate pair), so a run of
    narrow additions, casts and muxes, like a bisection step, shares its registers; the
    ``COMBINATIONAL`` wiring passes the chain on, and any other operation reads
    registered operands. 0: every chainable operation has its own register
    (``latency``).

    ``ii``: the initiation interval, a particle every ``ii`` cycles; up to ``ii``
    products of the same tiling share one multiplier, each reading its operands at a
    different cycle modulo ``ii`` (a product waits up to ``ii - 1`` cycles for a free one)."""
    if not isinstance(chain, int) or chain < 0:
        raise ValueError(f"chain must be a non-negative integer, not {chain!r}")
    if not isinstance(ii, int) or ii < 1:
        raise ValueError(f"ii must be a positive integer, not {ii!r}")
    t, lat, depth = {}, {}, {}  # depth: chained operations since the last register
    groups = []  # [tiling key, {start modulo ii: node index}]
    for n in graph.nodes:
        if n.op is Op.CONST or (n.op is Op.INPUT and n.attrs["scope"] == "meas"):
            t[n.index], lat[n.index], depth[n.index] = None, 0, 0
            continue
        if n.op is Op.INPUT:
            t[n.index], lat[n.index], depth[n.index] = 0, 0, 0
            continue
        start = max([t[a.index] for a in n.args if t[a.index] is not None], default=0)
        # the chain so far at start (operands from earlier cycles come from registers)
        d = max([depth[a.index] for a in n.args if t[a.index] == start], default=0)
        if combinational(n):
            lat[n.index], depth[n.index] = 0, d
        elif chain and n.op in CHAINABLE:
            lat[n.index] = 0 if d + 1 < chain else 1
            depth[n.index] = d + 1 if d + 1 < chain else 0
        else:
            if d:
                start += 1  # its operands get a register first
            lat[n.index], depth[n.index] = latency(n, digits, deep), 0
            if n.op is Op.MUL and ii > 1:
                start += _join(groups, tiling(n), start, ii, n.index)
        t[n.index] = start + lat[n.index]
    tile = {}
    for g, (_, slots) in enumerate(groups):
        members = tuple(slots[r] for r in sorted(slots))
        for r, i in slots.items():
            tile[i] = (g, members, r)
    return Timing(t, lat, tile)


def tiling(node):
    """A product's multiplier shape: the 18 x 18 tiles of its wider and narrower operand."""
    return tuple(mul_chunks(operand_bits(node.args[k].fmt)) for k in wider_first(node))


def _join(groups, key, start, ii, index):
    """Put product ``index`` on the first multiplier of its tiling with a free phase at
    start + wait (the least wait), or on a new one; returns the wait."""
    for wait in range(ii):
        for key_, slots in groups:
            if key_ == key and (start + wait) % ii not in slots:
                slots[(start + wait) % ii] = index
                return wait
    groups.append((key, {start % ii: index}))
    return 0
