"""golden/fixed/ops.py: one table of the dataflow's operations, read by every
implementation, and every operation exercised by the lanes the bit-exact tests run."""
from golden.fixed import dataflow
from golden.fixed.lane import build_lane
from golden.fixed.ops import CHAINABLE, COMBINATIONAL, OPS, SATURATING, Op


def test_every_operation_has_its_row():
    assert set(OPS) == set(Op)
    assert all(OPS[op].arity in (0, 1, 2, 3) for op in Op)
    assert not COMBINATIONAL & CHAINABLE  # a chain slot is a register's worth of logic
    assert not COMBINATIONAL & SATURATING


def test_the_numpy_evaluator_knows_every_operation():
    assert set(dataflow._EVAL) == set(Op) - {Op.INPUT, Op.CONST}


def test_each_operation_takes_its_arity_of_operands():
    for graph in (build_lane(general=False), build_lane()):
        for n in graph.nodes:
            assert len(n.args) == n.op.info.arity, n


def test_the_bisection_lane_uses_every_operation():
    """So its bit-exact tests (NumPy, Numba, both simulators) cover each one."""
    assert {n.op for n in build_lane().nodes} == set(Op)
