"""The filter's product, typed: the environment model (every touched object's estimate
and the probe length's) and a run's result. ``quadpf.io.result`` maps a
:class:`RunResult` to the result file."""
from dataclasses import dataclass, field

import numpy as np

__all__ = ["Estimate", "ObjectEstimate", "ProbeEstimate", "RunResult"]


@dataclass(frozen=True)
class Estimate:
    """Parameters by the prior file's names and their standard deviations."""
    params: dict
    std: dict

    def to_json(self):
        return {"params": dict(self.params), "std": dict(self.std)}


@dataclass(frozen=True)
class ObjectEstimate:
    """One touched object: its estimate (the refined one where the batch refinement
    ran) and, then, the filter's own under ``online`` and the fitted ``friction``
    (mean, std). ``reliable`` is False where the estimate is not to be taken as one:
    ``notes`` say why (the refinement ended at its prior box's edge, or could not
    explain most of the object's samples) and which estimate is reported."""
    name: str
    kind: str
    params: dict
    std: dict
    online: Estimate | None = None
    friction: dict | None = None
    reliable: bool = True
    notes: tuple = ()

    def to_json(self):
        """The result file's entry (``docs/interfaces.md``, "Result: objects[i]")."""
        d = {"name": self.name, "kind": self.kind, "params": dict(self.params), "std": dict(self.std),
             "reliable": self.reliable}
        if self.notes:
            d["notes"] = list(self.notes)
        if self.friction is not None:
            d["friction"] = dict(self.friction)
        if self.online is not None:
            d["online"] = self.online.to_json()
        return d


@dataclass(frozen=True)
class ProbeEstimate:
    """The probe length c: mean and std, m; the filter's own under ``online``."""
    mean: float
    std: float
    online: "ProbeEstimate | None" = None

    def to_json(self):
        """The result file's ``probe_length``."""
        d = {"mean": self.mean, "std": self.std}
        if self.online is not None:
            d["online"] = self.online.to_json()
        return d


@dataclass(frozen=True, eq=False)
class RunResult:
    """A run over a demonstration: per step ``t`` and ``prob`` (T, len(names)),
    P(O_k = name | z_1..k); the environment model at the end; the run's settings and
    counters; the refinement's summary (None without it)."""
    names: tuple
    t: np.ndarray
    prob: np.ndarray
    objects: tuple
    probe_length: ProbeEstimate
    backend: str
    particles: int
    seed: int
    stats: dict = field(default_factory=dict)
    sensor_noise: dict | None = None  # the wrench sensor's sigmas measured in free space
    refinement: dict | None = None

    @property
    def map(self):
        """The most probable name at each step."""
        return [self.names[i] for i in np.argmax(self.prob, axis=1)]

    def object(self, name):
        """The estimate of object ``name``, or None if it is not in the model."""
        return next((o for o in self.objects if o.name == name), None)
