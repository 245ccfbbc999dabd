"""Synthetic demonstrations of a scene the user describes (``docs/interfaces.md``,
"Scene file").

A scene is a plain dict (the JSON of ``quadpf synth``): objects of any kind with their
true pose, shape, physical extent and prior, the strokes of the probe over their
surfaces, the tool's tilt and roll, friction, the sensor's noise and the prior's noise
model. :func:`synthesize` turns it into a ``Demonstration`` with its prior and its ground
truth (``golden.model.demonstration``), pure NumPy and deterministic per seed; the
built-in demonstration (``demo.py``) is one such scene.

Geometry. Each object's surface is f = sum_i l_i x_i^2 + delta = 0 in its frame {e}
(kinds.py), free space f > 0; the physical body is the solid f <= 0 cut to the box
``extent`` of {e}. A stroke's path runs in two surface coordinates (w1, w2) of the
touched kind:

- plane: X = (w1, w2, 0) in m;
- sphere, ellipsoid, hyperboloid1, hyperboloid2, cone (about {e}'s z axis):
  X = (a g(w1) cos w2, b g(w1) sin w2, c h(w1)), w2 the azimuth, (g, h) = (sin, cos)
  (w1 the polar angle), (cosh, sinh) (the one-sheet hyperboloid, w1 = 0 at the throat),
  (sinh, cosh) (the sheet z > 0 of the two-sheet one, seen from inside its bowl), (|t|, t)
  (the cone, z = c w1; one nappe, away from the apex);
- cylinder, elliptic_cylinder, hyperbolic_cylinder (axis y): X = (a g(w1), w2, c h(w1)),
  (g, h) = (sin, cos) (w1 the angle from +z toward +x) or (cosh, sinh) (the sheet x > 0).

Paths over the progress s in [0, 1]: "lissajous" and "rosette" (sinusoidal sweeps),
"wander" (a smooth random curve over the patch) and "zigzag" (a raster of sweeps across
w1 while w2 advances). The probe axis -z_t is the outward normal n tilted by |tau|
toward tau1 u1 + tau2 u2 (u1 the direction of increasing w1, u2 = n x u1) and rolled
about itself by psi, the heading of x_t. Tilt laws: "rotating" (an oscillating angle
whose direction turns), "lean" (back toward w1 = 0), "drift" (angle and direction as
smooth random processes).

Contact model: F = phi n + F_t, M = (c z_t) x F, both in {t}; F_t, the friction at the
tip, follows the stroke's law (the stroke's own, else its object's, else the scene's):

- "smooth", the paper's: Coulomb against the tangential tip velocity v_t, saturated
  below V_SAT so that it fades where the tip hardly moves: F_t = -mu phi v_t /
  sqrt(|v_t|^2 + V_SAT^2) (a viscous-like regularisation, as filters usually assume);
- "coulomb": dry friction at full strength at any speed, F_t = -mu phi v_t / |v_t|; where
  the tip does not move, the direction of the nearest moving sample of the stroke;
- "stick_slip": a tip that sticks (static mu_static >= kinetic mu) and jerks free: once
  every period it stays put for stick s (the tool with it) while the tangential load
  builds from mu phi to mu_static phi against the direction it is about to move, then
  slips, Coulomb at mu, catching up so that the stroke covers its path in its duration;
- "variation" (with any law): a surface of uneven roughness, mu (and mu_static) scaled
  by 1 + variation sin(2 pi cycles s + phase) along the path.

Randomness. Each stroke draws 10 uniform numbers j in [-1, 1] (its jitter), in stroke
order; the path takes them first (each non-zero amplitude or phase jitter one, in the
order w1 then w2; a wander or zigzag none), the tilt the next two, the roll j[6], j[7],
the force's phases j[8], j[9]. The measurement noise is drawn after all strokes. What
only the newer laws need (a wander's curve, a drift's processes, a variation's phase)
comes from generators of its own, np.random.default_rng((seed, 1, stroke index, use))
with use 0 (path), 1 (tilt), 2 (friction): they never shift the jitters or the noise
(a scene without them draws exactly what it drew before), nor one another.
"""
from dataclasses import dataclass

import numpy as np

from ..model.contact import closest_point
from ..model.demonstration import Demonstration, Truth
from ..model.frames import R_to_quat, euler_to_R, rotvec_to_R
from ..model.kinds import COL, KINDS, MIN_SEMI_AXIS, PARAMS, shape_terms
from ..model.prior import NO_CONTACT, Noise, ObjectPrior, Prior

__all__ = ["SceneError", "DEFAULTS", "check_scene", "synthesize"]

CLEARANCE = 0.005  # m, the least distance of the probe to an object it does not touch
APEX_CLEARANCE = 0.01  # m, the least distance of a cone stroke's tip to the apex
SHAFT = np.linspace(0.0, 1.0, 11)  # points of the probe checked, tip (0) to tool origin (1)
V_SAT = 1e-3  # m/s, smooth saturation of the friction direction at tiny speeds ("smooth")
V_STILL = 1e-9  # m/s, below it the tip does not move ("coulomb", "stick_slip": a borrowed direction)
ZIGZAG_ROUND = 0.98  # a zigzag's triangle wave arcsin(k sin x) / arcsin(k): corners rounded by 1 - k
WAVE_GRID = np.linspace(0.0, 1.0, 2001)  # where a random wave's peak is sought (then refined)
FRICTION_LAWS = ("smooth", "coulomb", "stick_slip")
EASE = 0.12  # fraction of a stroke over which its speed ramps up (and down)
TILT_PHASE = 0.3  # rad, the phase jitter of the tilt and roll oscillations
DIP_EDGE, DIP_SPAN = 0.05, 0.18  # s, a dip's ramps and its whole length (0.08 s held low)
AZIMUTHAL = ("sphere", "ellipsoid", "hyperboloid1", "hyperboloid2", "cone")
AXIAL = ("cylinder", "elliptic_cylinder", "hyperbolic_cylinder")

# The scene's defaults (mirrored by quadpf/schemas/scene.schema.json's "default"s).
DEFAULTS = {
    "rate": 100.0, "probe_length": 0.1, "probe_prior": {"width": 0.1, "offset": 0.02},
    "friction": 0.25, "approach": 0.04, "lift": 0.08, "end_gap": 0.5,
    "sensor": {"position": 90e-6, "rotation": 0.5e-3, "force": 0.3, "torque": 0.02},
    "tool": {"tilt_deg": [5.0, 35.0], "tilt_cycles": 2.0, "tilt_turns": 1.25,
             "roll_deg": [-40.0, 40.0], "roll_sweep_deg": 20.0, "roll_cycles": 0.75},
    "stroke": {"duration": 5.0, "gap": 1.2, "first_gap": 0.5},
    "force": {"mean": 10.0, "amplitude": 3.0, "frequency": 0.4, "ripple": 1.5, "ripple_frequency": 1.1,
              "ramp": 0.1, "dips": [], "dip_force": 1.0},
    "lean": {"lean": -0.3, "wobble_deg": 7.0, "wobble_cycles": 2.0, "side_deg": 25.0, "side_cycles": 1.5},
    "lissajous": {"cycles": [1.0, 1.5], "phase": [np.pi / 2, 0.0],
                  "jitter": [0.03, 0.03], "phase_jitter": 0.15},
    "rosette": {"lobes": 3, "azimuth": 0.0, "turns": 1.0, "jitter": 0.03, "phase_jitter": 0.15},
    "wander": {},
    "zigzag": {"cycles": 3.0},
    "drift": {"turns": 0.5, "wiggle_deg": 30.0},  # its tilt_deg: the tool's
    "friction_law": {"law": "smooth", "variation": 0.0, "cycles": 1.0},  # its mu: the enclosing friction's
    "stick_slip": {"stick": 0.15, "period": 0.6},  # and mu_static, required
    "extent": 0.15,  # m: the half-width of each axis of the box that cuts a body, plane excepted
    "prior_width": {"position": 0.16, "angle": 0.2, "shape": 0.08},
    "prior_offset": 0.2,  # of the width: a defaulted prior box is never centred on the truth
}
# Per kind: the default shape, and the centre and amplitude of (w1, w2) of a patch of the
# sheet a probe from above reaches (a rosette takes the w1 values).
PATCH = {
    "plane": ("lissajous", [0.0, 0.0], [0.04, 0.04]),
    "sphere": ("rosette", [0.5, 0.0], [0.4, np.pi]),
    "ellipsoid": ("rosette", [0.5, 0.0], [0.4, np.pi]),
    "hyperboloid1": ("rosette", [-0.6, 0.0], [0.4, np.pi]),
    "hyperboloid2": ("rosette", [0.35, 0.0], [0.3, np.pi]),
    "cone": ("rosette", [-0.7, 0.0], [0.3, np.pi]),
    "cylinder": ("lissajous", [0.0, 0.0], [0.8, 0.05]),
    "elliptic_cylinder": ("lissajous", [0.0, 0.0], [0.8, 0.05]),
    "hyperbolic_cylinder": ("lissajous", [-0.6, 0.0], [0.4, 0.05]),
}


class SceneError(ValueError):
    """A fault of a scene beyond its schema, at ``where``: the JSON path (keys and indices)
    of the value, or of the key when ``key``, so that a reader can locate it in the file."""

    def __init__(self, where, message, key=False):
        super().__init__(tuple(where), message)
        self.where, self.message, self.key = tuple(where), message, key

    def __str__(self):
        path = "".join(f"[{p}]" if isinstance(p, int) else f".{p}" for p in self.where).lstrip(".")
        return f"{path}: {self.message}" if path else self.message


# --------------------------------------------------------------------------- the scene checked

@dataclass(frozen=True)
class _Body:
    """One object: its truth, frame, cutting box (in {e}) and prior box."""
    name: str
    kind: object  # kinds.Kind
    params: dict  # the kind's parameters, prior-file names
    R: np.ndarray
    p: np.ndarray
    lo: np.ndarray  # (3,) the box cutting the solid, in {e} (+-inf: not cut)
    hi: np.ndarray
    ranges: dict  # parameter -> (low, high)

    @property
    def semi(self):
        g = self.params
        return (g["r"],) * 3 if "r" in g else (g.get("a", 0.0), g.get("b", 0.0), g.get("c", 0.0))

    def clearance(self, X):
        """A lower bound of the distance of world points X (N, 3) to the body, negative
        inside it: max(signed distance to the solid, signed distance to the box)."""
        q = (X - self.p) @ self.R
        if self.kind.is_plane:
            sd = q[:, 2]
        else:
            row = np.zeros((1, len(PARAMS)))
            row[0, COL["a"]:] = self.semi
            l, delta = shape_terms(np.full(1, self.kind.code), row)
            sd = closest_point(q, l[0], delta[0])[1]
        d = np.maximum(self.lo - q, q - self.hi)
        box = np.linalg.norm(np.maximum(d, 0.0), axis=1) + np.minimum(d.max(axis=1), 0.0)
        return np.maximum(sd, box)


def _merged(defaults, given):
    return {**defaults, **(given or {})}


def _range(spec, truth, width, where, label):
    """(low, high) of a prior given as [low, high] or {width, offset} around the truth."""
    if isinstance(spec, (list, tuple)):
        lo, hi = float(spec[0]), float(spec[1])
        if lo > hi:
            raise SceneError(where, f"{label}: prior low {lo!r} is greater than high {hi!r}")
    else:
        w = float(spec.get("width", width)) if spec else width
        off = float(spec.get("offset", DEFAULTS["prior_offset"] * w)) if spec else DEFAULTS["prior_offset"] * w
        lo, hi = truth + off - 0.5 * w, truth + off + 0.5 * w
    if not lo <= truth <= hi:
        raise SceneError(where, f"{label}: the true value {truth!r} lies outside its prior box [{lo!r}, {hi!r}]")
    return lo, hi


def _body(i, obj):
    where = ("objects", i)
    kind = KINDS[obj["kind"]]
    label = f"object {obj['name']!r} ({kind.name})"
    for key in obj:
        if (key in PARAMS or key == "r") and key not in kind.params:
            raise SceneError(where + (key,), f"{label}: parameter {key!r} does not matter for a {kind.name}; "
                             f"its parameters are {', '.join(kind.params)}", key=True)
    params = {}
    for p in kind.params:
        if p in ("r", "a", "b", "c"):
            if p not in obj:
                raise SceneError(where, f"{label} lacks its shape parameter {p!r}")
            if obj[p] < MIN_SEMI_AXIS:
                raise SceneError(where + (p,), f"{label}: {p} must be at least {MIN_SEMI_AXIS} m")
        params[p] = float(obj.get(p, 0.0))
    prior = obj.get("prior", {})
    for key in prior:
        if key not in kind.params:
            raise SceneError(where + ("prior", key), f"{label}: prior for {key!r}, which does not matter for "
                             f"a {kind.name}; its parameters are {', '.join(kind.params)}", key=True)
    ranges = {}
    for p in kind.params:
        at = where + ("prior", p)
        if kind.name == "cone" and p == "c":  # scale invariance: the cone's scale is held
            if p in prior and _range(prior[p], params[p], 0.0, at, f"{label}: c") != (params[p], params[p]):
                raise SceneError(at, f"{label}: a cone is the same surface for a, b, c scaled together, so its "
                                 f"scale is held: the prior of c must be [c, c] = [{params[p]!r}, {params[p]!r}]")
            ranges[p] = (params[p], params[p])
            continue
        group = "shape" if p in ("r", "a", "b", "c") else "angle" if p.startswith("th") else "position"
        ranges[p] = _range(prior.get(p), params[p], DEFAULTS["prior_width"][group], at, f"{label}: {p}")
    lo = np.full(3, -np.inf if kind.is_plane else -DEFAULTS["extent"])  # a plane is the unbounded ground
    hi = -lo
    for axis, (a, b) in obj.get("extent", {}).items():
        if not a < b:
            raise SceneError(where + ("extent", axis), f"{label}: extent {axis}: low {a!r} must be below high {b!r}")
        lo["xyz".index(axis)], hi["xyz".index(axis)] = a, b
    pose = [params.get(p, 0.0) for p in PARAMS[:6]]
    return _Body(obj["name"], kind, params, euler_to_R(*pose[3:]), np.array(pose[:3]), lo, hi, ranges)


def _friction(spec, mu, where, label):
    """A friction law with its defaults, checked: ``spec`` a number (the smooth law with
    that mu) or an object whose mu defaults to ``mu``, the enclosing level's. The law
    keeps ``at``, where it is given, to locate the checks of the strokes it applies to."""
    if not isinstance(spec, dict):
        if not spec >= 0:
            raise SceneError(where, f"{label}: mu must be >= 0, got {spec!r}")
        return {**DEFAULTS["friction_law"], "mu": float(spec), "at": where}
    law = spec.get("law", "smooth")
    if law not in FRICTION_LAWS:
        raise SceneError(where + ("law",), f"{label}: unknown friction law {law!r}; the laws are "
                         f"{', '.join(FRICTION_LAWS)}")
    keys = ["law", "mu", *DEFAULTS["friction_law"]] + (["mu_static", *DEFAULTS["stick_slip"]] if law == "stick_slip"
                                                       else [])
    for key in spec:
        if key not in keys:
            raise SceneError(where + (key,), f"{label}: {key!r} is not a key of the {law} law; its keys are "
                             f"{', '.join(dict.fromkeys(keys))}", key=True)
    f = {**DEFAULTS["friction_law"], "mu": mu, **(DEFAULTS["stick_slip"] if law == "stick_slip" else {}), **spec}
    f = {k: v if k == "law" else float(v) for k, v in f.items()}

    def at(key):
        return where + (key,) if key in spec else where

    if not f["mu"] >= 0:
        raise SceneError(at("mu"), f"{label}: mu must be >= 0, got {f['mu']!r}")
    if not 0 <= f["variation"] <= 1:
        raise SceneError(at("variation"), f"{label}: variation must lie in [0, 1], got {f['variation']!r}")
    if not f["cycles"] >= 0:
        raise SceneError(at("cycles"), f"{label}: cycles must be >= 0, got {f['cycles']!r}")
    if law == "stick_slip":
        if "mu_static" not in spec:
            raise SceneError(where, f"{label}: the stick_slip law lacks its static coefficient 'mu_static'")
        if not f["mu_static"] >= f["mu"]:
            raise SceneError(at("mu_static"), f"{label}: mu_static {f['mu_static']!r} is below the kinetic mu "
                             f"{f['mu']!r}; a stuck tip holds at least what a sliding one does")
        if not f["period"] > 0:
            raise SceneError(at("period"), f"{label}: period must be > 0, got {f['period']!r}")
        if not 0 <= f["stick"] < f["period"]:
            raise SceneError(at("stick"), f"{label}: stick {f['stick']!r} s must lie in [0, period) = [0, "
                             f"{f['period']!r}) s: the tip must slip in each period")
    return {**f, "at": where}


def _tilt_range(k, law, tool):
    """Check a stroke's own tilt_deg: ordered and inside the tool's."""
    lo, hi = law["tilt_deg"]
    where = ("strokes", k, "tilt", "tilt_deg")
    if lo > hi:
        raise SceneError(where, f"stroke {k + 1}: tilt low {lo!r} is greater than high {hi!r}")
    if lo < tool["tilt_deg"][0] or hi > tool["tilt_deg"][1]:
        raise SceneError(where, f"stroke {k + 1}: tilt range [{lo!r}, {hi!r}] deg leaves the "
                         f"tool's tilt_deg {list(tool['tilt_deg'])!r}")
    return law


def _tilt_law(k, stroke, tool):
    """The stroke's tilt law with its defaults: the tool's rotating law unless it says."""
    law = stroke.get("tilt")
    name = (law or {}).get("law", "rotating")
    if name == "rotating":
        return _tilt_range(k, _merged({"law": "rotating", "tilt_deg": tool["tilt_deg"], "cycles": tool["tilt_cycles"],
                                       "turns": tool["tilt_turns"]}, law), tool)
    if name == "drift":
        return _tilt_range(k, _merged({"law": "drift", "tilt_deg": tool["tilt_deg"], **DEFAULTS["drift"]}, law), tool)
    if name == "lean":
        return _merged({"law": "lean", **DEFAULTS["lean"]}, law)
    raise SceneError(("strokes", k, "tilt", "law"), f"stroke {k + 1}: unknown tilt law {name!r}; the laws are "
                     f"rotating, lean, drift")


def _path(k, stroke, body):
    """The stroke's path with its defaults (PATCH, DEFAULTS), checked against the kind."""
    kind = body.kind.name
    given = stroke.get("path") or {}
    shape, centre, amplitude = PATCH[kind]
    shape = given.get("shape", shape)
    if shape not in ("lissajous", "rosette", "wander", "zigzag"):
        raise SceneError(("strokes", k, "path", "shape"), f"stroke {k + 1}: unknown path shape {shape!r}; the "
                         f"shapes are lissajous, rosette, wander, zigzag")
    if shape == "rosette" and kind not in AZIMUTHAL:
        raise SceneError(("strokes", k, "path", "shape"), f"stroke {k + 1}: a rosette runs round an azimuth; "
                         f"a {kind} has none (use a lissajous)")
    if shape == "rosette":
        return {"shape": shape, "centre": centre[0], "amplitude": amplitude[0], **DEFAULTS["rosette"], **given}
    return {"shape": shape, "centre": centre, "amplitude": amplitude, **DEFAULTS[shape], **given}


def _force(k, stroke, duration, noise):
    f = _merged(DEFAULTS["force"], stroke.get("force"))
    where = ("strokes", k, "force")
    low = f["mean"] - abs(f["amplitude"]) - abs(f["ripple"])
    if low <= 0.0:
        raise SceneError(where, f"stroke {k + 1}: the normal force mean - |amplitude| - |ripple| = {low:.3g} N; it "
                         f"must stay positive")
    if f["mean"] + abs(f["amplitude"]) + abs(f["ripple"]) > noise.max_force:
        raise SceneError(where, f"stroke {k + 1}: the normal force exceeds the prior's max_force "
                         f"{noise.max_force:g} N")
    if 2 * f["ramp"] > duration:
        raise SceneError(where + ("ramp",), f"stroke {k + 1}: ramps of {f['ramp']!r} s do not fit in {duration!r} s")
    for m, dip in enumerate(f["dips"]):
        if not f["ramp"] <= dip <= duration - f["ramp"] - DIP_SPAN:
            raise SceneError(where + ("dips", m), f"stroke {k + 1}: a dip at {dip!r} s must lie in [ramp, duration - "
                             f"ramp - {DIP_SPAN}] = [{f['ramp']!r}, {duration - f['ramp'] - DIP_SPAN:.3f}] s")
    return f


@dataclass(frozen=True)
class _Plan:
    """A scene with its defaults filled in and its static checks passed."""
    rate: float
    c: float
    c_range: tuple
    mu: float  # the scene's friction mu (every sample's but those of strokes with another)
    sensor: dict
    noise: Noise
    tool: dict
    approach: float
    end_gap: float
    bodies: tuple
    strokes: tuple  # dicts: body (index), duration, gap, lift, path, tilt, force, friction, given (its keys)


def check_scene(scene):
    """Check a (schema-valid) scene beyond its schema; returns its plan (the defaults
    filled in; internal) or raises :class:`SceneError`. What depends on the seed
    (clearances, extents, tilts) is checked by :func:`synthesize`."""
    sensor = _merged(DEFAULTS["sensor"], scene.get("sensor"))
    noise = Noise(**{"unloaded_force": sensor["force"], "unloaded_torque": sensor["torque"],
                     **{k: float(v) for k, v in scene.get("noise", {}).items()}})
    c = float(scene.get("probe_length", DEFAULTS["probe_length"]))
    c_range = _range(scene.get("probe_prior", DEFAULTS["probe_prior"]), c, 0.1, ("probe_prior",), "probe_length")
    tool = _merged(DEFAULTS["tool"], scene.get("tool"))
    for key in ("tilt_deg", "roll_deg"):
        lo, hi = tool[key]
        if lo > hi:
            raise SceneError(("tool", key), f"tool {key}: low {lo!r} is greater than high {hi!r}")
    if tool["roll_sweep_deg"] > 0.5 * (tool["roll_deg"][1] - tool["roll_deg"][0]):
        raise SceneError(("tool", "roll_sweep_deg"), f"tool roll_sweep_deg {tool['roll_sweep_deg']!r} exceeds half "
                         f"the range of roll_deg {list(tool['roll_deg'])!r}")
    friction = _friction(scene.get("friction", DEFAULTS["friction"]), DEFAULTS["friction"], ("friction",), "friction")
    names = {}
    bodies, frictions = [], []
    for i, obj in enumerate(scene["objects"]):
        if obj["name"] in names:
            raise SceneError(("objects", i, "name"), f"duplicate name {obj['name']!r} (also object "
                             f"{names[obj['name']] + 1})")
        names[obj["name"]] = i
        bodies.append(_body(i, obj))
        frictions.append(friction if "friction" not in obj else
                         _friction(obj["friction"], friction["mu"], ("objects", i, "friction"),
                                   f"object {obj['name']!r}: friction"))
    rate = float(scene.get("rate", DEFAULTS["rate"]))
    strokes = []
    for k, st in enumerate(scene["strokes"]):
        if st["object"] not in names:
            raise SceneError(("strokes", k, "object"), f"stroke {k + 1}: unknown object {st['object']!r}; the "
                             f"objects are {', '.join(map(repr, names))}")
        b = names[st["object"]]
        duration = float(st.get("duration", DEFAULTS["stroke"]["duration"]))
        gap = float(st.get("gap", DEFAULTS["stroke"]["gap" if k else "first_gap"]))
        if k and int(round(gap * rate)) < 1:
            raise SceneError(("strokes", k, "gap"), f"stroke {k + 1}: a gap of {gap!r} s holds no sample at "
                             f"{rate:g} Hz; strokes must be apart")
        if int(round(duration * rate)) < 3:
            raise SceneError(("strokes", k, "duration"), f"stroke {k + 1}: too short for {rate:g} Hz")
        fr = frictions[b]
        if "friction" in st:
            fr = _friction(st["friction"], fr["mu"], ("strokes", k, "friction"), f"stroke {k + 1}: friction")
        if fr["law"] == "stick_slip" and not fr["stick"] < int(round(duration * rate)) / rate:
            raise SceneError(fr["at"] + ("stick",), f"stroke {k + 1}: a stick of {fr['stick']!r} s does not fit in "
                             f"its {duration!r} s")
        strokes.append({"body": b, "duration": duration, "gap": gap,
                        "lift": float(st.get("lift", scene.get("lift", DEFAULTS["lift"]))),
                        "path": _path(k, st, bodies[b]), "tilt": _tilt_law(k, st, tool),
                        "force": _force(k, st, duration, noise), "friction": fr, "given": st})
    return _Plan(rate=rate, c=c, c_range=c_range, mu=friction["mu"],
                 sensor=sensor, noise=noise, tool=tool, approach=float(scene.get("approach", DEFAULTS["approach"])),
                 end_gap=float(scene.get("end_gap", DEFAULTS["end_gap"])), bodies=tuple(bodies),
                 strokes=tuple(strokes))


# --------------------------------------------------------------------------- paths and tool

def _smoothstep(x):
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def _ease(u, e=EASE):
    """Time warp of a contact, s(0)=0, s(1)=1: speed ramps up/down smoothly over e."""
    def S(x):  # integral of the smoothstep
        return x**3 - 0.5 * x**4

    F = e * S(np.clip(u / e, 0, 1)) + np.clip(u - e, 0, 1 - 2 * e) + e * (0.5 - S(np.clip((1 - u) / e, 0, 1)))
    return F / (1.0 - e)


def _stick_slip(u, T, law):
    """The time warp of a stick-slip stroke of T s at its samples' times u T (u in (0, 1)):
    (the path's time as a fraction, stuck?, the fraction of the stick elapsed). Period m
    starts at m period (the last period takes the rest of the stroke): stuck for stick s,
    then it slips through the period's path in the rest of it along a smoothstep, so the
    speed stays finite (at most 1.5 period / (period - stick) times the unwarped) and the
    stroke still ends at its end."""
    S, P = law["stick"], law["period"]
    K = max(1, int(np.floor(T / P + 1e-9)))
    tau = u * T
    m = np.minimum(np.floor(tau / P), K - 1)  # each sample's period
    a = m * P
    L = np.where(m == K - 1, T - a, P)
    x = a + L * _smoothstep((tau - a - S) / (L - S))
    stuck = tau - a < S
    return x / T, stuck, np.clip((tau - a) / S, 0.0, 1.0) if S > 0 else np.zeros_like(u)


def _sin(f, s, ph):
    return np.sin(2 * np.pi * f * s + ph)


def _wave(rng, counts, cycles):
    """A random smooth wave g(s) on [0, 1]: the sum of counts[0]-counts[1] sinusoids of
    frequencies uniform in ``cycles`` (per stroke) and uniform phases, scaled so that
    max |g| over [0, 1] is 1 (the peak found on a grid, refined by Newton steps)."""
    m = int(rng.integers(counts[0], counts[1] + 1))
    w, ph = 2 * np.pi * rng.uniform(*cycles, m), rng.uniform(0.0, 2 * np.pi, m)

    def g(s, d=0):  # the d-th derivative
        return (w ** d * np.sin(np.multiply.outer(s, w) + ph + 0.5 * d * np.pi)).sum(-1)

    G = np.abs(g(WAVE_GRID))
    i = int(np.argmax(G))
    lo, hi = WAVE_GRID[max(i - 1, 0)], WAVE_GRID[min(i + 1, len(WAVE_GRID) - 1)]
    x = WAVE_GRID[i]
    for _ in range(4):
        g2 = g(x, 2)
        if g2 != 0:
            x = min(max(x - g(x, 1) / g2, lo), hi)
    peak = max(G[i], abs(g(x)))
    return lambda s: np.clip(g(s) / peak, -1.0, 1.0)


def _coordinates(path, s, draw, gen):
    """Surface coordinates (w1, w2) along a path over the stroke's progress s in [0, 1]:
    a Lissajous sweep w_i = centre_i + amplitude_i sin(2 pi cycles_i s + phase_i); a
    rosette w1 = centre - amplitude cos(2 pi lobes s), w2 = azimuth + 2 pi turns s; a
    wander w_i = centre_i + amplitude_i g_i(s), g_i a random wave of 3-5 sinusoids of
    0.5-3 cycles (a hand exploring the patch at will); or a zigzag, a raster: w1 =
    centre_1 + amplitude_1 tri(s), a triangle wave of ``cycles`` sweeps with rounded
    corners, while w2 = centre_2 + amplitude_2 (2 s - 1) advances."""
    if path["shape"] == "wander":
        rng = gen(0)
        return [c + a * _wave(rng, (3, 5), (0.5, 3.0))(s) for c, a in zip(path["centre"], path["amplitude"])]
    if path["shape"] == "zigzag":
        (c1, c2), (a1, a2) = path["centre"], path["amplitude"]
        k = ZIGZAG_ROUND
        tri = np.arcsin(k * np.sin(np.pi * path["cycles"] * s - 0.5 * np.pi)) / np.arcsin(k)
        return c1 + a1 * tri, c2 + a2 * (2 * s - 1)
    if path["shape"] == "rosette":
        w1 = path["centre"] - path["amplitude"] * (1 + draw(path["jitter"])) * np.cos(2 * np.pi * path["lobes"] * s)
        return w1, path["azimuth"] + draw(path["phase_jitter"]) + 2 * np.pi * path["turns"] * s
    return [c + a * (1 + draw(ja)) * _sin(f, s, ph + draw(path["phase_jitter"]))
            for c, a, f, ph, ja in zip(path["centre"], path["amplitude"], path["cycles"], path["phase"],
                                       path["jitter"])]


# (g, h, g', h') of each kind's profile in w1 (the module's docstring).
_PROFILES = {
    "ellipsoid": lambda w: (np.sin(w), np.cos(w), np.cos(w), -np.sin(w)),
    "elliptic_cylinder": lambda w: (np.sin(w), np.cos(w), np.cos(w), -np.sin(w)),
    "hyperboloid1": lambda w: (np.cosh(w), np.sinh(w), np.sinh(w), np.cosh(w)),
    "hyperbolic_cylinder": lambda w: (np.cosh(w), np.sinh(w), np.sinh(w), np.cosh(w)),
    "hyperboloid2": lambda w: (np.sinh(w), np.cosh(w), np.cosh(w), np.sinh(w)),
    "cone": lambda w: (np.abs(w), w, np.sign(w), np.ones_like(w)),
}


def _surface(b, w1, w2):
    """Tip X, outward normal n and tangents u1 (along w1), u2 = n x u1, in the world."""
    R, p, kind = b.R, b.p, b.kind.name
    z = 0 * w1
    if kind == "plane":
        X = p + np.stack([w1, w2, z], -1) @ R.T
        n, u1, u2 = (np.broadcast_to(R[:, k], X.shape) for k in (2, 0, 1))
        return X, n, u1, u2
    if kind == "sphere":  # closed forms; a sphere has no angles
        cr, sr, cl, sl = np.cos(w1), np.sin(w1), np.cos(w2), np.sin(w2)
        n = np.stack([sr * cl, sr * sl, cr], -1)
        u1 = np.stack([cr * cl, cr * sl, -sr], -1)  # down the meridian
        u2 = np.stack([-sl, cl, 0 * sl], -1)  # along the parallel
        return p + b.params["r"] * n, n, u1, u2
    if kind == "cylinder":  # closed forms; u1 round the axis, away from the top for w1 > 0
        r, c, sn = b.params["r"], np.cos(w1), np.sin(w1)
        X = p + np.stack([r * sn, w2, r * c], -1) @ R.T
        return (X, np.stack([sn, z, c], -1) @ R.T, np.stack([c, z, -sn], -1) @ R.T,
                np.broadcast_to(R[:, 1], X.shape))
    a, bb, c = b.semi
    g, h, dg, dh = _PROFILES[kind](w1)
    if kind in AXIAL:
        Xe, T1 = np.stack([a * g, w2, c * h], -1), np.stack([a * dg, z, c * dh], -1)
    else:
        cl, sl = np.cos(w2), np.sin(w2)
        Xe = np.stack([a * g * cl, bb * g * sl, c * h], -1)
        T1 = np.stack([a * dg * cl, bb * dg * sl, c * dh], -1)
    l, _ = shape_terms(np.full(1, b.kind.code), np.r_[np.zeros(6), a, bb, c][None])
    n = l[0] * Xe
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    u1 = T1 - (T1 * n).sum(-1, keepdims=True) * n
    u1 /= np.linalg.norm(u1, axis=-1, keepdims=True)
    return p + Xe @ R.T, n @ R.T, u1 @ R.T, np.cross(n, u1) @ R.T


def _tau(law, s, w1, j, gen):
    """The tilt (rad) as a vector in (u1, u2): "rotating", a magnitude oscillating over
    tilt_deg with a direction turning ``turns`` times; "lean", back toward w1 = 0 by
    lean * w1 with a wobble along u1 and a sway along u2; "drift", a hand whose tilt
    wanders: the angle mid + half h(s) over tilt_deg and the direction beta0 + 2 pi
    turns s + wiggle_deg w(s), h and w random waves of 2-3 sinusoids of 1-3 cycles."""
    if law["law"] == "drift":
        rng = gen(1)
        lo, hi = np.deg2rad(law["tilt_deg"])
        h = _wave(rng, (2, 3), (1.0, 3.0))(s)
        beta = rng.uniform(0.0, 2 * np.pi) + 2 * np.pi * law["turns"] * s
        beta = beta + np.deg2rad(law["wiggle_deg"]) * _wave(rng, (2, 3), (1.0, 3.0))(s)
        A = np.clip(0.5 * (lo + hi) + 0.5 * (hi - lo) * h, lo, hi)
        return A[:, None] * np.stack([np.cos(beta), np.sin(beta)], -1)
    if law["law"] == "rotating":
        lo, hi = law["tilt_deg"]
        A = np.deg2rad(0.5 * (lo + hi)) + np.deg2rad(0.5 * (hi - lo)) * _sin(law["cycles"], s, TILT_PHASE * j[0])
        beta = np.pi * j[1] + 2 * np.pi * law["turns"] * s
        return A[:, None] * np.stack([np.cos(beta), np.sin(beta)], -1)
    wobble = np.deg2rad(law["wobble_deg"]) * _sin(law["wobble_cycles"], s, TILT_PHASE * j[0])
    side = np.deg2rad(law["side_deg"]) * _sin(law["side_cycles"], s, TILT_PHASE * j[1])
    return np.stack([law["lean"] * w1 + wobble, side], -1)


def _tool_frame(z, psi):
    """Rotation with probe axis z (N,3); x_t is the horizontal direction psi made normal to
    z. Also the norm of x before normalising (near 0: z along that direction)."""
    h = np.stack([np.cos(psi), np.sin(psi), 0 * psi], -1)
    x = h - (h * z).sum(-1, keepdims=True) * z
    norm = np.linalg.norm(x, axis=-1, keepdims=True)
    x /= norm
    return np.stack([x, np.cross(z, x), z], -1), norm


def _contact(plan, st, s, j, gen):
    """Tip X, normal n, tool rotation R and the coordinates (w1, w2) along one stroke;
    ``gen(use)`` the stroke's own generator for ``use`` (the module's "Randomness")."""
    cursor = iter(range(len(j)))

    def draw(scale):
        return scale * j[next(cursor)] if scale else 0.0

    b = plan.bodies[st["body"]]
    w1, w2 = _coordinates(st["path"], s, draw, gen)
    X, n, u1, u2 = _surface(b, w1, w2)
    k = next(cursor)
    tau = _tau(st["tilt"], s, w1, j[k:k + 2], gen)
    A = np.linalg.norm(tau, axis=-1, keepdims=True)
    d = np.cos(A) * n + np.sinc(A / np.pi) * (tau[:, :1] * u1 + tau[:, 1:] * u2)
    lo, hi = plan.tool["roll_deg"]
    half, sweep = np.deg2rad(0.5 * (hi - lo)), np.deg2rad(plan.tool["roll_sweep_deg"])
    psi = np.deg2rad(0.5 * (lo + hi)) + (half - sweep) * j[6] + sweep * _sin(plan.tool["roll_cycles"], s,
                                                                               TILT_PHASE * j[7])
    R, norm = _tool_frame(-d, psi)
    return X, n, R, (w1, w2), norm[:, 0]


def _log(R):
    """Rotation vector of a rotation matrix (3,3)."""
    q = R_to_quat(R)
    sv = np.linalg.norm(q[1:])
    return q[1:] * (2 * np.arctan2(sv, q[0]) / sv) if sv > 1e-12 else np.zeros(3)


def _dry_friction(law, v_t, n, scale, stuck, r):
    """mu v_t / |v_t| per sample of a stroke for the "coulomb" and "stick_slip" laws (mu
    the law's times ``scale``, its variation): full strength at any speed. Where the tip does
    not move, the direction of the nearest moving sample; where stuck, that of the next
    one (where the tip is about to go) and mu grows to mu_static over the stick (r its
    elapsed fraction); both made tangent at the sample. None moves: no friction."""
    speed = np.linalg.norm(v_t, axis=-1)
    moving = speed > V_STILL if stuck is None else (speed > V_STILL) & ~stuck
    d = np.zeros_like(v_t)
    if not moving.any():
        return d
    d[moving] = v_t[moving] / speed[moving, None]
    idx = np.flatnonzero(moving)
    i = np.arange(len(v_t))
    pos = np.searchsorted(idx, i)
    nxt, prv = idx[np.minimum(pos, len(idx) - 1)], idx[np.maximum(pos - 1, 0)]
    src = np.where(np.abs(nxt - i) < np.abs(i - prv), nxt, prv)
    if stuck is not None:
        src = np.where(stuck, nxt, src)
    still = ~moving
    b = d[src[still]]
    b = b - (b * n[still]).sum(-1, keepdims=True) * n[still]
    norm = np.linalg.norm(b, axis=-1, keepdims=True)
    d[still] = np.where(norm > 0, b / np.where(norm > 0, norm, 1.0), 0.0)
    mu = np.broadcast_to(law["mu"] * scale, speed.shape)
    if stuck is not None:  # the load builds while stuck until it breaks the static cone
        mu = np.where(stuck, mu + (law["mu_static"] - law["mu"]) * scale * r, mu)
    return mu[:, None] * d


def _phi(f, tau, Tc, j):
    """Normal force phi along a contact (tau in s since touch-down, Tc its duration)."""
    base = (f["mean"] + f["amplitude"] * np.sin(2 * np.pi * f["frequency"] * tau + np.pi * j[8])
            + f["ripple"] * np.sin(2 * np.pi * f["ripple_frequency"] * tau + np.pi * j[9]))
    ramp = _smoothstep(tau / f["ramp"]) * _smoothstep((Tc - tau) / f["ramp"])
    for dip in f["dips"]:  # smooth dip: DIP_EDGE down, held at dip_force, DIP_EDGE up
        w = _smoothstep((tau - dip) / DIP_EDGE) * _smoothstep((dip + DIP_SPAN - tau) / DIP_EDGE)
        base = base * (1 - w) + f["dip_force"] * w
    return ramp * base


# --------------------------------------------------------------------------- checks of the motion

def _stroke_label(plan, k):
    return f"stroke {k + 1} (on {plan.bodies[plan.strokes[k]['body']].name!r})"


def _check_region(plan, k, st, w, X, n, R, norm):
    """A stroke's own checks: the tilt inside the tool's range, the tip inside the
    object's extent, a cone's tip away from its apex on one nappe, a defined roll."""
    b = plan.bodies[st["body"]]
    label = _stroke_label(plan, k)
    path_at = ("strokes", k, "path")
    tilt = np.degrees(np.arccos(np.clip(-(R[:, :, 2] * n).sum(-1), -1.0, 1.0)))
    lo, hi = plan.tool["tilt_deg"]
    if tilt.min() < lo - 1e-6 or tilt.max() > hi + 1e-6:
        at = ("strokes", k, "tilt") if "tilt" in st["given"] else ("tool", "tilt_deg")
        raise SceneError(at, f"{label}: the probe's tilt spans {tilt.min():.1f}-{tilt.max():.1f} deg, outside the "
                         f"tool's tilt_deg [{lo:g}, {hi:g}]")
    q = (X - b.p) @ b.R
    out = np.maximum(b.lo - q, q - b.hi).max(axis=1)
    if out.max() > 1e-9:
        i = int(np.argmax(out))
        raise SceneError(path_at, f"{label}: the path leaves the object's extent by {out[i] * 1e3:.1f} mm (at "
                         f"{np.round(q[i], 4).tolist()} in its frame)")
    if b.kind.name == "cone":
        if np.ptp(np.sign(w[0])) > 0:
            raise SceneError(path_at, f"{label}: the path crosses the cone's apex (w1 changes sign)")
        if np.linalg.norm(q, axis=1).min() < APEX_CLEARANCE:
            raise SceneError(path_at, f"{label}: the path comes within {APEX_CLEARANCE * 1e3:g} mm of the apex")
    if norm.min() < 1e-6:
        raise SceneError(("tool", "roll_deg"), f"{label}: the probe axis lies along the roll's heading; the roll "
                         f"is undefined")


def _check_clearance(plan, t, tip, z_t, segments):
    """Every probe point (tip to tool origin) clear of each object it does not touch by
    CLEARANCE; outside the touched object and the ones a transit joins."""
    P = (tip[:, None] - plan.c * SHAFT[None, :, None] * z_t[:, None]).reshape(-1, 3)
    for bi, b in enumerate(plan.bodies):
        d = b.clearance(P).reshape(len(t), len(SHAFT))
        for where, touched, sl, what in segments:
            if sl.start == sl.stop:
                continue
            seg = d[sl]
            if bi in touched:
                bad = (seg[:, 1:] <= 0.0).any(axis=1) | (seg[:, 0] < -1e-9)
                if bad.any():
                    i = sl.start + int(np.argmax(bad))
                    raise SceneError(where, f"{what}: the probe cuts into {b.name!r} at t = {t[i]:.2f} s")
            elif seg.min() < CLEARANCE:
                i = sl.start + int(np.argmin(seg.min(axis=1)))
                raise SceneError(where, f"{what}: the probe comes within {max(seg.min(), 0.0) * 1e3:.1f} mm of "
                                 f"{b.name!r} at t = {t[i]:.2f} s (it must keep {CLEARANCE * 1e3:g} mm from an "
                                 f"object it does not touch)")


# --------------------------------------------------------------------------- synthesis

def synthesize(scene: dict, seed: int = 0) -> Demonstration:
    """The demonstration of ``scene`` (a schema-valid dict; ``docs/interfaces.md``, "Scene file") for
    ``seed``: the same seed gives the same arrays. Raises :class:`SceneError`."""
    plan = check_scene(scene)
    rng = np.random.default_rng(seed)
    dt = 1.0 / plan.rate
    segs = []  # (label, duration, stroke index or None, where)
    for k, st in enumerate(plan.strokes):
        segs += [(NO_CONTACT, st["gap"], None, ("strokes", k, "gap")),
                 (plan.bodies[st["body"]].name, st["duration"], k, ("strokes", k, "path"))]
    segs.append((NO_CONTACT, plan.end_gap, None, ("end_gap",)))
    counts = [int(round(d * plan.rate)) for _, d, _, _ in segs]
    segs = [s for s, N in zip(segs, counts) if N > 0]
    counts = [N for N in counts if N > 0]
    T = sum(counts)
    t = np.arange(T) * dt
    tip, n, R = np.zeros((T, 3)), np.zeros((T, 3)), np.zeros((T, 3, 3))
    phi = np.zeros(T)
    labels, ends, contacts = [], {}, []
    starts = np.cumsum([0] + counts)
    for i, ((name, _, k, _), N) in enumerate(zip(segs, counts)):  # contacts first
        labels += [name] * N
        if k is None:
            continue
        st = plan.strokes[k]
        j = rng.uniform(-1, 1, 10)  # this stroke's jitter

        def gen(use, k=k):  # the stroke's own generators (the module's "Randomness")
            return np.random.default_rng((seed, 1, k, use))

        u = (np.arange(N) + 0.5) / N
        stuck = r = None
        if st["friction"]["law"] == "stick_slip":  # the path's time held while stuck
            x, stuck, r = _stick_slip(u, N * dt, st["friction"])
            s = _ease(x)
        else:
            s = _ease(u)
        Xk, nk, Rk, w, norm = _contact(plan, st, np.r_[0.0, s, 1.0], j, gen)
        _check_region(plan, k, st, w, Xk, nk, Rk, norm)
        sl = slice(starts[i], starts[i + 1])
        tip[sl], n[sl], R[sl] = Xk[1:-1], nk[1:-1], Rk[1:-1]
        ends[i] = (Xk[0], nk[0], Rk[0]), (Xk[-1], nk[-1], Rk[-1])
        phi[sl] = _phi(st["force"], u * N * dt, N * dt, j)
        contacts.append((sl, st["friction"], s, stuck, r, gen))
    checks = []  # (where, touched or joined bodies, slice, what)
    for i, ((_, _, k, where), N) in enumerate(zip(segs, counts)):
        sl = slice(starts[i], starts[i + 1])
        if k is not None:
            checks.append((where, {plan.strokes[k]["body"]}, sl, _stroke_label(plan, k)))
            continue
        # free space: lift off along n, travel, set down along n
        b = _smoothstep((np.arange(N) + 0.5) / N)[:, None]
        a_end, b_start = ends.get(i - 1, (None, None))[1], ends.get(i + 1, (None, None))[0]
        prev, nxt = segs[i - 1][2] if i else None, segs[i + 1][2] if i + 1 < len(segs) else None
        joined = {plan.strokes[m]["body"] for m in (prev, nxt) if m is not None}
        if a_end is None:  # start: come straight down onto the first contact
            (Xb, nb, Rb), H = b_start, plan.approach
            tip[sl], R[sl] = Xb + H * (1 - b) * nb, Rb
            what = "the approach to stroke 1"
        elif b_start is None:  # end: lift straight up
            (Xa, na, Ra), H = a_end, plan.approach
            tip[sl], R[sl] = Xa + H * b * na, Ra
            what = "the lift-off after the last stroke"
        else:  # cubic Bezier of the tip, slerp of the orientation
            (Xa, na, Ra), (Xb, nb, Rb), L = a_end, b_start, plan.strokes[nxt]["lift"]
            tip[sl] = ((1 - b) ** 3 * Xa + 3 * (1 - b) ** 2 * b * (Xa + L * na)
                       + 3 * (1 - b) * b ** 2 * (Xb + L * nb) + b ** 3 * Xb)
            R[sl] = Ra @ rotvec_to_R(b * _log(Ra.T @ Rb))
            what = f"the transit to stroke {nxt + 1}"
        checks.append((where, joined, sl, what))
    c = plan.c
    z_t = R[:, :, 2]
    _check_clearance(plan, t, tip, z_t, checks)
    p_true = tip - c * z_t

    # Wrench: F = phi n + friction against the tangential tip velocity, by each stroke's law.
    v = np.gradient(tip, dt, axis=0)
    v_t = v - (v * n).sum(-1, keepdims=True) * n
    mu, dry = np.full(T, plan.mu), []
    for sl, law, s, stuck, r, gen in contacts:
        scale = 1.0  # the variation of mu along the path
        if law["variation"] > 0:
            scale = np.maximum(1.0 + law["variation"] * _sin(law["cycles"], s, gen(2).uniform(0.0, 2 * np.pi)), 0.0)
        if law["law"] == "smooth":
            mu[sl] = law["mu"] * scale
        else:
            dry.append((sl, law, scale, stuck, r))
    fric = mu[:, None] * v_t / np.sqrt((v_t ** 2).sum(-1, keepdims=True) + V_SAT ** 2)  # "smooth"
    for sl, law, scale, stuck, r in dry:
        fric[sl] = _dry_friction(law, v_t[sl], n[sl], scale, stuck, r)
    F = phi[:, None] * (n - fric)
    M = np.cross(c * z_t, F)
    RT = np.swapaxes(R, 1, 2)
    wrench_true = np.concatenate([(RT @ F[..., None])[..., 0], (RT @ M[..., None])[..., 0]], -1)

    # Measurement noise.
    sn = plan.sensor
    p_meas = p_true + rng.normal(0.0, sn["position"], (T, 3))
    R_meas = R @ rotvec_to_R(rng.normal(0.0, sn["rotation"], (T, 3)))
    wrench = wrench_true + rng.normal(0.0, 1.0, (T, 6)) * np.r_[[sn["force"]] * 3, [sn["torque"]] * 3]

    truth = Truth(probe_length=c,
                  objects=tuple({"name": b.name, "kind": b.kind.name, "params": dict(b.params)} for b in plan.bodies),
                  tip=tip, normal_force=phi, p=p_true, q=R_to_quat(R), wrench=wrench_true)
    prior = Prior(probe_length=plan.c_range,
                  objects=tuple(ObjectPrior(b.name, b.kind.name, dict(b.ranges)) for b in plan.bodies),
                  noise=plan.noise)
    return Demonstration(t=t, p=p_meas, q=R_to_quat(R_meas), wrench=wrench, labels=tuple(labels),
                         prior=prior, truth=truth)
