"""Board files (``constraints/<board>.toml``): the board's platform, its clock and PLL,
its resources by role and its toolchain options, checked when loaded (``load_board``).

The errors of the whole bitstream flow are rooted here (:class:`BuildError`), the
lowest of its modules (``hdl.board`` <- ``hdl.nextpnr``, ``hdl.tools`` <- ``hdl.build``)."""
import dataclasses
import importlib
import importlib.resources
import math
from dataclasses import dataclass, field
from pathlib import Path

import tomllib

from .pll import PLL_KINDS, PLLDomain, PLLError, pll_config

__all__ = ["CONSTRAINTS_DIR", "BuildError", "BuildConfigError", "Board", "load_board", "import_object",
           "family_of"]


def _constraints_dir():
    """The board files: the package ``hdl.boards`` (the checkout's ``constraints/``,
    installed as package data), or that folder beside ``hdl/`` in a plain checkout."""
    try:
        return Path(str(importlib.resources.files("hdl.boards")))
    except ModuleNotFoundError:
        return Path(__file__).resolve().parent.parent / "constraints"


#: Where ``<board>.toml`` files live.
CONSTRAINTS_DIR = _constraints_dir()
# Keys of the [section]s of a board file, with their types; optional ones have defaults.
_SCHEMA = {
    "board": {"platform": str, "description": str},
    "clock": {"oscillator": str, "oscillator_mhz": (int, float), "target_mhz": (int, float),
              "pll": str, "por_us": (int, float)},
    "resources": None,  # role = "name:number" or a list of them
    "toolchain": {"synth_opts": list, "nextpnr_opts": list},
}
_OPTIONAL = {("board", "description"): "", ("clock", "por_us"): 15.0,
             ("toolchain", "synth_opts"): [], ("toolchain", "nextpnr_opts"): []}


class BuildError(Exception):
    """The build could not produce a usable bitstream."""


class BuildConfigError(BuildError):
    """A board file is missing, unreadable or wrong (the message names the file and the
    key), or a ``module:name`` path (the top, the platform) names nothing."""


def import_object(path, what):
    """The object named by ``"package.module:attr"``; :class:`BuildConfigError` if none."""
    module_name, sep, attr = path.partition(":")
    if not sep or not module_name or not attr:
        raise BuildConfigError(f"{what} must be 'package.module:name', not {path!r}")
    try:
        obj = importlib.import_module(module_name)
    except ImportError as e:
        raise BuildConfigError(f"{what} {path!r}: cannot import {module_name!r}: {e}") from e
    for part in attr.split("."):
        try:
            obj = getattr(obj, part)
        except AttributeError:
            raise BuildConfigError(f"{what} {path!r}: {module_name!r} has no {attr!r}") from None
    return obj


@dataclass(frozen=True)
class Board:
    """A board as ``constraints/<name>.toml`` describes it (see constraints/README.md).

    ``resources`` maps a role (``"uart"``, ``"leds"``) to a ``(name, number)``
    amaranth-boards resource or a list of them.  ``sync_hz`` is the clock the PLL
    actually makes for ``target_mhz``.
    """
    name: str
    file: Path
    platform_path: str
    description: str
    oscillator: tuple
    oscillator_mhz: float
    target_mhz: float
    pll: str
    por_us: float
    resources: dict = field(default_factory=dict)
    synth_opts: tuple = ()
    nextpnr_opts: tuple = ()

    @property
    def platform_class(self):
        return import_object(self.platform_path, f"{self.file}: [board] platform")

    @property
    def family(self):
        """``"ecp5"`` or ``"ice40"``."""
        return family_of(self.platform_class)

    @property
    def pll_config(self):
        return pll_config(self.pll, self.oscillator_mhz * 1e6, self.target_mhz * 1e6)

    @property
    def sync_hz(self):
        """The ``sync`` clock frequency in Hz (the PLL's, not always the target)."""
        return float(self.pll_config.f_out)

    def make_platform(self):
        return self.platform_class()

    def clock_domain(self):
        """The :class:`PLLDomain` making ``sync`` for this board."""
        return PLLDomain(self.oscillator, self.oscillator_mhz * 1e6, self.target_mhz * 1e6,
                         pll=self.pll, por_us=self.por_us)

    def with_target(self, target_mhz):
        """This board at another clock target; :class:`BuildConfigError` if the PLL can't."""
        board = dataclasses.replace(self, target_mhz=float(target_mhz))
        try:
            board.pll_config
        except PLLError as e:
            raise BuildConfigError(f"target {target_mhz} MHz for {self.name}: {e}") from None
        return board

    def request(self, platform, role, *, dir="-", **kwargs):
        """The resource(s) of ``role`` from ``platform``: a port, or a list of them for a
        list.  ``dir="-"`` (the Amaranth 0.5 way) gives raw ports for
        ``amaranth.lib.io`` buffers; other ``platform.request`` arguments pass through."""
        if role not in self.resources:
            raise KeyError(f"{self.file}: [resources] has no {role!r} "
                           f"(it has {', '.join(sorted(self.resources)) or 'none'})")
        res = self.resources[role]
        if isinstance(res, list):
            return [platform.request(name, number, dir=dir, **kwargs) for name, number in res]
        return platform.request(*res, dir=dir, **kwargs)


def _parse_resource(text, file, key, platform):
    name, sep, number = text.partition(":")
    if not sep or not name or not number.isdigit():
        raise BuildConfigError(f"{file}: {key}: expected 'name:number', not {text!r}")
    res = (name, int(number))
    if res not in platform.resources:
        raise BuildConfigError(f"{file}: {key}: {type(platform).__name__} has no resource "
                          f"{text!r}")
    return res


def load_board(board, constraints_dir=None):
    """Read and check ``<constraints_dir>/<board>.toml``; a ``board`` ending in
    ``.toml`` is a path.  Raises :class:`BuildConfigError` naming the file and the key."""
    if str(board).endswith(".toml"):
        file = Path(board)
    else:
        file = Path(constraints_dir or CONSTRAINTS_DIR) / f"{board}.toml"
    if not file.is_file():
        known = sorted(p.stem for p in file.parent.glob("*.toml")) if file.parent.is_dir() \
            else []
        raise BuildConfigError(f"{file}: no such board file"
                          + (f" (boards: {', '.join(known)})" if known else ""))
    try:
        with open(file, "rb") as f:
            data = tomllib.load(f)
    except tomllib.TOMLDecodeError as e:
        raise BuildConfigError(f"{file}: not valid TOML: {e}") from None

    for section in data:
        if section not in _SCHEMA:
            raise BuildConfigError(f"{file}: unknown section [{section}] "
                              f"(expected {', '.join(f'[{s}]' for s in _SCHEMA)})")
    values = {}
    for section, keys in _SCHEMA.items():
        table = data.get(section)
        if table is None and section not in ("toolchain", "resources"):
            raise BuildConfigError(f"{file}: missing section [{section}]")
        table = table or {}
        if not isinstance(table, dict):
            raise BuildConfigError(f"{file}: {section} must be a [section]")
        if keys is None:
            continue
        for key in table:
            if key not in keys:
                raise BuildConfigError(f"{file}: [{section}] unknown key {key!r} "
                                  f"(expected {', '.join(keys)})")
        for key, types in keys.items():
            if key not in table:
                if (section, key) not in _OPTIONAL:
                    raise BuildConfigError(f"{file}: [{section}] missing key {key!r}")
                values[section, key] = _OPTIONAL[section, key]
                continue
            value = table[key]
            if isinstance(value, bool) or not isinstance(value, types):
                type_names = "/".join(t.__name__ for t in
                                      (types if isinstance(types, tuple) else (types,)))
                raise BuildConfigError(f"{file}: [{section}] {key} must be a {type_names}, "
                                  f"not {value!r}")
            if types is list and not all(isinstance(v, str) for v in value):
                raise BuildConfigError(f"{file}: [{section}] {key} must be a list of strings")
            values[section, key] = value

    try:
        platform_class = import_object(values["board", "platform"], "platform")
    except BuildConfigError as e:
        raise BuildConfigError(f"{file}: [board] platform: {e}") from None
    platform = platform_class()

    osc = _parse_resource(values["clock", "oscillator"], file, "[clock] oscillator",
                          platform)
    clock = platform.resources[osc].clock
    osc_mhz = float(values["clock", "oscillator_mhz"])
    if clock is None or not math.isclose(clock.frequency, osc_mhz * 1e6, rel_tol=1e-9):
        have = "no clock" if clock is None else f"{clock.frequency / 1e6:g} MHz"
        raise BuildConfigError(f"{file}: [clock] oscillator_mhz = {osc_mhz:g}, but "
                          f"{platform_class.__name__} gives {osc[0]}:{osc[1]} {have}")
    pll = values["clock", "pll"]
    if pll not in PLL_KINDS:
        raise BuildConfigError(f"{file}: [clock] pll must be one of {', '.join(PLL_KINDS)}, "
                          f"not {pll!r}")
    family = family_of(platform_class)
    if PLL_KINDS[pll] not in (None, family):
        raise BuildConfigError(f"{file}: [clock] pll {pll!r} is an {PLL_KINDS[pll]} PLL, but "
                          f"{platform_class.__name__} is an {family} board")
    if values["clock", "por_us"] < 0:
        raise BuildConfigError(f"{file}: [clock] por_us must be >= 0")

    resources = {}
    for role, ref in (data.get("resources") or {}).items():
        key = f"[resources] {role}"
        if isinstance(ref, str):
            resources[role] = _parse_resource(ref, file, key, platform)
        elif isinstance(ref, list) and ref and all(isinstance(r, str) for r in ref):
            resources[role] = [_parse_resource(r, file, key, platform) for r in ref]
        else:
            raise BuildConfigError(f"{file}: {key} must be 'name:number' or a list of them, "
                              f"not {ref!r}")

    board = Board(
        name=file.stem, file=file, platform_path=values["board", "platform"],
        description=values["board", "description"], oscillator=osc,
        oscillator_mhz=osc_mhz, target_mhz=float(values["clock", "target_mhz"]), pll=pll,
        por_us=float(values["clock", "por_us"]), resources=resources,
        synth_opts=tuple(values["toolchain", "synth_opts"]),
        nextpnr_opts=tuple(values["toolchain", "nextpnr_opts"]))
    try:
        board.pll_config
    except PLLError as e:
        raise BuildConfigError(f"{file}: [clock] target_mhz: {e}") from None
    return board


def family_of(platform_class):
    from amaranth.vendor import LatticeECP5Platform, SiliconBluePlatform
    if issubclass(platform_class, LatticeECP5Platform):
        return "ecp5"
    if issubclass(platform_class, SiliconBluePlatform):
        return "ice40"
    raise BuildConfigError(f"{platform_class.__name__}: only ECP5 and iCE40 boards are supported")
