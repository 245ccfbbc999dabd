"""The likelihood backends by name: the one factory the command line, ``make sim`` and
the Python API build them with (``golden.model.backend.LikelihoodBackend``)."""
from golden.fixed.host import DatapathInputError, check_noise
from golden.fixed.lane import general_objects
from golden.model.backend import FloatModel

__all__ = ["BACKENDS", "UsageError", "make_backend"]

BACKENDS = ("float", "fixed", "rtl", "board")


class UsageError(ValueError):
    """A request the command line cannot serve (named in the message)."""


def make_backend(name, prior, lanes=1, vcd=None, port=None, baud=115200, simulator=None, stall=0.0,
                 lane=None):
    """The likelihood backend ``name`` for ``prior``'s kinds and noise model: the float
    model, the bit-accurate model (``fixed``), the simulated datapath (``rtl``: the
    bisection lane only if the prior has a general quadric; ``simulator`` verilator, the
    default, or amaranth; ``lane`` the lane's ``digits`` and ``deep``, default
    ``RtlModel``'s, ``hdl.top.BOARD_LANE`` the board's; ``stall``, a share of cycles with the
    output not ready), or a board (``hdl.top``; its lane must be the one the host builds)
    on a serial port or, with ``simulator``, the board's whole engine simulated behind
    its UART at ``baud``. Raises :class:`UsageError` for what the user can change."""
    if name not in BACKENDS:
        raise UsageError(f"unknown backend {name!r}; available: {', '.join(BACKENDS)}")
    if (lanes != 1 or vcd) and name != "rtl":
        raise UsageError("--lanes and --vcd apply to the rtl backend only")
    if simulator is not None and name not in ("rtl", "board"):
        raise UsageError("--simulator applies to the rtl and board backends only")
    if name == "board" and (port is None) == (simulator is None):
        raise UsageError("the board backend needs --port (a real board) or --simulator "
                         "(the board's engine simulated), not both")
    if port is not None and name != "board":
        raise UsageError("--port is only used by the board backend")
    if not isinstance(lanes, int) or lanes < 1:
        raise UsageError(f"--lanes must be a positive integer, not {lanes!r}")
    if vcd and (simulator or "verilator") == "verilator":
        raise UsageError("--vcd needs --simulator amaranth (the Verilator build writes no waveforms)")
    if name == "float":
        return FloatModel()
    general = bool(general_objects(prior))
    try:
        check_noise(prior.noise)
    except DatapathInputError as e:
        raise UsageError(f"{name} backend: {e}") from None
    if name == "fixed":  # the closed forms alone give the same numbers, faster
        from golden.fixed.model import FixedModel
        return FixedModel(prior.noise, general=general)
    if name == "board" and port is not None:
        from .driver import Driver, SerialTransport
        return _carrying(Driver(SerialTransport(port, baud), noise=prior.noise), prior)
    from sim.harness import HarnessError
    from sim.verilator import ToolMissing
    try:
        if name == "board":
            return _simulated_board(prior, simulator, baud)
        from sim.harness import RtlModel
        return RtlModel(prior.noise, general=general, lanes=lanes, vcd=vcd, stall=stall,
                        simulator=simulator or "verilator", **(lane or {}))
    except (ToolMissing, HarnessError) as e:  # the user's to fix (a failed build is not)
        raise UsageError(str(e)) from None


def _simulated_board(prior, simulator, baud):
    """The ULX3S-85F's engine (``hdl.top.board_engine``, its closed-form lane) in a
    simulator behind its UART pair at ``baud``, through the ``Driver`` (which loads the
    prior's noise model). One lane, where the bitstream has ``hdl.top.DEFAULT_LANES``:
    the results are the same bit for bit (tests/test_top.py), the simulation half the
    size."""
    from golden.fixed.lane import build_lane
    from hdl.board import load_board
    from hdl.top import board_engine
    from sim.transport import SimTransport

    from .driver import Driver
    engine, divisor = board_engine(load_board("ulx3s-85f"), graph=build_lane(general=False), baud=baud)
    transport = SimTransport(engine, uart_divisor=divisor, simulator=simulator)
    return _carrying(Driver(transport, noise=prior.noise), prior)


def _carrying(board, prior):
    """``board`` if its lane carries every kind of ``prior``, else a UsageError naming them."""
    from .driver import LinkError
    try:
        board.check_kinds(prior)
    except LinkError as e:
        board.close()
        raise UsageError(str(e)) from None
    return board
