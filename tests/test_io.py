import json
import math
import pickle
from importlib import resources

import numpy as np
import pytest
from jsonschema import Draft202012Validator

from golden.model.demonstration import Demonstration
from golden.model.kinds import KINDS, PARAMS
from golden.model.prior import Noise, ObjectPrior, Prior
from quadpf.io import (
    DEMO_COLUMNS,
    PRIOR_SCHEMA,
    InputError,
    InputWarning,
    atomic_write,
    prior_schema,
    read_demo,
    read_prior,
    write_demo,
    write_prior,
    write_result,
)

HEADER = ",".join(DEMO_COLUMNS)
ROW0 = "0.0,0.1,0.2,0.3,1,0,0,0,0.5,0,-1,0,0,0.01"
ROW1 = "0.01,0.1,0.2,0.3,1,0,0,0,0.5,0,-1,0,0,0.01"


def _demo(rng, n=20, labels=False):
    t = np.cumsum(rng.uniform(1e-3, 2e-2, n)) - 0.5
    p = rng.normal(size=(n, 3))
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    w = rng.normal(scale=10, size=(n, 6))
    lab = [["no_contact", "table", "drum, big", 'say "hi"'][k % 4] for k in range(n)] if labels else None
    return t, p, q, w, lab


def _csv(tmp_path, text, name="demo.csv"):
    f = tmp_path / name
    f.write_bytes(text.encode())
    return f


def _err(path, match=None):
    with pytest.raises(InputError, match=match) as e:
        read_demo(path)
    return e.value


# --------------------------------------------------------------------- demonstration

@pytest.mark.parametrize("labels", [False, True])
def test_demo_round_trip_exact(tmp_path, labels):
    t, p, q, w, lab = _demo(np.random.default_rng(1), labels=labels)
    d = read_demo(write_demo(tmp_path / "sub" / "d.csv", Demonstration(t, p, q, w, lab)))
    assert isinstance(d, Demonstration) and len(d) == 20
    for a, b in ((d.t, t), (d.p, p), (d.q, q), (d.wrench, w)):
        assert np.array_equal(a, b)
    assert d.labels == (tuple(lab) if labels else None)
    assert d.source == str(tmp_path / "sub" / "d.csv")
    assert not d.q.flags.writeable


def test_demo_columns_any_order_label_anywhere_crlf_whitespace(tmp_path):
    cols = ["label"] + list(reversed(DEMO_COLUMNS))
    r0 = ["no_contact"] + list(reversed(ROW0.split(",")))
    r1 = [" table "] + [f" {x}\t" for x in reversed(ROW1.split(","))]
    text = "\r\n".join(",".join(r) for r in (cols, r0, r1)) + "\r\n\r\n"
    d = read_demo(_csv(tmp_path, text))
    assert d.t.tolist() == [0.0, 0.01]
    assert d.p[1].tolist() == [0.1, 0.2, 0.3]
    assert d.wrench[0].tolist() == [0.5, 0, -1, 0, 0, 0.01]
    assert d.labels == ("no_contact", "table")


def test_demo_normalises_quaternion(tmp_path):
    d = read_demo(_csv(tmp_path, f"{HEADER}\n0,0,0,0,1.0005,0,0,0,0,0,0,0,0,0\n"))
    assert d.q[0].tolist() == [1.0, 0.0, 0.0, 0.0]


def test_demo_extra_columns_warn(tmp_path):
    f = _csv(tmp_path, f"{HEADER},temp,\n{ROW0},21.5,\n")
    with pytest.warns(InputWarning, match=r"demo.csv:1:15: ignoring unknown column 'temp'"):
        with pytest.warns(InputWarning, match=r":1:16: ignoring unknown column ''"):
            d = read_demo(f)
    assert d.t.tolist() == [0.0]


@pytest.mark.parametrize("text,line,col,match", [
    ("", 1, 1, "empty"),
    ("\n\n", 1, 1, "empty"),
    (f"{ROW0}\n{ROW1}\n", 1, 1, "numbers, not the header"),
    (f"{HEADER}\n", 2, 1, "no data rows"),
    (f"{HEADER}\n\n", 2, 1, "no data rows"),
    ("t,px,py,pz,qx,qy,qz,fx,fy,fz,mx,my,mz\n0,0,0,0,0,0,0,0,0,0,0,0,0\n", 1, 14, "'qw'"),
    ("t,px,py,pz,qw,qx,qy,qz\n0,0,0,0,1,0,0,0\n", 1, 9, "'fx', 'fy', 'fz', 'mx', 'my', 'mz'"),
    (f"{HEADER},px\n{ROW0},0\n", 1, 15, "duplicate column 'px' .also column 2"),
    (f"{HEADER}\n{ROW0}\n0.01,0,0\n", 3, 4, "3 fields, the header has 14"),
    (f"{HEADER}\n{ROW0},7\n", 2, 15, "15 fields"),
    (f"{HEADER}\n{ROW0}\n\n{ROW1}\n", 3, 1, "empty line"),
    (f"{HEADER}\n{ROW0}\n0.01,0,0,0,abc,0,0,0,0,0,0,0,0,0\n", 3, 5, "column 'qw': not a number: 'abc'"),
    (f"{HEADER}\n0,0,0,0,1,0,0,0,0,0,,0,0,0\n", 2, 11, "column 'fz': empty field"),
    (f"{HEADER}\n0,0,0,0,1,0,0,0,0,0,0,0,1_0,0\n", 2, 13, "column 'my': not a number"),
    (f"{HEADER}\n0,0,nan,0,1,0,0,0,0,0,0,0,0,0\n", 2, 3, "column 'py': 'nan' is not allowed"),
    (f"{HEADER}\n0,0,0,0,1,0,0,0,-inf,0,0,0,0,0\n", 2, 9, "column 'fx': '-inf'.*finite"),
    (f"{HEADER}\n0,0,0,0,1,0,0,0,0,1e999,0,0,0,0\n", 2, 10, "column 'fy': '1e999' overflows"),
    (f"{HEADER}\n{ROW1}\n{ROW0}\n", 3, 1, r"time 0.0 is not after the previous time 0.01 \(line 2\)"),
    (f"{HEADER}\n{ROW0}\n{ROW0}\n", 3, 1, "previous time 0.0"),
    (f"{HEADER}\n{ROW0}\n0.01,0,0,0,1,0.1,0,0,0,0,0,0,0,0\n", 3, 5, "norm 1.00499"),
    (f"{HEADER}\n0,0,0,0,0,0,0,0,0,0,0,0,0,0\n", 2, 5, "norm 0"),
    (f"{HEADER},label\n{ROW0},table\n{ROW1}, \n", 3, 15, "column 'label': empty label"),
    (f'{HEADER},label\n{ROW0},table\n{ROW1},"ta\nble"\n', 4, 15, "column 'label': 'ta.nble' holds a line break"),
    ('t,"px\n', 1, 1, "unreadable CSV row .unexpected end of data"),
    (f'{HEADER},label\n{ROW0},"a"b\n', 2, 1, "unreadable CSV row"),
    (f'{HEADER},label\n{ROW0},a\n{ROW1},"b\n\n', 3, 1, "unexpected end of data"),
])
def test_demo_errors(tmp_path, text, line, col, match):
    e = _err(_csv(tmp_path, text), match)
    assert (e.line, e.column) == (line, col), str(e)
    assert str(e) == f"{tmp_path / 'demo.csv'}:{line}:{col}: {e.message}"


def test_demo_error_after_bad_utf8(tmp_path):
    f = tmp_path / "demo.csv"
    f.write_bytes(f"{HEADER}\n0,0,0,".encode() + b"\xff" + b",1,0,0,0,0,0,0,0,0,0\n")
    e = _err(f, "UTF-8")
    assert (e.line, e.column) == (2, 4)


def test_demo_no_warning_when_erroneous(tmp_path):
    # the unknown-column warning only comes once the file is known to be good
    _err(_csv(tmp_path, f"{HEADER},extra\n0,0,0,0,2,0,0,0,0,0,0,0,0,0,1\n"), "norm")


def test_input_error_is_value_error_and_pickles():
    e = InputError("f.csv", 3, 4, "column 'qw': not a number: 'abc'")
    assert isinstance(e, ValueError)
    e2 = pickle.loads(pickle.dumps(e))
    assert (e2.path, e2.line, e2.column, e2.message) == (e.path, 3, 4, e.message)
    assert str(e2) == "f.csv:3:4: column 'qw': not a number: 'abc'"


@pytest.mark.parametrize("change,match", [
    (dict(t=[0.0, 0.0]), "strictly increasing"),
    (dict(q=[[1, 0, 0, 0], [2, 0, 0, 0]]), "norm"),
    (dict(p=[[0, 0, math.nan], [0, 0, 0]]), "NaN"),
    (dict(wrench=np.zeros((2, 5))), "shape"),
    (dict(labels=["a"]), "entries"),
    (dict(labels=["a", ""]), "non-empty"),
    (dict(labels=["a", "b\n"]), "line breaks"),
])
def test_write_demo_rejects_bad_input(tmp_path, change, match):
    args = dict(t=[0.0, 0.1], p=np.zeros((2, 3)), q=[[1, 0, 0, 0]] * 2, wrench=np.zeros((2, 6)),
                labels=None) | change
    with pytest.raises(ValueError, match=match):
        write_demo(tmp_path / "d.csv", Demonstration(**args))
    assert list(tmp_path.iterdir()) == []


# --------------------------------------------------------------------- prior

PRIOR = """{
  "probe_length": [0.05, 0.15],
  "noise": {"force": 3.0, "torque": 0.33, "distance": 0.0025},
  "objects": [
    {"name": "table", "kind": "plane", "pz": [-0.08, 0.08], "thx": [-0.1, 0.1], "thy": [-0.1, 0.1]},
    {"name": "drum", "kind": "cylinder", "px": [0.1, 0.3], "pz": [0.0, 0.2],
     "thx": [-0.1, 0.1], "thz": [-0.1, 0.1], "r": [0.0, 0.1]},
    {"name": "ball", "kind": "sphere", "px": [0.08, 0.24], "py": [0.08, 0.24],
     "pz": [0.0, 0.16], "r": [0.0, 0.1]}
  ]
}
"""


def _prior(tmp_path, text):
    f = tmp_path / "prior.json"
    f.write_bytes(text.encode())
    return f


def _prior_err(tmp_path, text, match=None):
    with pytest.raises(InputError, match=match) as e:
        read_prior(_prior(tmp_path, text))
    return e.value


def _at(text, needle, nth=0):
    """1-based (line, column) of the nth occurrence of needle in text."""
    i = -1
    for _ in range(nth + 1):
        i = text.index(needle, i + 1)
    return text.count("\n", 0, i) + 1, i - text.rfind("\n", 0, i)


def test_read_prior_interfaces_example(tmp_path):
    pr = read_prior(_prior(tmp_path, PRIOR))
    assert pr.probe_length == (0.05, 0.15)
    assert pr.noise == Noise(force=3.0, torque=0.33, distance=0.0025)
    assert pr.names == ["no_contact", "table", "drum", "ball"]
    drum = pr.objects[1]
    assert drum.kind == "cylinder"
    assert list(drum.ranges) == ["px", "pz", "thx", "thz", "r"]
    assert drum.ranges["r"] == (0.0, 0.1) and all(type(v) is float for v in drum.ranges["r"])


def test_read_prior_minimal_pose_defaults_and_ints(tmp_path):
    pr = read_prior(_prior(tmp_path, '{"objects": [{"kind": "sphere", "r": [0, 1], "name": "b",'
                                     ' "pz": [1, 1]}], "probe_length": [0, 1]}'))
    assert pr.probe_length == (0.0, 1.0) and type(pr.probe_length[0]) is float
    assert pr.objects == (ObjectPrior("b", "sphere", {"pz": (1.0, 1.0), "r": (0.0, 1.0)}),)
    assert list(pr.objects[0].ranges) == ["pz", "r"]  # the kind's order, not the file's
    assert pr.noise == Noise()


def test_prior_round_trip(tmp_path):
    pr = Prior(probe_length=(0.05, 0.15),
               objects=(ObjectPrior("table", "plane", {"pz": (-0.08, 0.08)}),
                        ObjectPrior("egg", "ellipsoid", {"px": (0.1, 0.2), "a": (0.01, 0.1),
                                                         "b": (0.02, 0.1), "c": (0.03, 1 / 3)}),
                        ObjectPrior("saddle", "hyperbolic_cylinder",
                                    {"thy": (-0.1, 0.1), "a": (0.01, 0.1), "c": (0.01, 0.2)})),
               noise=Noise(force=2.5, max_force=40.0))
    f = write_prior(tmp_path / "p" / "prior.json", pr)
    assert read_prior(f) == pr
    assert f.read_text().startswith('{\n  "probe_length"')


def test_write_prior_rejects_invalid(tmp_path):
    pr = Prior(probe_length=(0.05, 0.15), objects=(ObjectPrior("no_contact", "plane", {}),))
    with pytest.raises(ValueError, match="reserved"):
        write_prior(tmp_path / "prior.json", pr)
    assert list(tmp_path.iterdir()) == []


def test_prior_crlf_positions(tmp_path):
    text = PRIOR.replace('"kind": "sphere"', '"kind": "sphre"').replace("\n", "\r\n")
    e = _prior_err(tmp_path, text, "unknown kind 'sphre'; known kinds: plane, sphere, cylinder")
    assert (e.line, e.column) == _at(text, '"sphre"')


@pytest.mark.parametrize("text,needle,nth,match", [
    # JSON syntax, positions as the json module reports them
    ('{"probe_length": [0.05, 0.15],\n  "objects": [}', "}", 0, "invalid JSON"),
    ('{"probe_length": [0.05 0.15]}', "0.15", 0, "invalid JSON: Expecting ','"),
    ('', None, None, "invalid JSON"),
    # strict JSON that the json module accepts
    ('{"probe_length": [NaN, 0.1], "objects": []}', "NaN", 0, "NaN is not a JSON number"),
    ('{"probe_length": [0.1, 0.2], "probe_length": [0.1, 0.2]}', '"probe_length"', 1, "duplicate key"),
    # top level
    ('[1, 2]', "[", 0, "must be a JSON object, got an array"),
    ('{"objects": [{"name": "a", "kind": "plane"}]}', "{", 0, "missing key 'probe_length'"),
    ('{"probe_length": [0, 1]}', "{", 0, "missing key 'objects'"),
    ('{"probe_length": [0, 1], "objects": [], "nosie": {}}', '"nosie"', 0, "unknown key 'nosie'"),
    # probe_length
    ('{"probe_length": [0.1], "objects": []}', "[0.1]", 0, "probe_length must be a list .* got 1 element"),
    ('{"probe_length": 0.1, "objects": []}', "0.1", 0, "got a number"),
    ('{"probe_length": [0.1, "x"], "objects": []}', '"x"', 0, "probe_length: expected a number, got a string"),
    ('{"probe_length": [0.1, true], "objects": []}', 'true', 0, "got a boolean"),
    ('{"probe_length": [0.1, 1e999], "objects": []}', '1e999', 0, "not a finite number"),
    ('{"probe_length": [0.2, 0.1], "objects": []}', "[0.2", 0, "low 0.2 is greater than high 0.1"),
    ('{"probe_length": [-0.2, 0], "objects": []}', "0]", 0, "high must be > 0"),
    # objects
    ('{"probe_length": [0, 1], "objects": []}', "[]", 0, "objects is empty"),
    ('{"probe_length": [0, 1], "objects": {}}', "{}", 0, "objects must be a list, got an object"),
    ('{"probe_length": [0, 1], "objects": [3]}', "3", 0, "object 1 must be a JSON object"),
    ('{"probe_length": [0, 1], "objects": [{"kind": "plane"}]}', '{"kind"', 0, 'object 1 has no "name"'),
    ('{"probe_length": [0, 1], "objects": [{"name": 5, "kind": "plane"}]}', "5", 0, "name must be a string"),
    ('{"probe_length": [0, 1], "objects": [{"name": " ", "kind": "plane"}]}', '" "', 0, "empty name"),
    ('{"probe_length": [0, 1], "objects": [{"name": "a ", "kind": "plane"}]}', '"a "', 0, "whitespace"),
    ('{"probe_length": [0, 1], "objects": [{"name": "no_contact", "kind": "plane"}]}',
     '"no_contact"', 0, "'no_contact' is reserved"),
    ('{"probe_length": [0, 1], "objects": [{"name": "a", "kind": "plane"},\n'
     ' {"name": "a", "kind": "plane"}]}', '"a"', 1, r"duplicate name 'a' \(also object 1, line 1\)"),
    ('{"probe_length": [0, 1], "objects": [{"name": "a"}]}', "{", 1, "'a' has no \"kind\"; known kinds: plane"),
    ('{"probe_length": [0, 1], "objects": [{"name": "a", "kind": ["plane"]}]}', '["plane"]', 0,
     "kind must be a string"),
    ('{"probe_length": [0, 1], "objects": [{"name": "a", "kind": "cube"}]}', '"cube"', 0,
     "unknown kind 'cube'; known kinds: plane, sphere, cylinder, ellipsoid, hyperboloid1, "
     "hyperboloid2, cone, elliptic_cylinder, hyperbolic_cylinder"),
    ('{"probe_length": [0, 1], "objects": [{"name": "a", "kind": "plane", "px": [0, 1]}]}', '"px"', 0,
     "parameter 'px' does not matter for a plane; its parameters are pz, thx, thy"),
    ('{"probe_length": [0, 1], "objects": [{"name": "s", "kind": "sphere", "r": [0, 1], "a": [0, 1]}]}',
     '"a"', 0, "'a' does not matter for a sphere; its parameters are px, py, pz, r"),
    ('{"probe_length": [0, 1], "objects": [{"name": "a", "kind": "plane", "colour": "red"}]}',
     '"colour"', 0, "unknown key 'colour'; allowed: name, kind, pz, thx, thy"),
    ('{"probe_length": [0, 1], "objects": [{"name": "a", "kind": "plane", "pz": [1, -1]}]}',
     "[1, -1]", 0, "'a': pz: low 1.0 is greater than high -1.0"),
    ('{"probe_length": [0, 1], "objects": [{"name": "a", "kind": "plane", "pz": [0, 1, 2]}]}',
     "[0, 1, 2]", 0, "got 3 elements"),
    ('{"probe_length": [0, 1], "objects": [{"name": "a", "kind": "plane", "thx": [0, null]}]}',
     "null", 0, "thx: expected a number, got null"),
    ('{"probe_length": [0, 1], "objects": [{"name": "b", "kind": "sphere", "px": [0, 1]}]}',
     '{"name": "b"', 0, "'b' .sphere. lacks the shape parameter 'r': it has no sensible default"),
    ('{"probe_length": [0, 1], "objects": [{"name": "e", "kind": "cone", "a": [1, 2], "c": [1, 2]}]}',
     '{"name": "e"', 0, "lacks the shape parameter 'b'"),
    ('{"probe_length": [0, 1], "objects": [{"name": "b", "kind": "sphere", "r": [-1, 0]}]}',
     "0]", 0, "'b': r: high must be > 0"),
    # noise
    ('{"probe_length": [0, 1], "noise": [], "objects": []}', "[]", 0, "noise must be an object"),
    ('{"probe_length": [0, 1], "noise": {"forse": 1}, "objects": []}', '"forse"', 0,
     "unknown noise key 'forse'; known: force, torque, distance, unloaded_force"),
    ('{"probe_length": [0, 1], "noise": {"force": 0}, "objects": []}', "0}", 0,
     "noise 'force': must be a positive finite number"),
    ('{"probe_length": [0, 1], "noise": {"torque": "1"}, "objects": []}', '"1"', 0,
     "noise 'torque': expected a number, got a string"),
    ('{"probe_length": [0, 1], "noise": {"friction": -0.1}, "objects": []}', "-0.1", 0,
     "noise 'friction': must be a finite number >= 0, got -0.1"),
    # numbers that no float holds, repeated keys, anywhere
    ('{"probe_length": [0, 1e400], "objects": []}', "1e400", 0,
     "probe_length: 1e400 is not a finite number"),
    ('{"probe_length": [0, 1], "objects": [{"name": "a", "kind": "plane", "pz": [0, -Infinity]}]}',
     "-Infinity", 0, "object 'a': pz: -Infinity is not a JSON number"),
    ('{"probe_length": [0, 1], "objects": [{"name": "a", "kind": "plane", "pz": [0, 1],\n'
     '  "pz": [0, 2]}]}', '"pz"', 1, "duplicate key 'pz' in object 'a'"),
    # the first fault in file order; a value's own fault before its contents'
    ('{"probe_length": [0, 1], "objects": [{"name": "a", "kind": "plane", "pz": [0, 1, 3]},\n'
     ' {"name": 3}]}', "[0, 1, 3]", 0, "'a': pz must be a list .* got 3 elements"),
    ('{"probe_length": [0, 1], "objects": [{"name": "b", "kind": "sphere", "px": [2, 1]}]}',
     "[2, 1]", 0, "'b': px: low 2.0 is greater than high 1.0"),
    ('{"probe_length": [0, 1], "objects": [{"name": "a", "kind": "plane", "pz": [[1], 2]}]}',
     "[1]", 0, "'a': pz: expected a number, got an array"),
    ('{"probe_length": [0, 1], "objects": [{"name": "a", "kind": "plane", "pz": {"lo": 1}}]}',
     '{"lo"', 0, "'a': pz must be a list .* got an object"),
    ('{"probe_length": [0, 1], "objects": [{"name": "a", "kind": "cube", "colour": 1}]}',
     '"colour"', 0, "unknown key 'colour'; allowed: name, kind, px, py, pz, thx, thy, thz, r, a, b, c"),
    ('{"probe_length": [0, 1], "objects": [{"name": "", "kind": "plane"}]}', '""', 0,
     "object 1: empty name"),
    # a key written with escapes is located at its object
    ('{"probe_length": [0, 1], "objects": [{"name": "a", "kind": "plane", "\\u0070x": [0, 1]}]}',
     '{"name"', 0, "parameter 'px' does not matter for a plane"),
])
def test_prior_errors(tmp_path, text, needle, nth, match):
    e = _prior_err(tmp_path, text, match)
    if needle is None:
        assert (e.line, e.column) == (1, 1)
    elif match.startswith("invalid JSON"):
        with pytest.raises(json.JSONDecodeError) as j:
            json.loads(text)
        assert (e.line, e.column) == (j.value.lineno, j.value.colno)
    else:
        assert (e.line, e.column) == _at(text, needle, nth), str(e)
    assert str(e).startswith(f"{tmp_path / 'prior.json'}:{e.line}:{e.column}: ")


def test_prior_parser_full_grammar(tmp_path):
    # strings with every escape, nested arrays, numbers in every form; the offending value
    # is found after all of them
    text = ('{"probe_length": [0, 1e0],\n "objects": [{"name": "a\\"\\\\\\/\\b\\f\\n\\r\\t\\u00e9\\ud83d\\ude00",'
            ' "kind": "plane", "pz": [-0.5E+1, 25e-1]},\n {"name": "\u00e9t\u00e9", "kind": "plane",'
            ' "thx": [0, 1], "thy": [2, 1]}]}')
    e = _prior_err(tmp_path, text, "'\u00e9t\u00e9': thy: low 2.0")
    assert (e.line, e.column) == _at(text, "[2, 1]")
    pr = read_prior(_prior(tmp_path, text.replace("[2, 1]", "[1, 2]")))
    assert pr.objects[0].name == 'a"\\/\b\f\n\r\t\u00e9\U0001F600'
    assert pr.objects[0].ranges == {"pz": (-5.0, 2.5)}


def test_prior_number_beyond_any_float_is_named(tmp_path):
    text = '{"probe_length": [0, ' + "9" * 5000 + '], "objects": []}'
    e = _prior_err(tmp_path, text, r"probe_length: 9999999999\.\.\.9999999999 is not a finite number")
    assert str(e).startswith(f"{tmp_path / 'prior.json'}:1:")


def test_prior_schema_is_published_and_agrees_with_the_tables(tmp_path):
    schema = prior_schema()
    Draft202012Validator.check_schema(schema)
    assert schema["$schema"] == "https://json-schema.org/draft/2020-12/schema"
    assert resources.files("quadpf").joinpath(PRIOR_SCHEMA).is_file()
    assert prior_schema() == schema and prior_schema() is not schema  # a fresh copy
    props = schema["$defs"]["object"]["properties"]
    assert props["kind"]["enum"] == list(KINDS)
    assert set(props) == {"name", "kind", "r", *PARAMS}
    noise = schema["properties"]["noise"]["properties"]
    assert list(noise) == list(Noise.__dataclass_fields__)
    assert {k: v["default"] for k, v in noise.items()} == vars(Noise())
    # the contract's example and what write_prior writes are valid; read_prior agrees
    validator = Draft202012Validator(schema)
    assert not list(validator.iter_errors(json.loads(PRIOR)))
    f = write_prior(tmp_path / "p.json", read_prior(_prior(tmp_path, PRIOR)))
    assert not list(validator.iter_errors(json.loads(f.read_text())))
    # the schema alone rejects what it can express
    for bad in ('{"probe_length": [0, 1], "objects": [{"name": "no_contact", "kind": "plane"}]}',
                '{"probe_length": [0, 1], "objects": [{"name": "a ", "kind": "plane"}]}',
                '{"probe_length": [0, 0], "objects": [{"name": "a", "kind": "plane"}]}',
                '{"probe_length": [0, 1], "noise": {"force": 0}, "objects": [{"name": "a", "kind": "plane"}]}'):
        assert list(validator.iter_errors(json.loads(bad))), bad


def test_prior_friction_may_be_zero(tmp_path):
    pr = read_prior(_prior(tmp_path, '{"probe_length": [0, 1], "noise": {"friction": 0},'
                                     ' "objects": [{"name": "a", "kind": "plane"}]}'))
    assert pr.noise.friction == 0.0 and type(pr.noise.friction) is float


def test_atomic_write(tmp_path):
    f = atomic_write(tmp_path / "a" / "b.txt", "h\u00e9")
    assert f == tmp_path / "a" / "b.txt" and f.read_bytes() == "h\u00e9".encode()
    atomic_write(str(f), b"\x00\x01")
    assert f.read_bytes() == b"\x00\x01"
    assert [p.name for p in f.parent.iterdir()] == ["b.txt"]
    with pytest.raises(TypeError):
        atomic_write(f, 3)
    assert f.read_bytes() == b"\x00\x01" and [p.name for p in f.parent.iterdir()] == ["b.txt"]


# --------------------------------------------------------------------- result

RESULT = {"names": ["no_contact", "table"], "t": [0.0, 0.01],
          "prob": [[1.0, 0.0], [0.9, 0.1]], "map": ["no_contact", "no_contact"],
          "objects": [{"name": "table", "kind": "plane", "params": {"pz": 0.1 + 0.2},
                       "std": {"pz": 1e-300}}],
          "probe_length": {"mean": 0.1003, "std": 0.0004},
          "backend": "float", "particles": 80000, "seed": 1}


def test_write_result_round_trip_and_numpy(tmp_path):
    f = write_result(tmp_path / "out" / "r.json", RESULT)
    assert json.loads(f.read_text()) == RESULT
    text = f.read_text()
    assert '"prob": [\n  [1.0, 0.0],\n  [0.9, 0.1]\n ]' in text
    r = dict(RESULT, t=np.array([0.0, 0.01]), prob=np.array(RESULT["prob"]),
             particles=np.int64(80000), seed=np.uint8(1))
    g = write_result(tmp_path / "r2.json", r)
    assert g.read_text() == text  # deterministic, NumPy or not
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out", "r2.json"]  # no temp files


@pytest.mark.parametrize("bad", [math.nan, math.inf, np.float64(-np.inf)])
def test_write_result_rejects_nonfinite(tmp_path, bad):
    r = dict(RESULT, prob=np.array([[1.0, 0.0], [bad, 0.1]]))
    with pytest.raises(ValueError, match=r"result\['prob'\]\[1\]\[0\]"):
        write_result(tmp_path / "r.json", r)
    assert list(tmp_path.iterdir()) == []


def test_write_result_keeps_old_file_on_failure(tmp_path):
    f = write_result(tmp_path / "r.json", RESULT)
    before = f.read_text()
    with pytest.raises(TypeError):
        write_result(f, dict(RESULT, extra=object()))
    assert f.read_text() == before
    assert [p.name for p in tmp_path.iterdir()] == ["r.json"]
