"""A seeded family of random scenes covering every kind, for tests and acceptance runs.

``family(setting)`` draws FAMILY_SIZE scenes from fixed seeds, so the family is the same
every time: scene i is built round a primary kind (the kinds in turn, so each appears in
at least two scenes) plus 0-3 random others, 1-4 objects at random poses (tilts up to
0.3 rad) on a 2 x 2 grid of cells, a plane, if any, as the ground under them; random sizes
(semi-axes 3-15 cm); a tool tilt range drawn in 5-40 deg (every fourth scene only
5-15 deg); friction 0.1-0.3; strokes of 3-6 s, each object once and some twice, 15-40 s
in all; priors with the widths of the paper's table 8 and random offsets. A draw that
does not synthesise (a probe too close to another object, ...) is drawn again from the
next seed. ``setting`` picks the prior's noise model (SETTINGS); the sensor is always the
same.
"""
import copy
import dataclasses
import functools

import numpy as np

from ..model.frames import euler_to_R
from ..model.kinds import KINDS
from ..model.prior import Noise
from . import tabletop
from .synth import SceneError, synthesize

__all__ = ["FAMILY_SIZE", "FIRST_GENERATOR", "SETTINGS", "family", "family_demos"]

FIRST_GENERATOR = 24  # scenes 0-23 come from _draw, 24-47 from tabletop.draw
FAMILY_SIZE = 48
SEED = 2007  # scene i, attempt k draws from default_rng((SEED, i, k))
# The prior's noise model per setting (the sensor: 90 um, 0.5 mrad, 0.3 N, 0.02 Nm).
SETTINGS = {
    "sensor": {"distance": 0.0005, "force": 1.0, "torque": 0.05},
    "paper": {"distance": 0.0025, "force": 3.0, "torque": 0.33},
    "mixed": {"distance": 0.0005, "force": 3.0, "torque": 0.33},
}
SENSOR = {"position": 90e-6, "rotation": 0.5e-3, "force": 0.3, "torque": 0.02}
UNLOADED = {"unloaded_force": 0.3, "unloaded_torque": 0.02}
CELL = 0.5  # m, the grid's spacing
ORDER = tuple(KINDS)  # the primary kind of scene i is ORDER[i % 9]
ANGLES = ("thx", "thy", "thz")


def _r(x):
    return round(float(x), 4)


def _shape(rng, kind):
    """(true shape parameters, extent axes, w1 path (centre, amplitude)) of a kind, the
    body a block round the reachable part of the sheet."""
    s = {p: _r(rng.uniform(0.03, 0.15)) for p in "abc"}
    if kind in ("sphere", "cylinder"):
        return {"r": s["a"]}, {}, None
    if kind == "ellipsoid":
        return s, {}, None
    if kind == "elliptic_cylinder":
        return {"a": s["a"], "c": s["c"]}, {}, None
    if kind == "hyperboloid2":  # a shallow bowl: c no deeper than the bowl is wide
        s["c"] = _r(rng.uniform(0.03, min(s["a"], s["b"])))
        amp = rng.uniform(0.25, 0.4)
        u = 2.1 * amp
        ext = {"x": [-_r(s["a"] * np.sinh(u) + 0.04), _r(s["a"] * np.sinh(u) + 0.04)],
               "y": [-_r(s["b"] * np.sinh(u) + 0.04), _r(s["b"] * np.sinh(u) + 0.04)],
               "z": [_r(s["c"] - 0.03), _r(s["c"] * np.cosh(u) + 0.01)]}
        return s, ext, (amp, amp)
    centre = rng.uniform(-0.9, -0.6) if kind == "cone" else rng.uniform(-0.8, -0.5)
    amp = rng.uniform(0.15, 0.25) if kind == "cone" else rng.uniform(0.2, 0.3)
    u = 1.05 * (centre - 1.03 * amp)  # below the lowest point of the path
    if kind == "hyperbolic_cylinder":
        half = s["a"] * np.cosh(u) + 0.01
        return ({"a": s["a"], "c": s["c"]}, {"x": [-_r(half), _r(half)], "z": [_r(s["c"] * np.sinh(u) - 0.01), 0.0]},
                (centre, amp))
    g = abs(u) if kind == "cone" else np.cosh(u)
    h = u if kind == "cone" else np.sinh(u)
    ext = {"x": [-_r(s["a"] * g + 0.01), _r(s["a"] * g + 0.01)], "y": [-_r(s["b"] * g + 0.01), _r(s["b"] * g + 0.01)],
           "z": [_r(s["c"] * h - 0.01), 0.0]}
    return s, ext, (centre, amp)


def _box(kind, shape, ext):
    """The body's box in {e} (lo, hi), for placing it."""
    if kind in ("sphere", "ellipsoid"):
        semi = np.array([shape.get("r") or shape[p] for p in "abc"])
        return -semi, semi
    lo = np.array([-shape.get("a", shape.get("r", 0.15)), -0.15, -shape.get("c", shape.get("r", 0.15))])
    hi = -lo
    for i, axis in enumerate("xyz"):
        if axis in ext:
            lo[i], hi[i] = ext[axis]
    return lo, hi


def _object(rng, name, kind, cell, ground):
    """An object of ``kind`` on the grid cell ``cell`` (x, y), above ``ground(x, y)``,
    and a function drawing a path for a stroke on it."""
    shape, ext, w1 = _shape(rng, kind)
    g = {p: _r(rng.uniform(-0.3, 0.3)) for p in ANGLES if p in KINDS[kind].params}
    axial = kind in ("cylinder", "elliptic_cylinder", "hyperbolic_cylinder")
    length = rng.uniform(0.16, 0.28) if axial else 0.0
    R = euler_to_R(g.get("thx", 0.0), g.get("thy", 0.0), g.get("thz", 0.0))
    lo, hi = _box(kind, shape, ext)
    qc = 0.5 * (lo + hi)
    if axial:  # py is held at 0: the body's centre slides along the axis instead
        qc[1] = (cell[1] - R[1, 0] * qc[0] - R[1, 2] * qc[2]) / R[1, 1]
        lo[1], hi[1] = qc[1] - 0.5 * length, qc[1] + 0.5 * length
        ext = {**ext, "y": [_r(lo[1]), _r(hi[1])]}
    # the body's centre over the cell, every corner of its box 2-5 cm above the ground
    corners = np.array([cell[0], cell[1], 0.0]) + (np.array(np.meshgrid(*zip(lo, hi))).reshape(3, -1).T - qc) @ R.T
    centre = np.array([cell[0], cell[1], 0.0]) - R @ qc
    centre[2] += rng.uniform(0.02, 0.05) + max(ground(x, y) - z for x, y, z in corners)
    for i, p in enumerate(("px", "py", "pz")):
        if p in KINDS[kind].params:
            g[p] = _r(centre[i])
    truth = {**g, **shape}

    def path():
        if kind in ("sphere", "ellipsoid"):
            a = rng.uniform(0.3, 0.4)
            return {"shape": "rosette", "centre": _r(a + rng.uniform(0.05, 0.15)), "amplitude": _r(a),
                    "lobes": int(rng.integers(2, 5)), "azimuth": _r(rng.uniform(0, 2 * np.pi)),
                    "turns": int(rng.choice([-1, 1]))}
        if not axial:
            return {"shape": "rosette", "centre": _r(w1[0]), "amplitude": _r(w1[1]), "lobes": int(rng.integers(2, 5)),
                    "azimuth": _r(rng.uniform(0, 2 * np.pi)), "turns": int(rng.choice([-1, 1]))}
        ymid = 0.5 * (lo[1] + hi[1])
        c1, a1 = (rng.uniform(-0.2, 0.2), rng.uniform(0.5, 0.9)) if kind != "hyperbolic_cylinder" else w1
        return {"shape": "lissajous", "centre": [_r(c1), _r(ymid + rng.uniform(-0.02, 0.02))],
                "amplitude": [_r(a1), _r(rng.uniform(0.5, 1.0) * (0.5 * length - 0.045))],
                "cycles": [float(rng.choice([1.0, 1.5, 2.0])), float(rng.choice([1.0, 1.5]))],
                "phase": [_r(rng.uniform(0, np.pi)), _r(np.pi / 2)]}

    obj = {"name": name, "kind": kind, **truth, **({"extent": ext} if ext else {}),
           "prior": tabletop.prior_box(rng, truth, kind)}
    return obj, path


def _draw(rng, i):
    """Scene i's geometry, tool, strokes (the noise model is the setting's)."""
    kinds = [ORDER[i % len(ORDER)]] + [str(k) for k in rng.choice(ORDER, int(rng.integers(0, 4)))]
    kinds = [k for j, k in enumerate(kinds) if k != "plane" or "plane" not in kinds[:j]]  # one ground at most
    cells = [(x * CELL / 2, y * CELL / 2) for x, y in rng.permutation([(-1, -1), (-1, 1), (1, -1), (1, 1)])]
    objects, paths = [], []
    if "plane" in kinds:
        g = {"pz": _r(rng.uniform(-0.02, 0.02)), "thx": _r(rng.uniform(-0.2, 0.2)), "thy": _r(rng.uniform(-0.2, 0.2))}
        R = euler_to_R(g["thx"], g["thy"], 0.0)
        n = R[:, 2]

        def ground(x, y):
            return g["pz"] - (n[0] * x + n[1] * y) / n[2]

        free = cells[len(kinds) - 1]
        q = (np.array([free[0], free[1], ground(*free)]) - [0, 0, g["pz"]]) @ R

        def plane_path():
            return {"shape": "lissajous", "centre": [_r(q[0]), _r(q[1])],
                    "amplitude": [_r(rng.uniform(0.03, 0.06))] * 2,
                    "cycles": [float(c) for c in [(1.0, 1.5), (1.5, 1.0), (2.0, 3.0)][int(rng.integers(3))]],
                    "phase": [_r(np.pi / 2), _r(rng.uniform(0, np.pi))]}

        objects.append({"name": "plane", "kind": "plane", **g, "prior": tabletop.prior_box(rng, g, "plane")})
        paths.append(plane_path)
    else:
        def ground(x, y):
            return 0.0
    for k, kind in enumerate(k for k in kinds if k != "plane"):
        obj, path = _object(rng, f"{kind}-{'abcd'[k]}", kind, cells[k], ground)
        objects.append(obj)
        paths.append(path)
    visits = list(rng.permutation(len(objects)))
    if i % 2:  # a second visit
        visits.append(int(rng.integers(len(objects))))
    durations = [rng.uniform(3.0, 6.0) for _ in visits]
    while sum(durations) + 1.2 * len(visits) < 15.0:
        visits.append(int(rng.integers(len(objects))))
        durations.append(rng.uniform(3.0, 6.0))
    strokes = []
    for k, (v, d) in enumerate(zip(visits, durations)):
        force = {"mean": _r(rng.uniform(6, 12)), "amplitude": _r(rng.uniform(1, 3)),
                 "ripple": _r(rng.uniform(0.5, 1.5))}
        if rng.uniform() < 0.5:
            force["dips"] = [_r(rng.uniform(1.0, d - 1.0))]
        strokes.append({"object": objects[v]["name"], "duration": _r(d),
                        "gap": 0.5 if k == 0 else _r(rng.uniform(0.8, 1.5)), "path": paths[v](), "force": force})
    if i % 4 == 3:
        tilt = [5.0, 15.0]
    elif i == 1:
        tilt = [5.0, 40.0]
    else:
        tilt = [round(rng.uniform(5, 15) * 2) / 2, round(rng.uniform(25, 40) * 2) / 2]
    c = _r(rng.uniform(0.08, 0.15))
    name = f"{i:02d}-" + "-".join(o["kind"] for o in objects)
    return name, {"probe_length": c, "probe_prior": {"width": 0.1, "offset": _r(rng.choice([-1, 1])
                                                                                  * rng.uniform(0.01, 0.035))},
                  "friction": _r(rng.uniform(0.1, 0.3)), "sensor": dict(SENSOR),
                  "tool": {"tilt_deg": tilt}, "lift": _r(rng.uniform(0.10, 0.14)), "objects": objects,
                  "strokes": strokes}


@functools.lru_cache(maxsize=None)
def _members():
    """(name, scene without noise, its Demonstration for seed = index), the first draw of each
    scene that synthesises."""
    out = []
    for i in range(FAMILY_SIZE):
        for attempt in range(100):
            rng = np.random.default_rng((SEED, i, attempt))
            name, scene = _draw(rng, i) if i < FIRST_GENERATOR else tabletop.draw(rng, i - FIRST_GENERATOR)
            try:
                demo = synthesize(scene, i)
            except SceneError:
                continue
            break
        else:  # pragma: no cover - the generator's ranges make this unreachable
            raise RuntimeError(f"family scene {i}: no draw synthesises")
        out.append((name, scene, demo))
    return tuple(out)


def _noise(setting):
    if setting not in SETTINGS:
        raise ValueError(f"unknown setting {setting!r}; known: {', '.join(SETTINGS)}")
    return {**SETTINGS[setting], **UNLOADED}


def family(setting: str = "sensor"):
    """The family: a list of (name, scene dict) with the prior noise model of ``setting``
    ("sensor", "paper" or "mixed"); fresh dicts, the same every call."""
    noise = _noise(setting)
    return [(name, {**copy.deepcopy(scene), "noise": dict(noise)}) for name, scene, _ in _members()]


def family_demos(setting: str = "sensor"):
    """The family's demonstrations, scene i synthesised with seed i (read-only arrays)."""
    noise = Noise(**_noise(setting))
    return [dataclasses.replace(d, prior=dataclasses.replace(d.prior, noise=noise)) for _, _, d in _members()]


