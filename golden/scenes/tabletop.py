"""The family's second generator: table-top scenes the first one does not make.

Where ``family._draw`` spreads 1-4 objects on a 25 cm grid, floating 2-5 cm above the
ground, with one friction law and the first path and tilt laws, a table-top scene puts
objects where a person's desk has them, and moves the tool another way:

- neighbours: an object on a lying cylinder's axis line 10-20 cm beyond its end, so the
  cylinder's unbounded surface passes a few mm over it; two cylinders side by side;
- objects resting on the table (their lowest point on the plane);
- first contacts on weakly curved patches (the top of a big ball or of a flat dome);
- small tool tilts (0-5 deg: the probe length weakly seen);
- every friction law of the synthesiser (smooth, Coulomb at full strength, stick-slip,
  mu varying along a stroke), mu 0-0.4, its own for each object;
- the second path laws (wander, zigzag) and tilt law (drift) as well as the first ones;
- sensor noise from half to twice the family's.

``draw(rng, i)`` gives scene i's (name, scene) without the prior's noise model; the
caller synthesises it (a draw that does not synthesise is drawn again).
"""
import numpy as np

from ..model.frames import euler_to_R
from ..model.kinds import KINDS

__all__ = ["CASES", "draw"]

SENSOR = {"position": 90e-6, "rotation": 0.5e-3, "force": 0.3, "torque": 0.02}
ANGLES = ("thx", "thy", "thz")
CASES = ("axis neighbour", "resting", "side by side", "weak curvature", "small tilts", "friction laws",
         "noise levels", "every kind")


def _r(x):
    return round(float(x), 4)


def prior_box(rng, truth, kind):
    """Table 8's widths (positions +-5-10 cm, angles +-0.1 rad, shape +-3-5 cm), the
    truth off the centre by 10-35 % of the width; a shape box stays above 5 mm; a cone's
    scale is held. Both generators' rule (family.py's too)."""
    out = {}
    for p in KINDS[kind].params:
        v = truth[p]
        if kind == "cone" and p == "c":
            out[p] = [v, v]
            continue
        w = 0.2 if p in ANGLES else rng.uniform(0.06, 0.10) if p in "rabc" else rng.uniform(0.10, 0.20)
        off = rng.choice([-1, 1]) * rng.uniform(0.10, 0.35) * w
        if p in "rabc":
            off = min(max(off, 0.005 - v + 0.5 * w), 0.45 * w)
        out[p] = {"width": _r(w), "offset": _r(off)}
    return out


def _friction(rng, case):
    """A friction for one object: a law of the synthesiser, mu in 0-0.4."""
    mu = _r(rng.uniform(0.0, 0.4))
    law = rng.choice(["smooth", "coulomb", "stick_slip", "coulomb"]) if case != "friction laws" else \
        rng.choice(["stick_slip", "coulomb"])
    f = {"law": str(law), "mu": mu}
    if law == "stick_slip":
        f.update(mu=_r(max(mu, 0.05)), mu_static=_r(max(mu, 0.05) + rng.uniform(0.05, 0.2)),
                 stick=_r(rng.uniform(0.08, 0.2)), period=_r(rng.uniform(0.5, 0.9)))
    if case == "friction laws" or rng.uniform() < 0.3:
        f.update(variation=_r(rng.uniform(0.3, 1.0)), cycles=_r(rng.uniform(0.5, 2.0)))
    return f


def _tilt(rng, case):
    """A stroke's tilt law: drift (the second law) or the first ones, small in "small tilts"."""
    if case == "small tilts":
        return {"law": "drift", "tilt_deg": [0.0, _r(rng.uniform(2.0, 5.0))]}
    law = rng.choice(["drift", "drift", "rotating", "lean"])
    if law == "drift":  # a person's tilts: 5-35 deg, wandering
        lo = _r(rng.uniform(3, 10))
        return {"law": "drift", "tilt_deg": [lo, _r(lo + rng.uniform(18, 28))], "wiggle_deg": _r(rng.uniform(10, 40))}
    if law == "rotating":
        lo = _r(rng.uniform(5, 12))
        return {"law": "rotating", "tilt_deg": [lo, _r(lo + rng.uniform(15, 25))]}
    return {"law": "lean", "lean": _r(rng.uniform(-0.4, -0.2)), "wobble_deg": _r(rng.uniform(5, 10)),
            "side_deg": _r(rng.uniform(15, 25))}


def _path(rng, kind, first, top=False):
    """A stroke's path in the kind's surface coordinates, by one of the four shapes:
    (centre, amplitude) round the top of a round object (w1 the polar angle; ``top``:
    the first contact near the top, a weakly curved patch), along a cylinder, over a
    patch of a plane (``first``: its centre)."""
    shape = str(rng.choice(["wander", "zigzag", "wander", "default"]))
    if kind == "plane":
        centre, amp = first, [_r(rng.uniform(0.02, 0.05)), _r(rng.uniform(0.02, 0.05))]
        return ({"shape": "lissajous", "centre": centre, "amplitude": amp} if shape == "default"
                else {"shape": shape, "centre": centre, "amplitude": amp})
    if kind in ("cylinder", "elliptic_cylinder"):
        centre, amp = [_r(rng.uniform(-0.2, 0.2)), _r(first)], [_r(rng.uniform(0.4, 0.8)), _r(rng.uniform(0.02, 0.05))]
        return ({"shape": "lissajous", "centre": centre, "amplitude": amp} if shape == "default"
                else {"shape": shape, "centre": centre, "amplitude": amp})
    if kind == "hyperbolic_cylinder":
        centre = [_r(rng.uniform(-0.7, -0.5)), _r(first)]
        amp = [_r(rng.uniform(0.15, 0.3)), _r(rng.uniform(0.02, 0.04))]
        return {"shape": shape if shape != "default" else "lissajous", "centre": centre, "amplitude": amp}
    # kinds with an azimuth: w1 the polar angle from the top (a cone's and a hyperboloid's
    # their own: first is the (centre, amplitude) of w1 the first generator uses)
    c1, a1 = first
    if top:
        c1, a1 = rng.uniform(0.3, 0.45), rng.uniform(0.25, 0.3)  # starts 0.05-0.2 rad from the top
    az = rng.uniform(0, 2 * np.pi)
    if shape == "default":
        return {"shape": "rosette", "centre": _r(c1), "amplitude": _r(a1), "lobes": int(rng.integers(2, 5)),
                "azimuth": _r(az), "turns": int(rng.choice([-1, 1]))}
    if top:  # start at the top's side: w1 grows from c1 - a1
        return {"shape": shape, "centre": [_r(c1), _r(az)], "amplitude": [_r(a1), _r(rng.uniform(0.5, 1.5))]}
    return {"shape": shape, "centre": [_r(c1), _r(az)], "amplitude": [_r(a1), _r(rng.uniform(0.5, 1.5))]}


def _table(rng):
    g = {"pz": _r(rng.uniform(-0.02, 0.02)), "thx": _r(rng.uniform(-0.1, 0.1)), "thy": _r(rng.uniform(-0.1, 0.1))}
    R = euler_to_R(g["thx"], g["thy"], 0.0)
    return g, R


def _on_table(g, R, x, y, height):
    """The world point at (x, y) over the table plane, ``height`` above it along its normal."""
    n = R[:, 2]
    z = g["pz"] - (n[0] * x + n[1] * y) / n[2]
    return np.array([x, y, z]) + height * n


def _object(rng, name, kind, truth, ext=None):
    truth = {p: _r(truth.get(p, 0.0)) for p in KINDS[kind].params}  # a pose parameter left out is 0
    obj = {"name": name, "kind": kind, **truth, "prior": prior_box(rng, truth, kind)}
    if ext:
        obj["extent"] = ext
    return obj


def _axial(centre, thx, thz, thy=0.0):
    """A cylinder's frame through ``centre`` on its axis: (px, pz) of the axis point at
    y = 0 (its frame's origin: py is held at 0), the axis direction and the centre's
    axial coordinate."""
    axis = euler_to_R(thx, thy, thz)[:, 1]
    t = centre[1] / axis[1]
    origin = centre - t * axis
    return origin[0], origin[2], axis, t


def _cylinder(rng, g, R, at, r, heading):
    """A lying cylinder of radius r on the table, its axis along ``heading`` (rad about
    the vertical) through the point ``at`` (x, y): (truth, the body's centre, the axis
    direction, the centre's axial coordinate)."""
    centre = _on_table(g, R, at[0], at[1], r)
    px, pz, axis, t = _axial(centre, g["thx"], heading)
    return {"px": px, "pz": pz, "thx": g["thx"], "thz": heading, "r": r}, centre, axis, t


def draw(rng, i):
    """Scene i of the second generator: (name, scene) without the prior's noise model."""
    case = CASES[i % len(CASES)]
    g, R = _table(rng)
    objects = [_object(rng, "table", "plane", g)]
    paths = {"table": lambda: _path(rng, "plane", [_r(rng.uniform(-0.25, -0.1)), _r(rng.uniform(-0.25, -0.1))])}
    if case == "axis neighbour":  # a lying cylinder, an object on its axis line beyond its end
        r = rng.uniform(0.025, 0.05)
        heading = rng.uniform(-0.3, 0.3)
        truth, centre, axis, t = _cylinder(rng, g, R, (rng.uniform(0.05, 0.15), rng.uniform(-0.05, 0.05)), r, heading)
        half = rng.uniform(0.08, 0.12)
        objects.append(_object(rng, "pipe", "cylinder", truth, {"y": [_r(t - half), _r(t + half)]}))
        paths["pipe"] = lambda: _path(rng, "cylinder", t)
        beyond = half + rng.uniform(0.08, 0.16)
        knob = centre + beyond * axis
        rk = rng.uniform(0.6, 0.9) * r  # inside the cylinder's unbounded surface
        kind = str(rng.choice(["sphere", "ellipsoid"]))
        if kind == "sphere":
            objects.append(_object(rng, "knob", "sphere", {"px": knob[0], "py": knob[1], "pz": knob[2], "r": rk}))
        else:
            objects.append(_object(rng, "knob", "ellipsoid", {
                "px": knob[0], "py": knob[1], "pz": knob[2], "thz": _r(rng.uniform(-0.3, 0.3)), "a": rk,
                "b": rk * rng.uniform(0.8, 1.2), "c": rk * rng.uniform(0.7, 1.0)}))
        paths["knob"] = lambda: _path(rng, kind, (0.5, 0.35), top=rng.uniform() < 0.5)
    elif case == "resting":  # a ball and a flat dome resting on the table, touched from the top
        rb = rng.uniform(0.03, 0.07)
        c = _on_table(g, R, rng.uniform(0.05, 0.2), rng.uniform(0.05, 0.2), rb)
        objects.append(_object(rng, "ball", "sphere", {"px": c[0], "py": c[1], "pz": c[2], "r": rb}))
        paths["ball"] = lambda: _path(rng, "sphere", (0.5, 0.35), top=True)
        a, b, cc = rng.uniform(0.06, 0.12), rng.uniform(0.05, 0.1), rng.uniform(0.025, 0.045)
        d = _on_table(g, R, rng.uniform(-0.2, -0.05), rng.uniform(0.05, 0.2), cc)
        objects.append(_object(rng, "dome", "ellipsoid", {"px": d[0], "py": d[1], "pz": d[2], "thx": g["thx"],
                                                          "thy": g["thy"], "thz": _r(rng.uniform(-0.5, 0.5)),
                                                          "a": a, "b": b, "c": cc}))
        paths["dome"] = lambda: _path(rng, "ellipsoid", (0.5, 0.3), top=True)
    elif case == "side by side":  # a cylinder and an elliptic cylinder lying 8-12 cm apart, parallel
        heading = rng.uniform(-0.4, 0.4)
        r = rng.uniform(0.025, 0.05)
        truth, centre, axis, t = _cylinder(rng, g, R, (0.1, 0.05), r, heading)
        objects.append(_object(rng, "roll", "cylinder", truth, {"y": [_r(t - 0.12), _r(t + 0.12)]}))
        paths["roll"] = lambda: _path(rng, "cylinder", t)
        side = np.array([np.cos(heading), np.sin(heading)]) * (r + rng.uniform(0.06, 0.1))
        a, cc = rng.uniform(0.03, 0.06), rng.uniform(0.02, 0.04)
        e = _on_table(g, R, 0.1 + side[0], 0.05 + side[1], cc)
        ex, ez, _, te = _axial(e, g["thx"], heading)
        objects.append(_object(rng, "bar", "elliptic_cylinder", {"px": ex, "pz": ez, "thx": g["thx"],
                                                                 "thy": 0.0, "thz": heading, "a": a, "c": cc},
                               {"y": [_r(te - 0.12), _r(te + 0.12)]}))
        paths["bar"] = lambda: _path(rng, "elliptic_cylinder", te)
    elif case == "weak curvature":  # a big ball and a flat dome, first contacts at their tops
        rb = rng.uniform(0.1, 0.15)
        c = _on_table(g, R, rng.uniform(0.1, 0.2), rng.uniform(0.1, 0.2), rb)
        objects.append(_object(rng, "globe", "sphere", {"px": c[0], "py": c[1], "pz": c[2], "r": rb}))
        paths["globe"] = lambda: _path(rng, "sphere", (0.4, 0.3), top=True)
        a, b, cc = rng.uniform(0.1, 0.15), rng.uniform(0.08, 0.12), rng.uniform(0.03, 0.05)
        d = _on_table(g, R, rng.uniform(-0.25, -0.1), rng.uniform(0.1, 0.25), cc)
        objects.append(_object(rng, "shell", "ellipsoid", {"px": d[0], "py": d[1], "pz": d[2],
                                                           "thz": _r(rng.uniform(-0.5, 0.5)), "a": a, "b": b, "c": cc}))
        paths["shell"] = lambda: _path(rng, "ellipsoid", (0.4, 0.3), top=True)
    else:  # "small tilts", "friction laws", "noise levels", "every kind": two of the other kinds
        others = [k for k in KINDS if k != "plane"]
        m = (i // len(CASES)) * 4 + i % len(CASES) - 4  # 0-11 over the family: every kind three times
        kinds = [others[(2 * m + j) % len(others)] for j in range(2)]
        for j, kind in enumerate(kinds):
            cell = (0.15 if j else -0.15, rng.uniform(0.1, 0.2))
            name = f"{kind}-{'ab'[j]}"
            truth, ext, first = _free(rng, kind, g, R, cell)
            objects.append(_object(rng, name, kind, truth, ext))
            paths[name] = (lambda kind=kind, first=first: _path(rng, kind, first))
    names = [o["name"] for o in objects]
    visits = names + [str(rng.choice(names))]
    strokes = []
    for k, name in enumerate(visits):
        d = _r(rng.uniform(2.5, 4.5))
        force = {"mean": _r(rng.uniform(5, 12)), "amplitude": _r(rng.uniform(1, 3)),
                 "ripple": _r(rng.uniform(0.5, 1.5))}
        st = {"object": name, "duration": d, "gap": 0.5 if k == 0 else _r(rng.uniform(0.8, 1.4)),
              "path": paths[name](), "tilt": _tilt(rng, case), "force": force}
        strokes.append(st)
    for o in objects:
        o["friction"] = _friction(rng, case)
    scale = (0.5, 2.0, 2.0)[i // len(CASES)] if case == "noise levels" else rng.uniform(0.7, 1.4)
    sensor = {k: float(f"{v * scale:.3g}") for k, v in SENSOR.items()}
    tilts = [st["tilt"].get("tilt_deg", [0, 40]) for st in strokes]
    tool_tilt = [0.0, 45.0] if case != "small tilts" else [0.0, max(t[1] for t in tilts)]
    name = f"{24 + i:02d}-{case.replace(' ', '_')}-" + "-".join(o["kind"] for o in objects[1:])
    c = _r(rng.uniform(0.08, 0.15))
    return name, {"probe_length": c, "probe_prior": {"width": 0.1, "offset": _r(rng.choice([-1, 1])
                                                                                  * rng.uniform(0.01, 0.035))},
                  "sensor": sensor, "tool": {"tilt_deg": tool_tilt}, "lift": _r(rng.uniform(0.10, 0.14)),
                  "objects": objects, "strokes": strokes}


def _free(rng, kind, g, R, cell):
    """An object of ``kind`` standing over the table at ``cell`` (x, y) with its body clear
    of it: (truth, extent, the path's w1 (centre, amplitude) or a cylinder's axial centre)."""
    s = {p: rng.uniform(0.04, 0.1) for p in "abc"}
    base = _on_table(g, R, cell[0], cell[1], 0.0)
    if kind in ("sphere", "ellipsoid"):
        shape = {"r": s["a"]} if kind == "sphere" else s
        h = s["a"] if kind == "sphere" else s["c"]
        p = base + np.array([0, 0, h + rng.uniform(0.0, 0.02)])
        angles = {} if kind == "sphere" else {"thz": rng.uniform(-0.5, 0.5)}
        return {"px": p[0], "py": p[1], "pz": p[2], **angles, **shape}, None, (0.5, 0.35)
    if kind in ("cylinder", "elliptic_cylinder"):
        r = s["a"] if kind == "cylinder" else s["c"]
        p = base + np.array([0, 0, r + rng.uniform(0.0, 0.02)])
        thz = rng.uniform(-0.4, 0.4)
        px, pz, _, t = _axial(p, 0.0, thz)
        shape = {"r": s["a"]} if kind == "cylinder" else {"a": s["a"], "c": s["c"], "thy": 0.0}
        return {"px": px, "pz": pz, "thz": thz, **shape}, {"y": [_r(t - 0.1), _r(t + 0.1)]}, t
    if kind == "hyperbolic_cylinder":  # the sheet x > 0 turned to face up, apex line above the table
        p = base + np.array([0, 0, s["a"] + 0.05])
        return ({"px": p[0], "pz": p[2], "thy": _r(-np.pi / 2), "a": s["a"], "c": s["c"]},
                {"x": [0.0, _r(s["a"] * 1.6)], "z": [-0.08, 0.08], "y": [-0.12, 0.12]}, 0.0)
    # hyperboloids and the cone: the first generator's sheets, over the table
    from .family import _shape
    shape, ext, w1 = _shape(rng, kind)
    p = base + np.array([0, 0, 0.12])
    return {"px": p[0], "py": p[1], "pz": p[2], **shape}, ext or None, w1 or (0.35, 0.3)
