"""The prior of a run: uniform boxes per object, the probe length and the noise model.

Parsed from the prior file by ``quadpf.io.read_prior``; built directly in tests and by
the built-in demonstration.
"""
from dataclasses import dataclass, field

import numpy as np

from .kinds import COL, KINDS, MIN_SEMI_AXIS, PARAMS

NO_CONTACT = "no_contact"


@dataclass(frozen=True)
class Noise:
    """Noise model. ``force``/``torque``/``distance``: sigmas of the contact model (the
    paper's s_F, s_M, s_d); ``unloaded_force``/``unloaded_torque``: sigmas of the wrench
    sensor with nothing touching (eq. 21's R); ``max_force``: the upper end of the
    uniform prior on the contact force phi; ``free_distance``: the range over which a
    probe in free space is taken to be uniformly distributed in distance (eq. 21 then
    has the same dimension as a contact hypothesis); ``pull_force``: the width of the
    soft unilateral constraint phi >= 0 (friction is tangential, so the normal force's
    sign is known to about the sensor's precision; a pull of a few of these widths rules
    a contact out); ``friction``: the Coulomb coefficient of the soft friction cone
    (0: frictionless)."""
    force: float = 3.0
    torque: float = 0.33
    distance: float = 0.0025
    unloaded_force: float = 0.3
    unloaded_torque: float = 0.02
    max_force: float = 50.0
    free_distance: float = 0.1
    pull_force: float = 0.1
    friction: float = 0.3


@dataclass(frozen=True)
class ObjectPrior:
    """One object: ``ranges`` maps prior-file parameter names (``r`` for a radius) to
    (low, high). A parameter that matters but is not listed is held at 0."""
    name: str
    kind: str
    ranges: dict

    def box(self):
        """(low, high) arrays over PARAMS; unlisted columns are [0, 0]."""
        lo, hi = np.zeros(len(PARAMS)), np.zeros(len(PARAMS))
        for p, (a, b) in self.ranges.items():
            col = COL["a" if p == "r" else p]
            lo[col], hi[col] = a, b
        for col in KINDS[self.kind].columns:
            if PARAMS[col] not in ("a", "b", "c"):
                continue
            lo[col], hi[col] = max(lo[col], MIN_SEMI_AXIS), max(hi[col], MIN_SEMI_AXIS)
        return lo, hi


@dataclass(frozen=True)
class Prior:
    probe_length: tuple
    objects: tuple
    noise: Noise = field(default_factory=Noise)

    @property
    def names(self):
        """Result order: ``no_contact`` first, then the objects as listed."""
        return [NO_CONTACT] + [o.name for o in self.objects]

    def to_json(self):
        """The prior file's JSON content (dict)."""
        return {
            "probe_length": list(self.probe_length),
            "noise": {k: getattr(self.noise, k) for k in Noise.__dataclass_fields__},
            "objects": [dict(name=o.name, kind=o.kind, **{p: list(v) for p, v in o.ranges.items()})
                        for o in self.objects],
        }
