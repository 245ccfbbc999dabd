"""The built-in synthetic demonstration of the paper's experiment (Slaets et al. 2007, sec. V).

A pin of length c is slid over a plane table, a cylinder ("drum"), a sphere ("ball") and
the table again, with free-space gaps between the contacts. It is one scene of the scene
synthesiser (``synth.py``; ``docs/interfaces.md``, "Scene file"): ``SCENE`` below, which
``quadpf synth`` reads as well when written out as JSON. The true tool pose, the true
contact point (probe tip) and the true wrench are generated noise-free; the measurements
add the sensor noise of a camera and a force/torque sensor.

Contact model: the environment applies F = phi * n + F_fric at the tip (n the outward unit
normal, phi the normal force, F_fric Coulomb friction with mu = MU against the tangential
tip velocity), and the moment about the tool origin M = (c z_t) x F. Both are expressed in
{t}. The geometry and the prior are fixed; the seed only perturbs the trajectory slightly
and draws the noise.
"""
import numpy as np

from ..model.demonstration import Demonstration
from ..model.frames import euler_to_R
from ..model.prior import Noise, ObjectPrior, Prior
from .synth import synthesize

__all__ = ["SCENE", "PRIOR", "TRUTH", "make_demo", "object_frame"]

RATE = 100.0  # Hz
C_TRUE = 0.1025  # m, the true probe length c
MU = 0.25  # Coulomb friction coefficient
SIGMA_P, SIGMA_ROT = 90e-6, 0.5e-3  # camera: m per axis, rad per rotation-vector axis
SIGMA_F, SIGMA_M = 0.3, 0.02  # wrench sensor: N per force axis, Nm per moment axis

# True geometry, prior-file parameter names; parameters that do not matter are 0.
TRUTH = {
    "table": ("plane", {"pz": 0.010, "thx": 0.03, "thy": -0.02}),
    "drum": ("cylinder", {"px": 0.20, "pz": 0.075, "thx": 0.02, "thz": -0.05, "r": 0.05}),
    "ball": ("sphere", {"px": 0.17, "py": 0.16, "pz": 0.055, "r": 0.045}),
}
DRUM_Y = (-0.16, 0.04)  # physical extent of the drum along its axis (frame y), m

# Uniform prior: the widths of the paper's table 8, deliberately not centred on the truth.
PRIOR = Prior(
    probe_length=(0.07, 0.17),
    objects=(
        ObjectPrior("table", "plane", {"pz": (-0.10, 0.06), "thx": (-0.12, 0.08), "thy": (-0.08, 0.12)}),
        ObjectPrior("drum", "cylinder", {"px": (0.13, 0.33), "pz": (0.0, 0.2), "thx": (-0.13, 0.07),
                                         "thz": (-0.11, 0.09), "r": (0.02, 0.12)}),
        ObjectPrior("ball", "sphere", {"px": (0.07, 0.23), "py": (0.11, 0.27), "pz": (0.0, 0.16),
                                       "r": (0.01, 0.11)}),
    ),
    # The distance sigma sized to the synthetic camera, with a margin as the paper's
    # 2.5 mm had over its real camera, table and pin: the tip error here is about
    # 0.1 mm (90 um, 0.5 mrad at 0.1 m), so 0.5 mm. The wrench sigmas are the paper's.
    noise=Noise(distance=0.0005),
)

# The tilt laws in degrees; each value is the double whose np.deg2rad is exactly the
# original radian constant, so that the scene reproduces the original arrays bit for bit:
# the table's tilt 0.36 +- 0.30 rad, the drum's wobble 0.12 and sway 0.45 rad, the ball's
# 0.15 and 0.52 rad, the roll +-0.75 rad with a sweep of 0.35 rad.
_TABLE_TILT = {"law": "rotating", "tilt_deg": [3.43774677078494, 37.81521447863433], "cycles": 2.0, "turns": 1.25}
_ROLL_DEG, _ROLL_SWEEP_DEG = 42.97183463481174, 20.05352282957881


def _object(name, **extra):
    kind, g = TRUTH[name]
    ranges = next(o.ranges for o in PRIOR.objects if o.name == name)
    return {"name": name, "kind": kind, **g, **extra, "prior": {p: list(r) for p, r in ranges.items()}}


def _table(centre, amplitude, cycles, phase):
    """A Lissajous sweep of the table (its frame's x, y), the same amplitude on both."""
    return {"shape": "lissajous", "centre": centre, "amplitude": [amplitude] * 2, "cycles": cycles,
            "phase": phase, "jitter": [0.04, 0.04], "phase_jitter": 0.15}


SCENE = {
    "rate": RATE, "probe_length": C_TRUE, "probe_prior": list(PRIOR.probe_length), "friction": MU,
    "sensor": {"position": SIGMA_P, "rotation": SIGMA_ROT, "force": SIGMA_F, "torque": SIGMA_M},
    "noise": {"distance": PRIOR.noise.distance},
    "tool": {"tilt_deg": [0.0, 45.0], "roll_deg": [-_ROLL_DEG, _ROLL_DEG], "roll_sweep_deg": _ROLL_SWEEP_DEG,
             "roll_cycles": 0.75},
    "approach": 0.04, "lift": 0.08, "end_gap": 0.5,
    "objects": [_object("table"), _object("drum", extent={"y": list(DRUM_Y)}), _object("ball")],
    "strokes": [
        # the table: a Lissajous patch, the tilt turning round the normal
        {"object": "table", "gap": 0.5, "duration": 5.5, "tilt": _TABLE_TILT, "force": {"dips": [3.2]},
         "path": _table([-0.05, 0.0], 0.048, [1.0, 1.5], [np.pi / 2, 0.0])},
        # the drum: along the axis (y in [-0.11, -0.01]) and round the top up to ~57 deg;
        # the tilt leans back toward the top when far round
        {"object": "drum", "gap": 1.2, "duration": 5.5,
         "path": {"shape": "lissajous", "centre": [0.0, -0.06], "amplitude": [1.0, 0.05], "cycles": [1.5, 1.0],
                  "phase": [0.0, np.pi / 2], "jitter": [0.03, 0.0], "phase_jitter": 0.15},
         "tilt": {"law": "lean", "lean": -0.35, "wobble_deg": 6.875493541569878, "wobble_cycles": 2.5,
                  "side_deg": 25.783100780887047, "side_cycles": 1.25}},
        # the ball: three lobes from near the top out to ~57 deg at azimuths ~90, 210, 330 deg
        {"object": "ball", "gap": 1.2, "duration": 5.5, "force": {"dips": [2.6]},
         "path": {"shape": "rosette", "centre": 0.55, "amplitude": 0.45, "lobes": 3, "azimuth": np.pi / 6,
                  "turns": 1, "jitter": 0.03, "phase_jitter": 0.15},
         "tilt": {"law": "lean", "lean": -0.3, "wobble_deg": 8.594366926962348, "wobble_cycles": 2.0,
                  "side_deg": 29.79380534680281, "side_cycles": 1.5}},
        # the table again, a smaller patch
        {"object": "table", "gap": 1.2, "duration": 4.5, "tilt": _TABLE_TILT, "force": {"dips": [1.8]},
         "path": _table([-0.07, -0.02], 0.038, [1.5, 1.0], [np.pi / 2, np.pi / 2])},
    ],
}


def object_frame(name):
    """True pose (R_e, p_e) of an object's frame {e} in the world."""
    kind, g = TRUTH[name]
    R = euler_to_R(g.get("thx", 0.0), g.get("thy", 0.0), g.get("thz", 0.0))
    return R, np.array([g.get("px", 0.0), g.get("py", 0.0), g.get("pz", 0.0)])


def make_demo(seed: int = 0) -> Demonstration:
    """The demonstration for ``seed`` (same seed, same arrays): ``SCENE`` synthesised."""
    return synthesize(SCENE, seed)
