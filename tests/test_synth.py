"""The scene synthesiser (golden/scenes/synth.py), its family, the scene file and quadpf synth.

Surfaces, normals and the contact model are recomputed here from docs/interfaces.md's
conventions, independently of the synthesiser's parametrisations.
"""
import collections
import itertools
import json
import re
from operator import attrgetter
from pathlib import Path

import numpy as np
import pytest
from jsonschema import Draft202012Validator

from golden.model.contact import signed_distance
from golden.model.frames import euler_to_R, quat_to_R
from golden.model.kinds import COL, KINDS, shape_terms
from golden.scenes.demo import PRIOR, SCENE, make_demo
from golden.scenes.family import FAMILY_SIZE, FIRST_GENERATOR, SETTINGS, family, family_demos
from golden.scenes.synth import DEFAULTS, V_SAT, SceneError, synthesize
from quadpf.cli import main
from quadpf.io import InputError, read_demo, read_prior, read_scene, scene_schema, synthesize_scene

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "scene.json"
INTERFACES = Path(__file__).resolve().parents[1] / "docs" / "interfaces.md"
FIELDS = ("t", "p", "q", "wrench", "truth.tip", "truth.normal_force", "truth.p", "truth.q", "truth.wrench")

# One object of each kind, upright, with the default path (two strokes each).
OBJECTS = {
    "plane": {"thx": 0.05},
    "sphere": {"r": 0.05},
    "ellipsoid": {"a": 0.08, "b": 0.05, "c": 0.04, "thx": 0.1, "thz": 0.4},
    "cylinder": {"r": 0.05, "thx": 0.1},
    "elliptic_cylinder": {"a": 0.06, "c": 0.04, "thy": 0.2},
    "hyperbolic_cylinder": {"a": 0.05, "c": 0.06, "extent": {"z": [-0.12, 0.0]}},
    "hyperboloid1": {"a": 0.05, "b": 0.06, "c": 0.05, "extent": {"z": [-0.12, 0.0]}},
    "hyperboloid2": {"a": 0.10, "b": 0.12, "c": 0.05,
                     "extent": {"x": [-0.1, 0.1], "y": [-0.1, 0.1], "z": [0.03, 0.07]}},
    "cone": {"a": 0.06, "b": 0.05, "c": 0.07, "extent": {"z": [-0.12, 0.0]}},
}
TILT = (8.0, 30.0)


def one_object(kind, **scene):
    return {"friction": 0.2, "tool": {"tilt_deg": list(TILT)},
            "objects": [{"name": "o", "kind": kind, **OBJECTS[kind]}],
            "strokes": [{"object": "o", "force": {"dips": [1.5]}}, {"object": "o", "duration": 3.0}], **scene}


def row(params):
    r = np.zeros(9)
    for p, v in params.items():
        r[COL["a" if p == "r" else p]] = v
    return r


def normals(kind, params, X):
    """Outward unit normals at world points X on an object: grad f in {e}, rotated."""
    g = row(params)
    R = euler_to_R(*g[3:6])
    if KINDS[kind].is_plane:
        return np.broadcast_to(R[:, 2], X.shape)
    l, _ = shape_terms(np.full(1, KINDS[kind].code), g[None])
    n = l[0] * ((X - g[:3]) @ R)
    return (n / np.linalg.norm(n, axis=1, keepdims=True)) @ R.T


def check_physics(demo, mu, tilt=None):
    """Tips on the labelled surfaces, the wrench model, the tilt range; returns the tilts."""
    lab = np.array(demo.labels)
    R = quat_to_R(demo.truth.q)
    c = demo.truth.probe_length
    n = np.zeros_like(demo.truth.tip)
    for o in demo.truth.objects:
        on = lab == o["name"]
        if on.any():
            d = signed_distance(KINDS[o["kind"]], row(o["params"]), demo.truth.tip[on])
            assert np.abs(d).max() < 1e-9, o["name"]
            n[on] = normals(o["kind"], o["params"], demo.truth.tip[on])
    con = lab != "no_contact"
    assert np.allclose(demo.truth.p + c * R[:, :, 2], demo.truth.tip, atol=1e-12)
    F = np.einsum("tij,tj->ti", R, demo.truth.wrench[:, :3])
    M = np.einsum("tij,tj->ti", R, demo.truth.wrench[:, 3:])
    phi = demo.truth.normal_force
    Fn = (F * n).sum(1)
    assert np.all(phi[con] > 0) and np.all(phi[~con] == 0) and np.all(demo.truth.wrench[~con] == 0)
    assert np.abs(Fn - phi)[con].max() < 1e-9
    assert np.all(np.linalg.norm(F - Fn[:, None] * n, axis=1)[con] <= mu * phi[con] * (1 + 1e-9))
    assert np.abs(M - np.cross(c * R[:, :, 2], F)).max() < 1e-12
    ang = np.degrees(np.arccos(np.clip(-(R[:, :, 2] * n).sum(1)[con], -1, 1)))
    if tilt is not None:
        assert tilt[0] - 1e-6 <= ang.min() and ang.max() <= tilt[1] + 1e-6
    return ang


@pytest.mark.parametrize("kind", list(KINDS))
def test_every_kind_synthesizes_on_its_surface(kind):
    demo = synthesize(one_object(kind), 0)
    assert len(demo.t) == 50 + 500 + 120 + 300 + 50 and np.allclose(np.diff(demo.t), 0.01)
    assert [k for k, _ in itertools.groupby(demo.labels)] == ["no_contact", "o"] * 2 + ["no_contact"]
    ang = check_physics(demo, 0.2, TILT)
    assert np.ptp(ang) > 0.8 * (TILT[1] - TILT[0])  # the rotating law sweeps the range
    assert list(demo.truth.objects) == [{"name": "o", "kind": kind, "params": {
        p: float(OBJECTS[kind].get(p, 0.0)) for p in KINDS[kind].params}}]
    (o,) = demo.prior.objects
    assert set(o.ranges) == set(KINDS[kind].params)
    for p, (lo, hi) in o.ranges.items():
        v = demo.truth.objects[0]["params"][p]
        if kind == "cone" and p == "c":
            assert lo == hi == v  # the cone's scale is held
        else:  # the default box: never centred on the truth
            assert lo < v < hi and 0.5 * (lo + hi) - v == pytest.approx(0.2 * (hi - lo))


def test_deterministic_per_seed():
    scene = one_object("ellipsoid")
    a, b, c = synthesize(scene, 5), synthesize(scene, 5), synthesize(scene, 6)
    for f in FIELDS:
        assert np.array_equal(attrgetter(f)(a), attrgetter(f)(b)), f
    assert a.labels == c.labels and a.prior == c.prior and a.truth.objects == c.truth.objects
    assert not np.allclose(a.truth.tip, c.truth.tip)
    assert not np.allclose(a.wrench - a.truth.wrench, c.wrench - c.truth.wrench)


def test_sensor_noise_levels():
    demo = synthesize(one_object("plane", sensor={"position": 1e-4, "rotation": 1e-3, "force": 0.5,
                                                  "torque": 0.03}), 1)
    assert np.std(demo.p - demo.truth.p) == pytest.approx(1e-4, rel=0.1)
    e = demo.wrench - demo.truth.wrench
    assert np.std(e[:, :3]) == pytest.approx(0.5, rel=0.1) and np.std(e[:, 3:]) == pytest.approx(0.03, rel=0.1)
    assert demo.prior.noise.unloaded_force == 0.5 and demo.prior.noise.unloaded_torque == 0.03


def test_builtin_scene_is_make_demo(tmp_path):
    """The built-in scene as a JSON file reproduces make_demo bit for bit, and make_demo
    still gives the arrays of the implementation before the scene synthesiser."""
    path = tmp_path / "builtin.json"
    path.write_text(json.dumps(SCENE, indent=2))
    a, b = synthesize_scene(path, 7), make_demo(7)
    for f in FIELDS:
        assert np.array_equal(attrgetter(f)(a), attrgetter(f)(b)), f
    assert a.labels == b.labels and a.prior == b.prior == PRIOR
    assert a.truth.objects == b.truth.objects and a.truth.probe_length == b.truth.probe_length
    old = {("truth.tip", 700): [0.1923474553435992, -0.01101645884916858, 0.138765240832995],
           ("truth.q", 1450): [0.16322853289064124, 0.9815200760591353, 0.05697858801269626, -0.08202576943447495],
           ("truth.wrench", 2100): [1.8631085802378669, -6.55325841325732, -9.10271687453365, 0.6717089873588755,
                                   0.1909686294743814, 0.0],
           ("p", 1999): [0.06836930302131679, 0.0792861331866153, 0.216990612537054],
           ("wrench", 333): [-6.2306424560197495, 3.759246575025724, -10.352562763182169, -0.36770680967830077,
                             -0.6554470427464677, -0.008133880697003267]}
    assert len(b.t) == 2560
    for (f, i), v in old.items():
        assert np.allclose(attrgetter(f)(b)[i], v, rtol=1e-9, atol=1e-12), (f, i)


def test_schema_defaults_are_the_synthesisers():
    s = scene_schema()
    Draft202012Validator.check_schema(s)
    top, defs = s["properties"], s["$defs"]
    for key in ("rate", "probe_length", "probe_prior", "friction", "approach", "lift", "end_gap"):
        assert top[key]["default"] == DEFAULTS[key], key
    for group in ("sensor", "tool"):
        assert {k: v["default"] for k, v in top[group]["properties"].items()} == DEFAULTS[group]
    assert {k: v["default"] for k, v in defs["force"]["properties"].items()} == DEFAULTS["force"]
    assert {k: v["default"] for k, v in defs["tilt"]["then"]["properties"].items() if k != "law"} == DEFAULTS["lean"]
    for shape in ("lissajous", "rosette", "wander", "zigzag"):
        got = {k: v["default"] for k, v in defs[shape]["properties"].items() if isinstance(v, dict) and "default" in v}
        assert got == DEFAULTS[shape], shape
    drift = defs["tilt"]["else"]["else"]["then"]["properties"]
    assert {k: v["default"] for k, v in drift.items() if isinstance(v, dict) and "default" in v} == DEFAULTS["drift"]
    law = {"law": defs["friction_law"]["properties"]["law"]["default"]}
    for branch, extra in (("kinetic_friction", {}), ("stick_slip", DEFAULTS["stick_slip"])):
        got = {k: v["default"] for k, v in defs[branch]["properties"].items() if isinstance(v, dict) and "default" in v}
        assert {**law, **got} == {**DEFAULTS["friction_law"], **extra}, branch
    st = defs["stroke"]["properties"]
    assert (st["duration"]["default"], st["gap"]["default"]) == (DEFAULTS["stroke"]["duration"],
                                                                 DEFAULTS["stroke"]["gap"])


# --------------------------------------------------------------------- semantic faults

@pytest.mark.parametrize("change, where, words", [
    (lambda s: s["strokes"][1].update(object="ball"), ("strokes", 1, "object"), "unknown object 'ball'"),
    (lambda s: s["objects"][0].update(prior={"r": [0.06, 0.1]}), ("objects", 0, "prior", "r"), "outside its prior"),
    (lambda s: s["objects"][0].update(py=0.1), ("objects", 0, "py"), "does not matter for a cylinder"),
    (lambda s: s["objects"][0].pop("r"), ("objects", 0), "lacks its shape parameter 'r'"),
    (lambda s: s["strokes"][0].update(path={"shape": "rosette"}), ("strokes", 0, "path", "shape"), "azimuth"),
    (lambda s: s["strokes"][0].update(path={"shape": "lissajous", "amplitude": [0.5, 0.2]}),
     ("strokes", 0, "path"), "leaves the object's extent"),
    (lambda s: s["strokes"][0].update(force={"mean": 3.0}), ("strokes", 0, "force"), "must stay positive"),
    (lambda s: s["strokes"][0].update(force={"dips": [4.9]}), ("strokes", 0, "force", "dips", 0), "a dip at"),
    (lambda s: s["strokes"][0].update(tilt={"law": "lean", "lean": -1.0}), ("strokes", 0, "tilt"), "tilt spans"),
    (lambda s: s["strokes"][1].update(gap=0.001), ("strokes", 1, "gap"), "holds no sample"),
    (lambda s: s.update(friction={"law": "stick_slip", "mu": 0.3, "mu_static": 0.2}), ("friction", "mu_static"),
     "mu_static 0.2 is below the kinetic mu 0.3"),
    (lambda s: s["objects"][0].update(friction={"law": "sticky"}), ("objects", 0, "friction", "law"),
     "unknown friction law 'sticky'"),
    (lambda s: s["objects"][0].update(friction={"law": "stick_slip", "mu": 0.1}), ("objects", 0, "friction"),
     "lacks its static coefficient 'mu_static'"),
    (lambda s: s["objects"][0].update(friction={"mu": 0.3}) or s["strokes"][0].update(
        friction={"law": "stick_slip", "mu_static": 0.25}), ("strokes", 0, "friction", "mu_static"),
     "below the kinetic mu 0.3"),  # the stroke's mu defaults to its object's
    (lambda s: s["strokes"][0].update(friction={"law": "coulomb", "variation": 1.5}),
     ("strokes", 0, "friction", "variation"), "variation must lie in [0, 1]"),
    (lambda s: s["strokes"][1].update(friction={"law": "stick_slip", "mu_static": 0.5, "stick": 0.7}),
     ("strokes", 1, "friction", "stick"), "must lie in [0, period)"),
    (lambda s: s.update(friction={"law": "stick_slip", "mu_static": 0.5, "stick": 4.0, "period": 9.0}),
     ("friction", "stick"), "stroke 2: a stick of 4.0 s does not fit in its 3.0 s"),
    (lambda s: s.update(friction={"law": "coulomb", "mu_static": 0.5}), ("friction", "mu_static"),
     "not a key of the coulomb law"),
    (lambda s: s["strokes"][0].update(tilt={"law": "drift", "tilt_deg": [5.0, 20.0]}),
     ("strokes", 0, "tilt", "tilt_deg"), "leaves the tool's tilt_deg"),
    (lambda s: s["strokes"][0].update(path={"shape": "spiral"}), ("strokes", 0, "path", "shape"),
     "unknown path shape 'spiral'"),
])
def test_scene_errors_name_their_path(change, where, words):
    scene = one_object("cylinder")
    scene["objects"][0]["extent"] = {"y": [-0.1, 0.1]}
    change(scene)
    with pytest.raises(SceneError) as e:
        synthesize(scene, 0)
    assert e.value.where == where and words in e.value.message


def test_cone_scale_is_held_and_clearance_is_checked():
    scene = one_object("cone")
    scene["objects"][0]["prior"] = {"c": {"width": 0.02, "offset": 0.0}}
    with pytest.raises(SceneError, match="scale is held") as e:
        synthesize(scene, 0)
    assert e.value.where == ("objects", 0, "prior", "c")
    scene = one_object("sphere")  # a second ball 1 cm beside the first one's path
    scene["objects"].append({"name": "near", "kind": "sphere", "r": 0.03, "px": -0.08, "pz": 0.05})
    with pytest.raises(SceneError, match="'near'") as e:
        synthesize(scene, 0)
    assert e.value.where[0] == "strokes"


# --------------------------------------------------------------------- friction laws, paths, tilt laws

VALIDATOR = Draft202012Validator(scene_schema())


def synth_valid(scene, seed):
    """The scene is schema-valid (the new forms are published) and synthesises."""
    assert not list(VALIDATOR.iter_errors(scene))
    return synthesize(scene, seed)


def tangential(demo):
    """Per sample: contact?, phi, the tangential force F_t (world, noise-free), the tip's
    tangential velocity v_t (recomputed from the truth's tip) and the normal n."""
    lab = np.array(demo.labels)
    n = np.zeros_like(demo.truth.tip)
    for o in demo.truth.objects:
        on = lab == o["name"]
        n[on] = normals(o["kind"], o["params"], demo.truth.tip[on])
    F = np.einsum("tij,tj->ti", quat_to_R(demo.truth.q), demo.truth.wrench[:, :3])
    v = np.gradient(demo.truth.tip, demo.t[1] - demo.t[0], axis=0)
    v_t = v - (v * n).sum(1)[:, None] * n
    return lab != "no_contact", demo.truth.normal_force, F - (F * n).sum(1)[:, None] * n, v_t, n


def contacts(demo):
    """The index ranges of the contacts, in order."""
    lab = np.array(demo.labels) != "no_contact"
    edges = np.flatnonzero(np.diff(np.r_[0, lab.astype(int), 0]))
    return [np.arange(a, b) for a, b in zip(edges[::2], edges[1::2])]


def plane_coordinates(demo, params):
    """(w1, w2) of the truth's tip on the plane object ``params`` (its frame's x, y)."""
    g = row(params)
    q = (demo.truth.tip - g[:3]) @ euler_to_R(*g[3:6])
    return q[:, 0], q[:, 1]


@pytest.mark.parametrize("kind", ["plane", "sphere", "hyperboloid1"])
def test_coulomb_friction_is_full_strength_against_the_motion(kind):
    scene = one_object(kind, friction={"law": "coulomb", "mu": 0.3})
    demo = synth_valid(scene, 3)
    con, phi, Ft, v_t, _ = tangential(demo)
    speed = np.linalg.norm(v_t, axis=1)
    want = -0.3 * phi[:, None] * v_t / np.where(speed > 0, speed, 1.0)[:, None]
    assert np.all(speed[con] > 0)
    assert np.max(np.linalg.norm(Ft - want, axis=1)[con] / phi[con]) < 1e-7
    slow = con & (speed < 0.1 * V_SAT)  # where the smooth law's friction has faded
    assert slow.sum() >= 2  # at least each touch-down
    smooth = synthesize(one_object(kind, friction=0.3), 3)  # the same motion, the paper's law
    assert np.array_equal(smooth.truth.tip, demo.truth.tip)
    ratio_smooth = np.linalg.norm(tangential(smooth)[2], axis=1)[slow] / phi[slow]
    assert np.all(ratio_smooth < 0.1 * 0.3)
    check_physics(demo, 0.3, TILT)


def test_stick_slip_sticks_builds_to_the_static_cone_and_keeps_the_stroke():
    mu, mu_s, stick, period = 0.2, 0.35, 0.15, 0.6
    scene = one_object("plane", friction={"law": "stick_slip", "mu": mu, "mu_static": mu_s})
    demo = synth_valid(scene, 1)
    ref = synthesize(one_object("plane", friction={"law": "coulomb", "mu": mu}), 1)  # no sticking
    dt = demo.t[1] - demo.t[0]
    # the stroke's duration, start and end are unchanged: the free-space motion is the same
    free = np.array(demo.labels) == "no_contact"
    assert demo.labels == ref.labels
    assert np.array_equal(demo.truth.tip[free], ref.truth.tip[free])
    assert np.array_equal(demo.truth.q[free], ref.truth.q[free])
    con, phi, Ft, v_t, _ = tangential(demo)
    ratio = np.linalg.norm(Ft, axis=1) / np.where(phi > 0, phi, 1.0)
    speed = np.linalg.norm(v_t, axis=1)
    assert speed[con].max() < 3 * np.linalg.norm(tangential(ref)[3], axis=1)[con].max()  # a finite catch-up
    for idx, duration in zip(contacts(demo), (5.0, 3.0)):
        tip, q = demo.truth.tip[idx], demo.truth.q[idx]
        still = np.all(tip[1:] == tip[:-1], axis=1)
        held = np.r_[still, False] | np.r_[False, still]  # the samples of a stationary run
        edges = np.flatnonzero(np.diff(np.r_[0, held.astype(int), 0]))
        runs = [np.arange(a, b) for a, b in zip(edges[::2], edges[1::2])]
        assert len(runs) == int(duration / period + 1e-9)  # once a period (the last takes the rest)
        for m, run in enumerate(runs):
            assert abs(len(run) * dt - stick) <= 1.01 * dt
            assert abs(run[0] * dt - m * period) <= 1.01 * dt
            assert np.all(q[run] == q[run[0]])  # the tool is frozen with the tip
            stuck, after = idx[run], idx[run[-1] + 1]
            assert np.all(ratio[stuck] <= mu_s * (1 + 1e-9)) and np.all(ratio[stuck] >= mu * (1 - 1e-9))
            assert ratio[stuck[-1]] > mu + 0.9 * (mu_s - mu)  # it breaks away near mu_static phi
            assert np.all(np.diff(ratio[stuck]) > 0)  # the load builds while stuck
            ahead = v_t[after] / np.linalg.norm(v_t[after])
            cos = Ft[stuck] @ ahead / np.linalg.norm(Ft[stuck], axis=1)
            assert np.all(cos < -1 + 1e-9)  # against where the tip is about to go
        slip = idx[~held]
        assert np.allclose(ratio[slip], mu, rtol=1e-9)  # kinetic Coulomb while slipping
        cos = (Ft[slip] * v_t[slip]).sum(1) / (np.linalg.norm(Ft[slip], axis=1) * speed[slip])
        assert np.all(cos < -1 + 1e-9)
    check_physics(demo, mu_s, TILT)


def test_friction_variation_follows_mu_along_the_path():
    c, a = [0.01, -0.02], [0.04, 0.05]
    zig = {"shape": "zigzag", "centre": c, "amplitude": a}
    laws = [{"law": "coulomb", "mu": 0.3, "variation": 0.5, "cycles": 2.0},
            {"law": "coulomb", "mu": 0.2, "variation": 1.0, "cycles": 1.5}]
    scene = one_object("plane", strokes=[{"object": "o", "path": zig, "friction": laws[0]},
                                         {"object": "o", "path": zig, "friction": laws[1], "duration": 3.0}])
    demo = synth_valid(scene, 4)
    _, phi, Ft, _, _ = tangential(demo)
    _, w2 = plane_coordinates(demo, OBJECTS["plane"])
    for idx, law in zip(contacts(demo), laws):
        s = (w2[idx] - c[1]) / (2 * a[1]) + 0.5  # a zigzag's w2 advances with the progress
        ratio = np.linalg.norm(Ft[idx], axis=1) / phi[idx]
        x = 2 * np.pi * law["cycles"] * s
        basis = np.stack([np.ones_like(s), np.sin(x), np.cos(x)], 1)
        coef = np.linalg.lstsq(basis, ratio, rcond=None)[0]
        fit = basis @ coef
        assert coef[0] == pytest.approx(law["mu"], rel=1e-3)
        assert np.hypot(*coef[1:]) == pytest.approx(law["mu"] * law["variation"], rel=1e-2)
        assert np.all(np.abs(ratio - fit) <= 0.01 * law["mu"])
        assert np.all(ratio >= 0)
    assert ratio.min() < 0.01 * 0.2  # a variation of 1 reaches mu = 0, never below


def test_object_friction_overrides_the_scene_and_a_stroke_both():
    scene = {"friction": 0.2, "tool": {"tilt_deg": list(TILT)},
             "objects": [{"name": "table", "kind": "plane"},
                         {"name": "ball", "kind": "sphere", "r": 0.04, "px": 0.25, "pz": 0.04,
                          "friction": {"law": "coulomb", "mu": 0.4}}],
             "strokes": [{"object": "table"}, {"object": "ball", "duration": 3.0},
                         {"object": "ball", "duration": 3.0, "friction": 0.1},
                         {"object": "table", "duration": 3.0, "friction": {"law": "coulomb"}}]}
    demo = synth_valid(scene, 0)
    _, phi, Ft, v_t, _ = tangential(demo)
    speed = np.linalg.norm(v_t, axis=1)
    ratio = np.linalg.norm(Ft, axis=1) / np.where(phi > 0, phi, 1.0)
    runs = contacts(demo)
    assert [demo.labels[r[0]] for r in runs] == ["table", "ball", "ball", "table"]
    smooth = speed / np.sqrt(speed ** 2 + V_SAT ** 2)
    for idx, want in zip(runs, (0.2 * smooth,  # the scene's, smooth
                                np.full(len(speed), 0.4),  # the ball's, coulomb
                                0.1 * smooth,  # the stroke's, smooth
                                np.full(len(speed), 0.2))):  # the stroke's coulomb, mu the scene's
        assert np.allclose(ratio[idx], want[idx], rtol=1e-7, atol=1e-12)


@pytest.mark.parametrize("kind", list(KINDS))
def test_wander_and_zigzag_run_on_every_kind(kind):
    scene = one_object(kind)
    scene["strokes"][0]["path"], scene["strokes"][1]["path"] = {"shape": "wander"}, {"shape": "zigzag"}
    check_physics(synth_valid(scene, 1), 0.2, TILT)


def test_wander_and_zigzag_stay_in_their_patch():
    c, a = [0.01, -0.02], [0.03, 0.05]
    scene = one_object("plane", strokes=[
        {"object": "o", "path": {"shape": "wander", "centre": c, "amplitude": a}},
        {"object": "o", "duration": 3.0, "path": {"shape": "zigzag", "centre": c, "amplitude": a, "cycles": 4}}])
    demos = [synth_valid(scene, seed) for seed in (2, 2, 3)]
    for f in FIELDS:
        assert np.array_equal(attrgetter(f)(demos[0]), attrgetter(f)(demos[1])), f
    paths = []
    for demo in demos:
        w = np.stack(plane_coordinates(demo, OBJECTS["plane"]), 1)
        (wander, zigzag) = (w[idx] for idx in contacts(demo))
        for path in (wander, zigzag):
            assert np.all(np.abs(path - c) <= np.array(a) * (1 + 1e-12))
        assert np.all(np.abs(wander - c).max(0) >= 0.99 * np.array(a))  # the wander reaches its bounds
        sweep = np.sign(zigzag[:, 0] - c[0])
        assert np.count_nonzero(np.diff(sweep[sweep != 0])) == 4  # it crosses its patch four times
        assert np.all(np.diff(zigzag[:, 1]) > 0) and np.allclose(zigzag[[0, -1], 1], [c[1] - a[1], c[1] + a[1]],
                                                                  atol=1e-3)
        paths.append((wander, zigzag))
    assert not np.allclose(paths[0][0], paths[2][0], atol=1e-3)  # another seed, another wander
    assert np.allclose(paths[0][1], paths[2][1], atol=1e-12)  # a zigzag has no random part


def test_drift_tilt_stays_in_its_range_and_follows_the_seed():
    scene = one_object("sphere", tool={"tilt_deg": [0.0, 35.0]}, strokes=[
        {"object": "o", "tilt": {"law": "drift", "tilt_deg": [0.0, 3.0]}},
        {"object": "o", "duration": 3.0, "tilt": {"law": "drift", "tilt_deg": [10.0, 30.0], "wiggle_deg": 0}}])
    angles = []
    for seed in (0, 1):
        demo = synth_valid(scene, seed)
        ang = check_physics(demo, 0.2, (0.0, 35.0))
        first, second = contacts(demo)
        small, large = ang[:len(first)], ang[len(first):]
        assert small.max() <= 3.0 + 1e-6 and np.ptp(small) > 1.5  # the nearly upright hand
        assert large.min() >= 10.0 - 1e-6 and large.max() <= 30.0 + 1e-6 and np.ptp(large) > 10.0
        angles.append(ang)
    assert not np.allclose(angles[0], angles[1], atol=0.1)


def test_docs_scene_examples_synthesise():
    text = INTERFACES.read_text()
    section = text[text.index("## Scene file (JSON)"):text.index("## Result file (JSON)")]
    blocks = re.findall(r"```json\n(.*?)```", section, re.S)
    assert len(blocks) >= 2
    for block in blocks:
        for seed in (0, 1):
            synth_valid(json.loads(block), seed)


# --------------------------------------------------------------------- the family

@pytest.fixture(scope="module")
def fam():
    return family("mixed")


def test_family_composition(fam):
    """The first generator's 24 scenes: grid-placed objects of every kind."""
    assert len(fam) == FAMILY_SIZE == 48 and len({n for n, _ in fam}) == len(fam)
    assert family("mixed") == fam  # the same every time
    first = fam[:FIRST_GENERATOR]
    per_kind = collections.Counter(k for _, s in first for k in {o["kind"] for o in s["objects"]})
    assert set(per_kind) == set(KINDS) and min(per_kind.values()) >= 2
    assert {len(s["objects"]) for _, s in first} == {1, 2, 3, 4}
    tilts = [s["tool"]["tilt_deg"] for _, s in first]
    assert all(5 <= lo < hi <= 40 for lo, hi in tilts)
    assert min(lo for lo, _ in tilts) == 5 and max(hi for _, hi in tilts) == 40
    assert sum(hi <= 15 for _, hi in tilts) >= 3
    revisits = 0
    validator = Draft202012Validator(scene_schema())
    for _, s in fam:
        assert not list(validator.iter_errors(s))
        assert 0.08 <= s["probe_length"] <= 0.15
        assert s["probe_prior"]["width"] == 0.1 and s["probe_prior"]["offset"] != 0
        assert s["noise"] == {**SETTINGS["mixed"], "unloaded_force": 0.3, "unloaded_torque": 0.02}
    for _, s in first:
        assert 0.1 <= s["friction"] <= 0.3
        assert all(3 <= st["duration"] <= 6 for st in s["strokes"])
        total = sum(st["duration"] + st["gap"] for st in s["strokes"]) + DEFAULTS["end_gap"]
        assert 15 <= total <= 40
        names = [st["object"] for st in s["strokes"]]
        revisits += len(names) > len(set(names))
        for o in s["objects"]:
            assert all(abs(o.get(p, 0.0)) <= 0.3 for p in ("thx", "thy", "thz"))
            assert all(0.03 <= o[p] <= 0.15 for p in "rabc" if p in o)
            if o["kind"] == "cone":
                assert o["prior"]["c"] == [o["c"], o["c"]]
    assert revisits >= 5


def test_the_second_generator_makes_what_the_first_does_not(fam):
    """Scenes 24-47 (golden/scenes/tabletop.py): every kind; a table in every scene;
    neighbours on a cylinder's axis line beyond its end; objects resting on the table;
    small tilts; every friction law with mu 0-0.4; the second path and tilt laws;
    sensor noise from half to twice the first generator's."""
    second = fam[FIRST_GENERATOR:]
    demos = family_demos("mixed")[FIRST_GENERATOR:]
    per_kind = collections.Counter(k for _, s in second for k in {o["kind"] for o in s["objects"]})
    assert set(per_kind) == set(KINDS) and min(per_kind.values()) >= 2
    laws = collections.Counter(o["friction"]["law"] for _, s in second for o in s["objects"])
    assert set(laws) == {"smooth", "coulomb", "stick_slip"} and min(laws.values()) >= 5
    mus = [o["friction"]["mu"] for _, s in second for o in s["objects"]]
    assert min(mus) < 0.05 and max(mus) > 0.35 and all(0 <= m <= 0.45 for m in mus)
    assert sum("variation" in o["friction"] for _, s in second for o in s["objects"]) >= 5
    paths = collections.Counter(st["path"]["shape"] for _, s in second for st in s["strokes"])
    tilt_laws = collections.Counter(st["tilt"]["law"] for _, s in second for st in s["strokes"])
    assert paths["wander"] >= 10 and paths["zigzag"] >= 10 and tilt_laws["drift"] >= 10
    assert sum(s["tool"]["tilt_deg"][1] <= 5 for _, s in second) >= 3  # small tilts
    force = [s["sensor"]["force"] / 0.3 for _, s in second]
    assert min(force) == pytest.approx(0.5) and max(force) == pytest.approx(2.0)
    for (name, s), demo in zip(second, demos):
        assert s["objects"][0]["kind"] == "plane"
        if "axis_neighbour" in name:  # the neighbour inside the cylinder's unbounded surface, beyond its end
            pipe, knob = s["objects"][1], s["objects"][2]
            R = euler_to_R(pipe["thx"], 0.0, pipe["thz"])
            q = R.T @ (np.array([knob["px"], knob["py"], knob["pz"]]) - [pipe["px"], 0.0, pipe["pz"]])
            assert np.hypot(q[0], q[2]) + knob.get("r", knob.get("c", 0)) < pipe["r"] + 0.01
            assert q[1] > pipe["extent"]["y"][1] + 0.05
        if "resting" in name:  # the ball's lowest point on the table
            table, ball = s["objects"][0], s["objects"][1]
            n = euler_to_R(table["thx"], table["thy"], 0.0)[:, 2]
            height = n @ (np.array([ball["px"], ball["py"], ball["pz"]]) - [0, 0, table["pz"]])
            assert height == pytest.approx(ball["r"], abs=2e-4)


def test_family_demos_are_the_scenes_synthesised(fam):
    demos = family_demos("mixed")
    assert len(demos) == len(fam)
    for (name, scene), demo in zip(fam[:FIRST_GENERATOR], demos):
        check_physics(demo, scene["friction"], scene["tool"]["tilt_deg"])
    for demo in demos:
        assert demo.prior.noise.distance == SETTINGS["mixed"]["distance"]
    k = 5
    again = synthesize(fam[k][1], k)
    for f in FIELDS:
        assert np.array_equal(attrgetter(f)(again), attrgetter(f)(demos[k])), f
    assert again.prior == demos[k].prior
    assert family_demos("paper")[0].prior.noise.force == 3.0 and family_demos("sensor")[0].prior.noise.force == 1.0
    with pytest.raises(ValueError, match="unknown setting"):
        family("lab")


# --------------------------------------------------------------------- the file and the command line

def test_cli_synth_writes_readable_files(tmp_path):
    out, prior = tmp_path / "d.csv", tmp_path / "p.json"
    assert main(["synth", str(EXAMPLE), str(out), "--prior-out", str(prior), "--seed", "2"]) == 0
    demo = synthesize_scene(EXAMPLE, 2)
    d = read_demo(out)
    assert np.array_equal(d.t, demo.t) and np.array_equal(d.p, demo.p) and np.array_equal(d.wrench, demo.wrench)
    assert d.labels == demo.labels and set(d.labels) == {"no_contact", "table", "dome", "peak", "bowl"}
    assert read_prior(prior) == demo.prior
    scene = read_scene(EXAMPLE)
    assert type(scene) is dict and scene["objects"][2]["kind"] == "cone"
    check_physics(demo, scene["friction"])


def _position(text, marker):
    """1-based (line, column) of ``marker``'s first character in ``text``."""
    i = text.index(marker)
    return text.count("\n", 0, i) + 1, i - text.rfind("\n", 0, i)


BAD = {  # the example with one fault: (old, new, the marker where the fault is reported)
    "syntax": ('"friction": 0.2,', '"friction": 0.2', '"sensor"'),
    "unknown kind": ('"kind": "ellipsoid"', '"kind": "ovoid"', '"ovoid"'),
    "missing object": ('{"object": "bowl"', '{"object": "bowel"', '"bowel"'),
    "truth outside its prior": ('"prior": {"c": [0.08, 0.08]}', '"prior": {"c": [0.08, 0.08], "a": [0.07, 0.2]}',
                                '[0.07, 0.2]'),
    "repeated key": ('"friction": 0.2,', '"friction": 0.2, "friction": 0.3,', '"friction": 0.3'),
    "path off the extent": ('"centre": 0.3, "amplitude": 0.3', '"centre": 0.6, "amplitude": 0.6',
                            '{"shape": "rosette", "centre": 0.6'),
    "mu_static below mu": ('"friction": 0.2,', '"friction": {"law": "stick_slip", "mu": 0.2, "mu_static": 0.1},',
                           '0.1}'),
    "unknown friction law": ('"friction": 0.2,', '"friction": {"law": "sticky", "mu": 0.2},', '"sticky"'),
    "stroke's friction key of another law": ('"duration": 4, "lift": 0.12,\n     "path": {"shape": "lissajous"',
                                             '"duration": 4, "lift": 0.12, "friction": {"law": "coulomb", '
                                             '"stick": 0.1},\n     "path": {"shape": "lissajous"', '"stick"'),
}


@pytest.mark.parametrize("case", list(BAD))
def test_bad_scene_is_located_and_nothing_is_written(case, tmp_path, capsys):
    old, new, marker = BAD[case]
    text = EXAMPLE.read_text()
    assert text.count(old) == 1
    text = text.replace(old, new)
    bad = tmp_path / "bad.json"
    bad.write_text(text)
    out, prior = tmp_path / "d.csv", tmp_path / "p.json"
    assert main(["synth", str(bad), str(out), "--prior-out", str(prior)]) == 2
    line, col = _position(text, marker)
    err = capsys.readouterr().err
    assert f"{bad}:{line}:{col}:" in err, err
    assert not out.exists() and not prior.exists()
    with pytest.raises(InputError) as e:
        synthesize_scene(bad)
    assert (e.value.line, e.value.column) == (line, col)
