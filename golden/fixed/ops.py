"""The dataflow graph's operations: one enum, one table of their properties.

The NumPy evaluator (``dataflow``), the Numba kernel (``compiled``), the HDL's schedule
(``hdl.schedule``) and its pipeline builder (``hdl.lane``) all dispatch on :class:`Op`
and read these properties, so an operation is added or changed in one place; each of
the four implementations keeps a table keyed by ``Op`` whose completeness a test checks.
"""
import enum
from typing import NamedTuple


class OpInfo(NamedTuple):
    """What the implementations need to know of an operation."""
    arity: int
    saturating: bool     # its result can leave its format: a clamp and an overflow bit
    combinational: bool  # wiring or a single gate in the HDL: latency 0, no chain slot
    chainable: bool      # a carry chain or a LUT level: hdl.schedule may chain it
    summary: str


class Op(enum.Enum):
    """A dataflow operation; its value is the name the graph id hashes (``hdl.wire``)."""
    INPUT = "input"
    CONST = "const"
    ADD = "add"
    SUB = "sub"
    MUL = "mul"
    CAST = "cast"
    SHR = "shr"
    SCALE = "scale"
    SHL = "shl"
    WIRE = "wire"
    DIV = "div"
    SQRT = "sqrt"
    MUX = "mux"
    LT = "lt"
    EQK = "eqk"
    AND = "and"
    OR = "or"
    NOT = "not"
    LUT = "lut"

    @property
    def info(self) -> OpInfo:
        """This operation's row of ``OPS``."""
        return OPS[self]

    def __str__(self):
        return self.value


OPS = {
    Op.INPUT: OpInfo(0, False, False, False, "a particle or measurement register"),
    Op.CONST: OpInfo(0, False, False, False, "a constant"),
    Op.ADD: OpInfo(2, True, False, True, "exact sum at the finer fraction, then cast"),
    Op.SUB: OpInfo(2, True, False, True, "exact difference at the finer fraction, then cast"),
    Op.MUL: OpInfo(2, True, False, False, "exact product, then cast"),
    Op.CAST: OpInfo(1, True, False, True, "to another format: round half up, saturate"),
    Op.SHR: OpInfo(1, False, True, False, "arithmetic right shift by a constant"),
    Op.SCALE: OpInfo(1, True, False, True, "times 2**k, cast (a block exponent's shift)"),
    Op.SHL: OpInfo(2, False, False, False, "exact left shift by an unsigned node"),
    Op.WIRE: OpInfo(1, False, True, False, "times 2**k in a format that holds it: the same bits"),
    Op.DIV: OpInfo(2, True, False, False, "truncated quotient, saturated"),
    Op.SQRT: OpInfo(1, True, False, False, "floor of the square root"),
    Op.MUX: OpInfo(3, False, False, True, "sel ? a : b"),
    Op.LT: OpInfo(2, False, False, True, "a < b, one bit"),
    Op.EQK: OpInfo(1, False, True, False, "a == constant, one bit"),
    Op.AND: OpInfo(2, False, True, False, "one-bit and"),
    Op.OR: OpInfo(2, False, True, False, "one-bit or"),
    Op.NOT: OpInfo(1, False, True, False, "one-bit not"),
    Op.LUT: OpInfo(1, False, False, False, "a table indexed by the input rounded to a step"),
}

SATURATING = frozenset(op for op, i in OPS.items() if i.saturating)
COMBINATIONAL = frozenset(op for op, i in OPS.items() if i.combinational)
CHAINABLE = frozenset(op for op, i in OPS.items() if i.chainable)
