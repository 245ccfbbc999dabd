"""The HDL's timing of a dataflow graph: each operation's latency and the cycle at which
its register holds its value (as soon as possible), so ``hdl.lane`` can delay operands
to meet. The graph's values are ``golden.fixed.dataflow``'s; only the timing is here."""
from golden.fixed.dataflow import div_quotient_bits, sqrt_root_bits

COMBINATIONAL = ("shr", "eqk", "and", "or", "not")  # wiring and single gates


def latency(node, digits=1, deep=False):
    """Clock cycles an operation takes in the HDL (0: combinational, else its output
    is a register); dividers and square roots resolve ``digits`` result bits a stage.
    ``deep``: sums and products get a register before their round/saturate, and a
    product is split into 18 x 18 partial products, each with its own operand
    registers and two product registers (placement: the multipliers sit in rows across
    the die, so the nets to and from them get a cycle each)."""
    if node.op in ("input", "const") or node.op in COMBINATIONAL:
        return 0
    if node.op == "mul":
        if not deep:
            return 2  # registered product, then round/saturate
        a, b = (x.fmt.width for x in node.args)
        # operands, partials, their copies, the adder tree, cast
        return 3 + (mul_chunks(a) * mul_chunks(b) - 1).bit_length() + 1
    if node.op in ("add", "sub"):
        return 2 if deep else 1
    if node.op == "sqrt":
        return -(-sqrt_root_bits(node) // digits) + 1
    if node.op == "div":
        return -(-div_quotient_bits(node) // digits) + 2
    return 1


def mul_chunks(width):
    """18 x 18 tiles a signed operand takes: 17-bit unsigned chunks, the top one signed."""
    return 1 + max(0, -(-(width - 18) // 17))


def schedule(graph, digits=1, deep=False):
    """Cycle at which each node's register holds its value (inputs: 0; the
    measurement's inputs and constants: None, they are always there)."""
    t = {}
    for n in graph.nodes:
        if n.op == "const" or (n.op == "input" and n.attrs["scope"] == "meas"):
            t[n.index] = None
        elif n.op == "input":
            t[n.index] = 0
        else:
            start = max([t[a.index] for a in n.args if t[a.index] is not None], default=0)
            t[n.index] = start + latency(n, digits, deep)
    return t
