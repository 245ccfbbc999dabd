"""The scene synthesiser (golden/scenes/synth.py), its family, the scene file and quadpf synth.

Surfaces, normals and the contact model are recomputed here from docs/interfaces.md's
conventions, independently of the synthesiser's parametrisations.
"""
import collections
import itertools
import json
from operator import attrgetter
from pathlib import Path

import numpy as np
import pytest
from jsonschema import Draft202012Validator

from golden.model.contact import signed_distance
from golden.model.frames import euler_to_R, quat_to_R
from golden.model.kinds import COL, KINDS, shape_terms
from golden.scenes.demo import PRIOR, SCENE, make_demo
from golden.scenes.family import FAMILY_SIZE, SETTINGS, family, family_demos
from golden.scenes.synth import DEFAULTS, SceneError, synthesize
from quadpf.cli import main
from quadpf.io import InputError, read_demo, read_prior, read_scene, scene_schema, synthesize_scene

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "scene.json"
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
    for shape in ("lissajous", "rosette"):
        got = {k: v["default"] for k, v in defs[shape]["properties"].items() if isinstance(v, dict) and "default" in v}
        assert got == DEFAULTS[shape], shape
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


# --------------------------------------------------------------------- the family

@pytest.fixture(scope="module")
def fam():
    return family("mixed")


def test_family_composition(fam):
    assert len(fam) == FAMILY_SIZE >= 20 and len({n for n, _ in fam}) == len(fam)
    assert family("mixed") == fam  # the same every time
    per_kind = collections.Counter(k for _, s in fam for k in {o["kind"] for o in s["objects"]})
    assert set(per_kind) == set(KINDS) and min(per_kind.values()) >= 2
    assert {len(s["objects"]) for _, s in fam} == {1, 2, 3, 4}
    tilts = [s["tool"]["tilt_deg"] for _, s in fam]
    assert all(5 <= lo < hi <= 40 for lo, hi in tilts)
    assert min(lo for lo, _ in tilts) == 5 and max(hi for _, hi in tilts) == 40
    assert sum(hi <= 15 for _, hi in tilts) >= 3
    revisits = 0
    validator = Draft202012Validator(scene_schema())
    for _, s in fam:
        assert not list(validator.iter_errors(s))
        assert 0.1 <= s["friction"] <= 0.3 and 0.08 <= s["probe_length"] <= 0.15
        assert s["probe_prior"]["width"] == 0.1 and s["probe_prior"]["offset"] != 0
        assert s["noise"] == {**SETTINGS["mixed"], "unloaded_force": 0.3, "unloaded_torque": 0.02}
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


def test_family_demos_are_the_scenes_synthesised(fam):
    demos = family_demos("mixed")
    assert len(demos) == len(fam)
    for (name, scene), demo in zip(fam, demos):
        check_physics(demo, scene["friction"], scene["tool"]["tilt_deg"])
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
