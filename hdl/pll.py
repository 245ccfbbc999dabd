"""Board clocking: the ``sync`` clock domain at a target frequency from the oscillator.

:class:`PLLDomain` takes the board oscillator (an amaranth-boards clock resource),
multiplies it to the target frequency with the FPGA's PLL, drives the domain's clock
from the PLL output (a global clock net), and holds the domain in reset until the PLL
has been locked for a short power-on delay.  It also gives the toolchain the clock's
frequency (``platform.add_clock_constraint`` on the kept wire ``<domain>_clk``), so
nextpnr checks timing against what the PLL actually makes.

The PLL dividers are computed here, in Python, with exact rational arithmetic, by the
same search as the reference tools (``ecppll`` of Project Trellis, ``icepll`` of
IceStorm; both ship as ``yowasp-ecppll`` / ``yowasp-icepll``): elaboration then needs
no tool and no subprocess, and ``tests/test_build.py`` checks the dividers against
the tools' (they agree but where ``ecppll``'s float32 rounding picks another VCO for
the same output).  Supported primitives:

===================  ======  ==============================================================
``pll``              family  input
===================  ======  ==============================================================
``"EHXPLLL"``        ECP5    the oscillator pin through an input buffer into ``CLKI``
``"SB_PLL40_PAD"``   iCE40   the oscillator pin itself (it must be the PLL's pad)
``"SB_PLL40_CORE"``  iCE40   the oscillator pin through an input buffer into ``REFERENCECLK``
``"none"``           any     no PLL: the domain runs at the oscillator frequency
===================  ======  ==============================================================
"""
import functools
import math
from dataclasses import dataclass
from fractions import Fraction

from amaranth.hdl import ClockDomain, ClockSignal, Const, Instance, Module, ResetSignal, Signal
from amaranth.lib import io, wiring
from amaranth.lib.cdc import ResetSynchronizer
from amaranth.lib.wiring import Out

__all__ = ["PLL_KINDS", "PLLError", "EcpPllConfig", "Ice40PllConfig", "NoPllConfig",
           "ecp5_pll_config", "ice40_pll_config", "pll_config", "PLLDomain"]

#: The ``pll`` choices and the FPGA family each one belongs to (``None``: any).
PLL_KINDS = {"EHXPLLL": "ecp5", "SB_PLL40_PAD": "ice40", "SB_PLL40_CORE": "ice40",
             "none": None}


class PLLError(ValueError):
    """No PLL configuration produces the requested frequency closely enough."""


def _mhz(hz):
    return f"{float(hz) / 1e6:.6g} MHz"


@dataclass(frozen=True)
class EcpPllConfig:
    """ECP5 EHXPLLL dividers with ``CLKOP`` fed back to ``CLKFB``.

    ``f_pfd = f_in / clki_div``; ``f_out = f_pfd * clkfb_div``;
    ``f_vco = f_out * clkop_div``.  Frequencies are exact ``Fraction`` s in Hz.
    """
    f_in: Fraction
    clki_div: int
    clkfb_div: int
    clkop_div: int

    kind = "EHXPLLL"

    @property
    def f_pfd(self):
        return self.f_in / self.clki_div

    @property
    def f_out(self):
        return self.f_pfd * self.clkfb_div

    @property
    def f_vco(self):
        return self.f_out * self.clkop_div

    @property
    def clkop_cphase(self):
        """``CLKOP_DIV - 1``: zero phase shift (the Lattice/LiteX convention).

        ``ecppll`` writes a half-period shift instead; with ``CLKOP`` as the feedback
        the choice only moves ``CLKOP``'s phase against the oscillator, which nothing
        here relies on.
        """
        return self.clkop_div - 1

    def describe(self):
        return (f"EHXPLLL {_mhz(self.f_in)} / {self.clki_div} * {self.clkfb_div} = "
                f"{_mhz(self.f_out)} (VCO {_mhz(self.f_vco)}, CLKOP_DIV {self.clkop_div})")


@dataclass(frozen=True)
class Ice40PllConfig:
    """iCE40 SB_PLL40_* dividers in SIMPLE feedback mode.

    ``f_pfd = f_in / (divr + 1)``; ``f_vco = f_pfd * (divf + 1)``;
    ``f_out = f_vco / 2**divq``.  Frequencies are exact ``Fraction`` s in Hz.
    """
    f_in: Fraction
    divr: int
    divf: int
    divq: int
    kind: str = "SB_PLL40_PAD"

    @property
    def f_pfd(self):
        return self.f_in / (self.divr + 1)

    @property
    def f_vco(self):
        return self.f_pfd * (self.divf + 1)

    @property
    def f_out(self):
        return self.f_vco / 2 ** self.divq

    @property
    def filter_range(self):
        """Loop filter setting for the PFD frequency, as ``icepll`` chooses it."""
        mhz = self.f_pfd / 1_000_000
        for limit, value in ((17, 1), (26, 2), (44, 3), (66, 4), (101, 5)):
            if mhz < limit:
                return value
        return 6

    def describe(self):
        return (f"{self.kind} {_mhz(self.f_in)} / {self.divr + 1} * {self.divf + 1} "
                f"/ 2**{self.divq} = {_mhz(self.f_out)} (VCO {_mhz(self.f_vco)})")


@dataclass(frozen=True)
class NoPllConfig:
    """No PLL: the domain is clocked by the oscillator directly."""
    f_in: Fraction

    kind = "none"

    @property
    def f_out(self):
        return self.f_in

    def describe(self):
        return f"no PLL: {_mhz(self.f_in)} from the oscillator"


def _check_close(config, f_in, f_out, tolerance):
    error = abs(config.f_out - f_out) / f_out
    if error > tolerance:
        raise PLLError(
            f"{config.kind} cannot make {_mhz(f_out)} from {_mhz(f_in)}: the nearest is "
            f"{_mhz(config.f_out)} ({float(error):.2%} off, tolerance {tolerance:.2%})")
    return config


def ecp5_pll_config(f_in_hz, f_out_hz, *, tolerance=0.005):
    """EHXPLLL dividers for ``f_out_hz`` from ``f_in_hz``: ``ecppll``'s search.

    Minimises ``|f_out - target|`` over CLKI_DIV 1..128, CLKFB_DIV 1..80 and
    CLKOP_DIV 1..128 with the PFD in 3.125..400 MHz and the VCO in 400..800 MHz; ties
    go to the VCO nearest 600 MHz, then to the first found.  ``ecppll`` computes in
    float32, so where the output is not exact in binary its rounding, not the VCO,
    can pick CLKOP_DIV: same output frequency, another VCO.  Raises :class:`PLLError` when the result is more
    than ``tolerance`` (relative) away from the target, or the target is outside the
    10..400 MHz output range.
    """
    f_in, f_out = Fraction(f_in_hz), Fraction(f_out_hz)
    if not 10_000_000 <= f_out <= 400_000_000:
        raise PLLError(f"EHXPLLL output must be in 10..400 MHz, not {_mhz(f_out)}")
    best, best_key = None, None
    for clki_div in range(1, 129):
        f_pfd = f_in / clki_div
        if not Fraction(3_125_000) <= f_pfd <= 400_000_000:
            continue
        for clkfb_div in range(1, 81):
            f = f_pfd * clkfb_div
            lo = max(1, math.ceil(400_000_000 / f))
            hi = min(128, math.floor(800_000_000 / f))
            if lo > hi:
                continue
            # of the CLKOP_DIVs keeping the VCO in range, the first nearest 600 MHz
            # (the tool's inner loop, solved: |f * d - 600 MHz| is convex in d)
            d0 = min(max(math.floor(600_000_000 / f), lo), hi)
            clkop_div = min((d for d in (d0, d0 + 1) if d <= hi),
                            key=lambda d: (abs(f * d - 600_000_000), d))
            key = (abs(f - f_out), abs(f * clkop_div - 600_000_000))
            if best_key is None or key < best_key:
                best_key = key
                best = EcpPllConfig(f_in, clki_div, clkfb_div, clkop_div)
    if best is None:
        raise PLLError(f"EHXPLLL: no divider setting for {_mhz(f_in)} in")
    return _check_close(best, f_in, f_out, tolerance)


def ice40_pll_config(f_in_hz, f_out_hz, *, kind="SB_PLL40_PAD", tolerance=0.005):
    """SB_PLL40_* dividers (SIMPLE feedback) for ``f_out_hz``: ``icepll``'s search.

    Minimises ``|f_out - target|`` over DIVR 0..15, DIVF 0..127 and DIVQ 1..6 with
    the input and PFD in 10..133 MHz, the VCO in 533..1066 MHz and the output in
    16..275 MHz; the first setting found wins ties.  Raises :class:`PLLError` as
    :func:`ecp5_pll_config` does.
    """
    f_in, f_out = Fraction(f_in_hz), Fraction(f_out_hz)
    if not 10_000_000 <= f_in <= 133_000_000:
        raise PLLError(f"{kind} input must be in 10..133 MHz, not {_mhz(f_in)}")
    if not 16_000_000 <= f_out <= 275_000_000:
        raise PLLError(f"{kind} output must be in 16..275 MHz, not {_mhz(f_out)}")
    best, best_error = None, None
    for divr in range(16):
        f_pfd = f_in / (divr + 1)
        if not 10_000_000 <= f_pfd <= 133_000_000:
            continue
        for divf in range(128):
            f_vco = f_pfd * (divf + 1)
            if not 533_000_000 <= f_vco <= 1_066_000_000:
                continue
            for divq in range(1, 7):
                error = abs(f_vco / 2 ** divq - f_out)
                if best_error is None or error < best_error:
                    best_error = error
                    best = Ice40PllConfig(f_in, divr, divf, divq, kind)
    if best is None:
        raise PLLError(f"{kind}: no divider setting for {_mhz(f_in)} in")
    return _check_close(best, f_in, f_out, tolerance)


@functools.lru_cache(maxsize=64)
def pll_config(kind, f_in_hz, f_out_hz, *, tolerance=0.005):
    """The configuration of PLL ``kind`` (a key of :data:`PLL_KINDS`); cached."""
    if kind == "EHXPLLL":
        return ecp5_pll_config(f_in_hz, f_out_hz, tolerance=tolerance)
    if kind in ("SB_PLL40_PAD", "SB_PLL40_CORE"):
        return ice40_pll_config(f_in_hz, f_out_hz, kind=kind, tolerance=tolerance)
    if kind == "none":
        return _check_close(NoPllConfig(Fraction(f_in_hz)), Fraction(f_in_hz),
                            Fraction(f_out_hz), tolerance)
    raise PLLError(f"unknown PLL kind {kind!r}; expected one of {sorted(PLL_KINDS)}")


class PLLDomain(wiring.Component):
    """Clock and reset of the domain ``domain`` at ``f_out_hz`` from the oscillator.

    The domain itself is defined by the parent, which must also contain the domain's
    users (Amaranth 0.6 will not let a domain defined in one submodule be used in a
    sibling), so::

        m.domains.sync = ClockDomain("sync")
        m.submodules.clocking = PLLDomain(("clk25", 0), 25e6, 100e6, pll="EHXPLLL")
        m.submodules.top = top

    Reset: the domain is held in reset until the PLL has been locked for ``por_us``
    microseconds (counted in the output clock, after the lock is synchronised to it by
    a :class:`ResetSynchronizer`), and reset again at once if the lock is lost.  The
    delay also covers the iCE40's block RAMs, which read as zeros for about 3 us after
    configuration (Amaranth's own iCE40 default domain waits 15 us for that reason).

    Parameters
    ----------
    clock : (str, int)
        The amaranth-boards oscillator resource, e.g. ``("clk25", 0)``.
    f_in_hz : int or Fraction
        The oscillator frequency.
    f_out_hz : int or Fraction
        The target frequency; the PLL makes the nearest it can (see ``frequency``).
    pll : str
        A key of :data:`PLL_KINDS`.
    domain : str
        The clock domain driven (defined by the parent).
    por_us : float, >= 0
    tolerance : float
        Largest accepted relative error of the PLL output against the target.

    Members
    -------
    locked : Out(1)
        The PLL's lock output (1 without a PLL), in no particular clock domain.
    """

    def __init__(self, clock, f_in_hz, f_out_hz, *, pll, domain="sync", por_us=15.0,
                 tolerance=0.005):
        if not (isinstance(clock, tuple) and len(clock) == 2
                and isinstance(clock[0], str) and isinstance(clock[1], int)):
            raise TypeError(f"clock must be a (resource name, number) pair, not {clock!r}")
        if isinstance(por_us, bool) or not isinstance(por_us, (int, float)) or por_us < 0:
            raise ValueError(f"por_us must be a non-negative number, not {por_us!r}")
        self.clock = clock
        self.domain = domain
        self.por_us = por_us
        self.config = pll_config(pll, f_in_hz, f_out_hz, tolerance=tolerance)
        super().__init__({"locked": Out(1)})

    @property
    def frequency(self):
        """The clock frequency the PLL makes, in Hz (a ``Fraction``)."""
        return self.config.f_out

    @property
    def por_cycles(self):
        """Cycles of the output clock from lock to the end of reset (``por_us``)."""
        return max(1, math.ceil(Fraction(self.por_us) * self.config.f_out / 1_000_000))

    def elaborate(self, platform):
        m = Module()
        cfg = self.config
        clk_out = Signal(name=f"{self.domain}_pll_clk")

        if cfg.kind == "SB_PLL40_PAD":
            pad = platform.request(*self.clock, dir="-")
            m.submodules.pll = Instance(
                "SB_PLL40_PAD",
                p_FEEDBACK_PATH="SIMPLE",
                p_DIVR=Const(cfg.divr, 4), p_DIVF=Const(cfg.divf, 7),
                p_DIVQ=Const(cfg.divq, 3), p_FILTER_RANGE=Const(cfg.filter_range, 3),
                i_PACKAGEPIN=pad.io, i_RESETB=Const(1), i_BYPASS=Const(0),
                o_PLLOUTGLOBAL=clk_out, o_LOCK=self.locked)
        else:
            m.submodules.osc_buf = osc_buf = io.Buffer("i", platform.request(*self.clock,
                                                                           dir="-"))
            osc = osc_buf.i
            if cfg.kind == "SB_PLL40_CORE":
                m.submodules.pll = Instance(
                    "SB_PLL40_CORE",
                    p_FEEDBACK_PATH="SIMPLE",
                    p_DIVR=Const(cfg.divr, 4), p_DIVF=Const(cfg.divf, 7),
                    p_DIVQ=Const(cfg.divq, 3), p_FILTER_RANGE=Const(cfg.filter_range, 3),
                    i_REFERENCECLK=osc, i_RESETB=Const(1), i_BYPASS=Const(0),
                    o_PLLOUTGLOBAL=clk_out, o_LOCK=self.locked)
            elif cfg.kind == "EHXPLLL":
                m.submodules.pll = Instance(
                    "EHXPLLL",
                    # analogue settings and frequency annotations as ecppll writes them
                    a_FREQUENCY_PIN_CLKI=f"{float(cfg.f_in) / 1e6:.6g}",
                    a_FREQUENCY_PIN_CLKOP=f"{float(cfg.f_out) / 1e6:.6g}",
                    a_ICP_CURRENT="12", a_LPF_RESISTOR="8",
                    a_MFG_ENABLE_FILTEROPAMP="1", a_MFG_GMCREF_SEL="2",
                    p_PLLRST_ENA="DISABLED", p_INTFB_WAKE="DISABLED",
                    p_STDBY_ENABLE="DISABLED", p_DPHASE_SOURCE="DISABLED",
                    p_OUTDIVIDER_MUXA="DIVA", p_OUTDIVIDER_MUXB="DIVB",
                    p_OUTDIVIDER_MUXC="DIVC", p_OUTDIVIDER_MUXD="DIVD",
                    p_CLKI_DIV=cfg.clki_div, p_CLKFB_DIV=cfg.clkfb_div,
                    p_CLKOP_ENABLE="ENABLED", p_CLKOP_DIV=cfg.clkop_div,
                    p_CLKOP_CPHASE=cfg.clkop_cphase, p_CLKOP_FPHASE=0,
                    p_FEEDBK_PATH="CLKOP",
                    i_CLKI=osc, i_CLKFB=clk_out, o_CLKOP=clk_out,
                    i_RST=Const(0), i_STDBY=Const(0),
                    i_PHASESEL0=Const(0), i_PHASESEL1=Const(0), i_PHASEDIR=Const(1),
                    i_PHASESTEP=Const(1), i_PHASELOADREG=Const(1),
                    i_PLLWAKESYNC=Const(0), i_ENCLKOP=Const(0),
                    o_LOCK=self.locked)
            else:  # "none"
                m.d.comb += [clk_out.eq(osc), self.locked.eq(1)]

        # Reset: the lock, synchronised to the new clock, starts a timer of `por_cycles`
        # that must run out before the domain leaves reset.  The timer's domain resets
        # asynchronously, so losing lock resets `sync` at once.
        m.domains.por = ClockDomain("por", async_reset=True, local=True)
        m.d.comb += ClockSignal("por").eq(clk_out)
        m.submodules.lock_sync = ResetSynchronizer(~self.locked, domain="por")
        timer = Signal(range(self.por_cycles + 1), name="por_timer")
        por_done = Signal(name="por_done")
        with m.If(timer == self.por_cycles):
            m.d.por += por_done.eq(1)
        with m.Else():
            m.d.por += timer.eq(timer + 1)

        m.d.comb += [ClockSignal(self.domain).eq(clk_out),
                     ResetSignal(self.domain).eq(~por_done)]
        # The constraint goes on a kept wire used only here: Amaranth names a clock
        # signal after the last module that uses it, a port name that flattening drops.
        clk_net = Signal(name=f"{self.domain}_clk", attrs={"keep": 1})
        m.d.comb += clk_net.eq(clk_out)
        if platform is not None:
            platform.add_clock_constraint(clk_net, float(cfg.f_out))
        return m
