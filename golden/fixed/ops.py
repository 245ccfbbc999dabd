"""The dataflow graph's operations: one enum, one table of their properties.

The NumPy evaluator (``dataflow``, a table keyed by ``Op`` that a test checks is
complete), the Numba kernel (``compiled``), the HDL's schedule (``hdl.schedule``) and
its pipeline builder (``hdl.lane``) all dispatch on :class:`Op` and read these
properties, so what an operation is (its operands, whether it saturates, chains or is
wiring) is said in one place. The bisection lane uses every operation, so the bit-exact
tests of the lanes exercise each one in every implementation.
"""
import enum
from typing import NamedTuple


class OpInfo(NamedTuple):
    """What the implementations need to know of an operation."""
    arity: int
    saturating: bool     # its result can leave its format: a clamp and an overflow bit
    combinational: bool  # wiring or a single gate in the HDL: latency 0, no chain slot
    chainable: bool      # a carry chain or a LUT level: hdl.schedule may chain it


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


OPS = {  # arity, saturating, combinational, chainable (dataflow's docstring has the semantics)
    Op.INPUT: OpInfo(0, False, False, False),
    Op.CONST: OpInfo(0, False, False, False),
    Op.ADD: OpInfo(2, True, False, True),
    Op.SUB: OpInfo(2, True, False, True),
    Op.MUL: OpInfo(2, True, False, False),
    Op.CAST: OpInfo(1, True, False, True),
    Op.SHR: OpInfo(1, False, True, False),
    Op.SCALE: OpInfo(1, True, False, True),
    Op.SHL: OpInfo(2, False, False, False),
    Op.WIRE: OpInfo(1, False, True, False),
    Op.DIV: OpInfo(2, True, False, False),
    Op.SQRT: OpInfo(1, True, False, False),
    Op.MUX: OpInfo(3, False, False, True),
    Op.LT: OpInfo(2, False, False, True),
    Op.EQK: OpInfo(1, False, True, False),
    Op.AND: OpInfo(2, False, True, False),
    Op.OR: OpInfo(2, False, True, False),
    Op.NOT: OpInfo(1, False, True, False),
    Op.LUT: OpInfo(1, False, False, False),
}

SATURATING = frozenset(op for op, i in OPS.items() if i.saturating)
COMBINATIONAL = frozenset(op for op, i in OPS.items() if i.combinational)
CHAINABLE = frozenset(op for op, i in OPS.items() if i.chainable)
