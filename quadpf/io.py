"""Files of the public contract (INTERFACES.md): the demonstration CSV, the prior JSON, the
result JSON and the scene JSON of ``quadpf synth``.

Readers check everything and raise :class:`InputError`, which names the file, the line
and the column of the fault (1-based; in a CSV the column is the field's index). The
prior file is checked against its published JSON Schema (``quadpf/schemas/
prior.schema.json``, :func:`prior_schema`; jsonschema) and located with json-source-map;
what a schema cannot express is checked here, located the same way. A scene file
likewise (``scene.schema.json``, :func:`scene_schema`), its semantic faults being the
synthesiser's :class:`golden.scenes.synth.SceneError`, located at their JSON path.
Writers check their input first, then write atomically (a temporary file in the same
directory, then ``os.replace``), so a failed write leaves nothing behind.
"""
import csv
import functools
import io
import json
import math
import os
import re
import uuid
import warnings
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np
from json_source_map import calculate as calculate_source_map
from json_source_map.errors import BaseError as SourceMapError
from jsonschema import Draft202012Validator

from golden.model.kinds import KINDS, PARAMS
from golden.model.prior import NO_CONTACT, Noise, ObjectPrior, Prior
from golden.scenes.synth import SceneError, check_scene, synthesize

__all__ = ["InputError", "InputWarning", "DemoData", "DEMO_COLUMNS", "QUAT_TOL", "PRIOR_SCHEMA",
           "atomic_write", "read_demo", "write_demo", "prior_schema", "read_prior", "write_prior",
           "write_result", "SCENE_SCHEMA", "scene_schema", "read_scene", "synthesize_scene"]

DEMO_COLUMNS = ("t", "px", "py", "pz", "qw", "qx", "qy", "qz", "fx", "fy", "fz", "mx", "my", "mz")
LABEL = "label"
QUAT_TOL = 1e-3  # a quaternion whose norm is further than this from 1 is an error
_UNIT_EPS = 4 * np.finfo(float).eps  # norms this close to 1 count as unit and are kept as is


class InputError(ValueError):
    """A fault in an input file, located at ``path:line:column`` (1-based)."""

    def __init__(self, path, line, column, message):
        super().__init__(str(path), int(line), int(column), message)
        self.path, self.line, self.column, self.message = str(path), int(line), int(column), message

    def __str__(self):
        return f"{self.path}:{self.line}:{self.column}: {self.message}"


class InputWarning(UserWarning):
    """Something in an input file was ignored."""


# --------------------------------------------------------------------------- helpers

def _read_text(path, column_of):
    """The file's text (UTF-8, an optional BOM dropped). Bytes that are not UTF-8 are an
    InputError at their line and at ``column_of(the line's bytes before them)``."""
    data = Path(path).read_bytes()
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        line = data.count(b"\n", 0, e.start) + 1
        before = data[data.rfind(b"\n", 0, e.start) + 1:e.start]
        raise InputError(path, line, column_of(before),
                         f"not valid UTF-8 text ({e.reason})") from None


def atomic_write(path, data):
    """Write ``data`` (str or bytes) to ``path`` atomically (a temporary file in the same
    directory, then ``os.replace``; nothing is left behind on failure) and create the
    parent directory. Returns the path as a Path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if isinstance(data, str):
        data = data.encode("utf-8")
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)  # umask applies
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    return path


def _fmt(x):
    """A float as the shortest text that reads back to the same float."""
    return repr(float(x))


# --------------------------------------------------------------------------- demonstration

@dataclass(frozen=True, eq=False)
class DemoData:
    """A demonstration: ``t`` (T,) s, ``p`` (T, 3) m and ``q`` (T, 4) (qw, qx, qy, qz), unit
    norm, the pose of the tool frame in the world; ``wrench`` (T, 6) (fx, fy, fz, mx, my,
    mz) N and Nm in the tool frame; ``labels`` the ground-truth names or None. The arrays
    are read-only."""
    t: np.ndarray
    p: np.ndarray
    q: np.ndarray
    wrench: np.ndarray
    labels: tuple | None
    path: str

    def __len__(self):
        return len(self.t)


_NUMBER = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?")
_NONFINITE = re.compile(r"[+-]?(?:nan|inf|infinity)", re.IGNORECASE)


def read_demo(path):
    """Read and check a demonstration CSV (see INTERFACES.md). Returns a :class:`DemoData`.

    Raises :class:`InputError` naming the file, the line and the column (the field's
    1-based index) of the first fault; warns with :class:`InputWarning` about ignored
    columns, after the whole file has been checked."""
    text = _read_text(path, lambda before: before.count(b",") + 1)
    rows = []  # (line number, fields)
    reader = csv.reader(io.StringIO(text, newline=""), strict=True)
    try:
        for fields in reader:
            rows.append((reader.line_num, [f.strip() for f in fields]))
    except csv.Error as e:
        line = rows[-1][0] + 1 if rows else 1  # where the faulty row begins
        raise InputError(path, line, 1, f"unreadable CSV row ({e}); check the quotes") from None
    while rows and not any(rows[-1][1]):  # trailing blank lines
        rows.pop()
    if not rows:
        raise InputError(path, 1, 1, "the file is empty; expected the header "
                         + ",".join(DEMO_COLUMNS))

    # header
    hline, header = rows[0]
    if not any(header):
        raise InputError(path, hline, 1, "empty line; expected the header "
                         + ",".join(DEMO_COLUMNS))
    if all(_NUMBER.fullmatch(h) or _NONFINITE.fullmatch(h) for h in header):
        raise InputError(path, hline, 1, "the first row holds numbers, not the header "
                         + ",".join(DEMO_COLUMNS))
    where = {}
    for i, name in enumerate(header):
        if name in where:
            raise InputError(path, hline, i + 1, f"duplicate column {name!r} (also column "
                             f"{where[name] + 1})")
        where[name] = i
    missing = [c for c in DEMO_COLUMNS if c not in where]
    if missing:
        s = "s" if len(missing) > 1 else ""
        raise InputError(path, hline, len(header) + 1,
                         f"missing column{s} {', '.join(map(repr, missing))}; the header must "
                         f"hold {','.join(DEMO_COLUMNS)} (and optionally {LABEL})")
    extra = [(i, h) for i, h in enumerate(header) if h not in DEMO_COLUMNS and h != LABEL]
    data = rows[1:]
    if not data:
        raise InputError(path, hline + 1, 1, "no data rows after the header")

    # rows
    n = len(header)
    cols = [where[c] for c in DEMO_COLUMNS]
    lab = where.get(LABEL)
    values = np.empty((len(data), len(DEMO_COLUMNS)))
    labels = [] if lab is not None else None
    for r, (line, fields) in enumerate(data):
        if len(fields) != n:
            if not any(fields):
                raise InputError(path, line, 1, f"empty line; expected {n} fields")
            raise InputError(path, line, min(len(fields), n) + 1,
                             f"row has {len(fields)} field{'s' * (len(fields) != 1)}, "
                             f"the header has {n}")
        for j, i in enumerate(cols):
            s = fields[i]
            if _NUMBER.fullmatch(s):
                values[r, j] = float(s)
                continue
            if not s:
                msg = "empty field; expected a number"
            elif _NONFINITE.fullmatch(s):
                msg = f"{s!r} is not allowed; numbers must be finite"
            else:
                msg = f"not a number: {s!r}"
            raise InputError(path, line, i + 1, f"column {header[i]!r}: {msg}")
        if lab is not None:
            if not fields[lab]:
                raise InputError(path, line, lab + 1, f"column {LABEL!r}: empty label")
            labels.append(fields[lab])
    finite = np.isfinite(values)  # e.g. 1e999 overflows to inf
    if not finite.all():
        r, j = np.argwhere(~finite)[0]
        raise InputError(path, data[r][0], cols[j] + 1, f"column {DEMO_COLUMNS[j]!r}: "
                         f"{data[r][1][cols[j]]!r} overflows; numbers must be finite")

    t = values[:, 0]
    bad = np.flatnonzero(np.diff(t) <= 0)
    if bad.size:
        r = bad[0] + 1
        raise InputError(path, data[r][0], where["t"] + 1,
                         f"column 't': time {_fmt(t[r])} is not after the previous time "
                         f"{_fmt(t[r - 1])} (line {data[r - 1][0]}); time must be strictly "
                         f"increasing")
    q = values[:, 4:8].copy()
    norm = np.sqrt(np.sum(q * q, axis=1))
    bad = np.flatnonzero(np.abs(norm - 1.0) > QUAT_TOL)
    if bad.size:
        r = bad[0]
        raise InputError(path, data[r][0], where["qw"] + 1,
                         f"columns 'qw','qx','qy','qz': the quaternion has norm {norm[r]:.6g}; "
                         f"it must be 1 within {QUAT_TOL:g}")
    off = np.abs(norm - 1.0) > _UNIT_EPS  # leave unit quaternions bit-exact
    q[off] /= norm[off, None]

    for i, h in extra:
        warnings.warn(f"{path}:{hline}:{i + 1}: ignoring unknown column {h!r}",
                      InputWarning, stacklevel=2)
    arrays = [np.ascontiguousarray(a) for a in (t, values[:, 1:4], q, values[:, 8:14])]
    for a in arrays:
        a.setflags(write=False)
    return DemoData(*arrays, labels=tuple(labels) if labels is not None else None,
                    path=str(path))


def _check_demo(t, p, q, wrench, labels):
    t = np.asarray(t, dtype=float)
    if t.ndim != 1 or t.size == 0:
        raise ValueError(f"t must be a non-empty 1-d array, got shape {t.shape}")
    n = t.size
    out = [t]
    for name, a, m in (("p", p, 3), ("q", q, 4), ("wrench", wrench, 6)):
        a = np.asarray(a, dtype=float)
        if a.shape != (n, m):
            raise ValueError(f"{name} must have shape ({n}, {m}), got {a.shape}")
        out.append(a)
    for name, a in zip(("t", "p", "q", "wrench"), out):
        if not np.isfinite(a).all():
            raise ValueError(f"{name} holds NaN or infinity at index "
                             f"{tuple(int(i) for i in np.argwhere(~np.isfinite(a))[0])}")
    if n > 1 and not (np.diff(t) > 0).all():
        k = int(np.flatnonzero(np.diff(t) <= 0)[0]) + 1
        raise ValueError(f"t must be strictly increasing; t[{k}] = {t[k]!r} <= t[{k - 1}] = "
                         f"{t[k - 1]!r}")
    norm = np.linalg.norm(out[2], axis=1)
    if (np.abs(norm - 1) > QUAT_TOL).any():
        k = int(np.flatnonzero(np.abs(norm - 1) > QUAT_TOL)[0])
        raise ValueError(f"q[{k}] has norm {norm[k]:.6g}; it must be 1 within {QUAT_TOL:g}")
    if labels is not None:
        labels = list(labels)
        if len(labels) != n:
            raise ValueError(f"labels has {len(labels)} entries, expected {n}")
        for k, s in enumerate(labels):
            if not isinstance(s, str) or not s or s != s.strip() or "\n" in s or "\r" in s:
                raise ValueError(f"labels[{k}] = {s!r}: a label must be a non-empty string "
                                 f"without surrounding whitespace or line breaks")
    return out, labels


def write_demo(path, t, p, q, wrench, labels=None):
    """Write a demonstration CSV: the header ``t,px,...,mz`` (``label`` last when labels
    are given), numbers written so they read back exactly. Checks the same conditions as
    :func:`read_demo` (ValueError) before writing anything. Returns the path."""
    (t, p, q, wrench), labels = _check_demo(t, p, q, wrench, labels)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(DEMO_COLUMNS + ((LABEL,) if labels is not None else ()))
    values = np.column_stack([t, p, q, wrench]).tolist()
    for k, row in enumerate(values):
        fields = [repr(x) for x in row]
        if labels is not None:
            fields.append(labels[k])
        w.writerow(fields)
    return atomic_write(path, buf.getvalue())


# --------------------------------------------------------------------------- prior

PRIOR_SCHEMA = "schemas/prior.schema.json"  # in the package: quadpf/schemas/prior.schema.json
_NOISE_KEYS = tuple(Noise.__dataclass_fields__)
_TOP_KEYS = ("probe_length", "noise", "objects")
_OBJECT_KEYS = ("name", "kind")
_SHAPE = ("r", "a", "b", "c")


def prior_schema():
    """The prior file's JSON Schema (draft 2020-12) as shipped in the package
    (``quadpf/schemas/prior.schema.json``), a fresh dict. Beyond it, :func:`read_prior`
    checks what a schema cannot say (see the schema's description)."""
    text = resources.files(__package__).joinpath(PRIOR_SCHEMA).read_text(encoding="utf-8")
    return json.loads(text)


@functools.lru_cache(maxsize=None)
def _prior_validator():
    return Draft202012Validator(prior_schema())


class _BadNumber:
    """A number that no float holds (NaN, Infinity, a literal beyond the double range),
    kept in its place by the decoder so that the fault can be located."""
    __slots__ = ("text", "why")

    def __init__(self, text, why):
        self.text = text if len(text) <= 24 else f"{text[:10]}...{text[-10:]}"
        self.why = why


class _Object(dict):
    """A decoded JSON object that remembers its repeated keys (``json`` keeps the last)."""
    __slots__ = ("repeated",)


def _object(pairs):
    obj = _Object()
    obj.repeated = []
    for k, v in pairs:
        if k in obj and k not in obj.repeated:
            obj.repeated.append(k)
        obj[k] = v
    return obj


def _float(text):
    x = float(text)
    return x if math.isfinite(x) else _BadNumber(text, "is not a finite number (beyond the "
                                                       "range of a double)")


def _integer(text):
    try:
        v = int(text)
        float(v)
    except (ValueError, OverflowError):  # too many digits for int() or for a float
        return _BadNumber(text, "is not a finite number (beyond the range of a double)")
    return v


def _constant(text):
    return _BadNumber(text, "is not a JSON number; numbers must be finite")


def _decode(text, path):
    """The JSON value of ``text``; syntax errors as the json module words and locates them."""
    try:
        return json.loads(text, object_pairs_hook=_object, parse_float=_float,
                          parse_int=_integer, parse_constant=_constant)
    except json.JSONDecodeError as e:
        raise InputError(path, e.lineno, e.colno, f"invalid JSON: {e.msg}") from None
    except RecursionError:
        raise InputError(path, 1, 1, "JSON nested too deeply") from None


class _Positions:
    """1-based (line, column) of the values and keys of a JSON text by their path (a
    tuple of keys and indices), from json-source-map's map of JSON pointers; computed on
    the first use, that is only when there is a fault to report. A path the map lacks
    (a key written with escapes) falls back to the nearest enclosing value."""

    def __init__(self, text, path):
        self.text, self.path, self._map = text, path, None

    def __call__(self, where, key=False):
        if self._map is None:
            try:
                self._map = calculate_source_map(self.text)
            except (ValueError, RecursionError, SourceMapError):
                self._map = {}
        where = tuple(where)
        while True:
            entry = self._map.get("".join(f"/{p}" for p in where))
            if entry is not None:
                loc = entry.key_start if key and entry.key_start is not None else entry.value_start
                return loc.line + 1, loc.column + 1
            if not where:
                return 1, 1
            where, key = where[:-1], False

    def fail(self, where, message, key=False):
        """Raise the InputError of ``message`` at the value (or key) at ``where``."""
        raise InputError(self.path, *self(where, key), message)


def _what(v):
    """A JSON value's type, as the messages name it."""
    if isinstance(v, bool):
        return "a boolean"
    if isinstance(v, (int, float)):
        return "a number"
    return ("a string" if isinstance(v, str) else "an object" if isinstance(v, dict) else
            "an array" if isinstance(v, list) else "null" if v is None else type(v).__name__)


def _valid_name(name):
    return isinstance(name, str) and bool(name) and name == name.strip() and name != NO_CONTACT


def _object_label(obj, i):
    """``object 'name'`` once the object has a valid name, else ``object k`` (1-based)."""
    name = obj.get("name") if isinstance(obj, dict) else None
    return f"object {name!r}" if _valid_name(name) else f"object {i + 1}"


def _is_range(where):
    """Whether the value at ``where`` is meant to be a [low, high] range."""
    return where == ("probe_length",) or (len(where) == 3 and where[0] == "objects"
                                          and isinstance(where[1], int)
                                          and where[2] not in _OBJECT_KEYS)


def _label(doc, where):
    """What the messages call the value at ``where``: ``probe_length``, ``noise 'force'``,
    ``object 'drum': r``, ... (a range's elements are named after the range)."""
    if not where:
        return "the prior"
    if where[0] == "noise" and len(where) > 1:
        return f"noise {where[1]!r}"
    if where[0] == "objects" and len(where) > 1 and isinstance(where[1], int):
        label = _object_label(doc["objects"][where[1]], where[1])
        return label if len(where) == 2 else f"{label}: {where[2]}"
    return where[0] if isinstance(where[0], str) else "the prior"


def _schema_fault(err, doc):
    """(path, at the key?, message) of a jsonschema error, in the reader's words."""
    where, kw, v = tuple(err.absolute_path), err.validator, err.instance
    name, parent = _label(doc, where), where[:-1]
    obj = where[:1] == ("objects",) and len(where) >= 2  # in an object of the list
    if kw == "type":
        if not where:
            return where, False, f"the prior must be a JSON object, got {_what(v)}"
        if _is_range(where):
            return where, False, f"{name} must be a list [low, high] of 2 numbers, got {_what(v)}"
        if _is_range(parent) or where[0] == "noise" and len(where) == 2:
            return where, False, f"{name}: expected a number, got {_what(v)}"
        if obj and len(where) == 2:
            return where, False, f"object {where[1] + 1} must be a JSON object, got {_what(v)}"
        if obj and where[2] == "name":
            return where, False, f"object {where[1] + 1}: name must be a string, got {_what(v)}"
        if obj and where[2] == "kind":
            return where, False, f"{_label(doc, where[:2])}: kind must be a string, got {_what(v)}"
        kinds = err.validator_value if isinstance(err.validator_value, list) else [err.validator_value]
        expected = " or ".join({"object": "an object", "array": "a list"}.get(t, f"a {t}")
                               for t in kinds)
        return where, False, f"{name} must be {expected}, got {_what(v)}"
    if kw in ("minItems", "maxItems") and _is_range(where):
        return where, False, (f"{name} must be a list [low, high] of 2 numbers, got {len(v)} "
                              f"element{'s' * (len(v) != 1)}")
    if kw == "minItems" and where == ("objects",):
        return where, False, "objects is empty; list at least one object"
    if kw == "exclusiveMinimum" and _is_range(parent):
        return where, False, f"{name}: high must be > 0, got {v!r}"
    if kw == "exclusiveMinimum" and where[:1] == ("noise",):
        return where, False, f"{name}: must be a positive finite number, got {v!r}"
    if kw == "minimum" and where[:1] == ("noise",):
        return where, False, f"{name}: must be a finite number >= 0, got {v!r}"
    if kw == "required":
        key = next(k for k in err.validator_value if k not in v)
        if not where:
            return where, False, f"missing key {key!r}"
        if obj and key == "name":
            return where, False, f'object {where[1] + 1} has no "name"'
        if obj and key == "kind":
            return where, False, f'{name} has no "kind"; known kinds: {", ".join(KINDS)}'
        return where, False, f"{name} lacks the key {key!r}"
    if kw == "additionalProperties":
        key = next(k for k in v if k not in err.schema.get("properties", {}))
        at = where + (key,)
        if not where:
            return at, True, f"unknown key {key!r}; the prior holds {', '.join(_TOP_KEYS)}"
        if where == ("noise",):
            return at, True, f"unknown noise key {key!r}; known: {', '.join(_NOISE_KEYS)}"
        if obj:
            kind = KINDS.get(v.get("kind")) if isinstance(v.get("kind"), str) else None
            params = kind.params if kind else PARAMS[:6] + _SHAPE
            return at, True, f"{name}: unknown key {key!r}; allowed: {', '.join(_OBJECT_KEYS + params)}"
    if obj and where[2:] == ("name",):
        k = where[1] + 1
        if kw == "pattern":
            return where, False, (f"object {k}: empty name" if not v.strip() else
                                  f"object {k}: name {v!r} begins or ends with whitespace")
        if kw == "not":
            return where, False, f"object {k}: the name {NO_CONTACT!r} is reserved"
    if kw == "enum" and obj and where[2:] == ("kind",):
        return where, False, (f"{_label(doc, where[:2])}: unknown kind {v!r}; known kinds: "
                              f"{', '.join(KINDS)}")
    return where, False, f"{name}: {err.message}"  # a rule of the schema without words here


_FIRST = {"type": 0, "required": 1}  # of two faults of one value, the one reported (rank)


def _document_order(doc, where):
    """A sort key that puts a value before its contents and the contents in file order."""
    order, v = [], doc
    for p in where:
        order.append(list(v).index(p) if isinstance(v, dict) else p)
        v = v[p]
    return tuple(order)


def _check_decoded(doc, at, label=None):
    """The faults json.loads lets through: repeated keys and non-finite numbers, the
    first in file order; ``label(doc, where)`` names a value (the prior's by default)."""
    label = label or _label
    stack = [((), doc)]
    while stack:
        where, v = stack.pop()
        if isinstance(v, _BadNumber):
            at.fail(where, f"{label(doc, where)}: {v.text} {v.why}")
        if isinstance(v, dict):
            if v.repeated:
                inside = f" in {label(doc, where)}" if where else ""
                at.fail(where + (v.repeated[0],), f"duplicate key {v.repeated[0]!r}{inside}",
                        key=True)
            children = list(v.items())
        elif isinstance(v, list):
            children = list(enumerate(v))
        else:
            continue
        stack.extend((where + (k,), c) for k, c in reversed(children))


def _get(doc, where):
    for p in where:
        doc = doc[p]
    return doc


def _is_pair(v):
    return isinstance(v, list) and len(v) == 2 and all(
        isinstance(x, (int, float)) and not isinstance(x, bool) for x in v)


def _beyond_schema(doc, at):
    """The faults a schema cannot express, as (sort key, path, at the key?, message),
    judged on every value that is well-formed enough (so they can be reported in file
    order beside the schema's): low > high, a parameter that does not matter for the
    object's kind, a duplicate name, a shape parameter left out (sorted after the
    object's members, located at the object)."""
    def fault(where, key, message, rank, after=()):
        return (_document_order(doc, where) + after, rank), where, key, message

    if not isinstance(doc, dict):
        return
    objects = doc.get("objects") if isinstance(doc.get("objects"), list) else []
    ranges = [("probe_length",)] + [("objects", i, key) for i, obj in enumerate(objects)
                                    if isinstance(obj, dict) for key in obj if key not in _OBJECT_KEYS]
    for where in ranges:
        v = _get(doc, where) if where[0] in doc else None
        if _is_pair(v) and float(v[0]) > float(v[1]):
            yield fault(where, False, f"{_label(doc, where)}: low {float(v[0])!r} is greater "
                                      f"than high {float(v[1])!r}", 2)
    seen = {}
    for i, obj in enumerate(objects):
        if not isinstance(obj, dict):
            continue
        name, label = obj.get("name"), _object_label(obj, i)
        if _valid_name(name):
            if name in seen:
                k = seen[name]
                yield fault(("objects", i, "name"), False, f"duplicate name {name!r} (also object "
                            f"{k + 1}, line {at(('objects', k, 'name'))[0]})", 2)
            else:
                seen[name] = i
        kind = KINDS.get(obj.get("kind")) if isinstance(obj.get("kind"), str) else None
        if kind is None:
            continue
        for key in obj:
            if (key in PARAMS or key in _SHAPE) and key not in kind.params:
                yield fault(("objects", i, key), True, f"{label}: parameter {key!r} does not matter "
                            f"for a {kind.name}; its parameters are {', '.join(kind.params)}", -1)
        for p in kind.params:
            if p in _SHAPE and p not in obj:
                yield fault(("objects", i), False, f"{label} ({kind.name}) lacks the shape "
                            f"parameter {p!r}: it has no sensible default", 1, (len(obj),))


def _parse_prior(text, path):
    doc = _decode(text, path)
    at = _Positions(text, path)
    _check_decoded(doc, at)
    faults = [((_document_order(doc, e.absolute_path), _FIRST.get(e.validator, 2)), *_schema_fault(e, doc))
              for e in _prior_validator().iter_errors(doc)]
    faults += _beyond_schema(doc, at)
    if faults:  # the first in file order, a value's own fault before its contents'
        _, where, key, message = min(faults, key=lambda f: f[0])
        at.fail(where, message, key=key)

    def pair(v):
        return float(v[0]), float(v[1])

    objects = []
    for entry in doc["objects"]:
        kind = KINDS[entry["kind"]]
        objects.append(ObjectPrior(name=entry["name"], kind=kind.name,
                                   ranges={p: pair(entry[p]) for p in kind.params if p in entry}))
    return Prior(probe_length=pair(doc["probe_length"]), objects=tuple(objects),
                 noise=Noise(**{k: float(x) for k, x in doc.get("noise", {}).items()}))


def read_prior(path):
    """Read and check a prior JSON file (INTERFACES.md; its JSON Schema is
    :func:`prior_schema`). Returns a :class:`golden.model.prior.Prior` whose ranges are
    (low, high) float tuples in the kind's parameter order; pose parameters that are not
    listed are held at 0.

    Raises :class:`InputError` at the line and column of the offending value or key: a
    JSON syntax error, a repeated key or a number that is not finite, then the first fault
    against the schema (a value before its contents, the contents in file order), then
    the checks beyond the schema (low > high, a parameter that does not matter for its
    kind, a duplicate name, a shape parameter left out)."""
    text = _read_text(path, lambda before: len(before.decode("utf-8", "replace")) + 1)
    return _parse_prior(text, path)


def write_prior(path, prior):
    """Write ``prior.to_json()`` (indent 2) atomically after checking that it reads back
    (ValueError otherwise). Returns the path."""
    text = json.dumps(prior.to_json(), indent=2, allow_nan=False) + "\n"
    try:
        _parse_prior(text, path)
    except InputError as e:
        raise ValueError(f"not a valid prior: {e.message}") from None
    return atomic_write(path, text)


# --------------------------------------------------------------------------- scene

SCENE_SCHEMA = "schemas/scene.schema.json"  # in the package: quadpf/schemas/scene.schema.json
_TYPE_WORDS = {"object": "an object", "array": "a list", "number": "a number", "string": "a string",
               "integer": "an integer", "boolean": "a boolean", "null": "null"}
_BOUNDS = {"minimum": ">=", "exclusiveMinimum": ">", "maximum": "<=", "exclusiveMaximum": "<"}


def scene_schema():
    """The scene file's JSON Schema (draft 2020-12) as shipped in the package
    (``quadpf/schemas/scene.schema.json``), a fresh dict."""
    text = resources.files(__package__).joinpath(SCENE_SCHEMA).read_text(encoding="utf-8")
    return json.loads(text)


@functools.lru_cache(maxsize=None)
def _scene_validator():
    return Draft202012Validator(scene_schema())


def _dotted(where):
    return "".join(f"[{p}]" if isinstance(p, int) else f".{p}" for p in where).lstrip(".")


def _scene_label(doc, where):
    """What the messages call the value at ``where``: ``stroke 2: force.mean``,
    ``object 'drum': prior.px``, ``tool.tilt_deg``, ..."""
    if not where:
        return "the scene"
    head = where[0]
    if head in ("objects", "strokes") and len(where) > 1 and isinstance(where[1], int):
        label = (_object_label(doc["objects"][where[1]], where[1]) if head == "objects"
                 else f"stroke {where[1] + 1}")
        return f"{label}: {_dotted(where[2:])}" if len(where) > 2 else label
    return _dotted(where)


def _scene_fault(err, doc):
    """(path, at the key?, message) of a jsonschema error on a scene, in the reader's words."""
    where, kw, v = tuple(err.absolute_path), err.validator, err.instance
    name = _scene_label(doc, where)
    if kw == "type":
        if not where:
            return where, False, f"the scene must be a JSON object, got {_what(v)}"
        kinds = err.validator_value if isinstance(err.validator_value, list) else [err.validator_value]
        return where, False, f"{name} must be {' or '.join(_TYPE_WORDS[k] for k in kinds)}, got {_what(v)}"
    if kw in ("minItems", "maxItems"):
        if err.schema.get("minItems") == err.schema.get("maxItems"):
            n = err.schema["minItems"]
            return where, False, f"{name} must be a list of {n} numbers, got {len(v)} element{'s' * (len(v) != 1)}"
        return where, False, f"{name} is empty; list at least {err.validator_value}"
    if kw in _BOUNDS:
        return where, False, f"{name} must be {_BOUNDS[kw]} {err.validator_value!r}, got {v!r}"
    if kw == "required":
        key = next(k for k in err.validator_value if k not in v)
        return where, False, f"missing key {key!r}" if not where else f"{name} lacks the key {key!r}"
    if kw == "additionalProperties":
        key = next(k for k in v if k not in err.schema.get("properties", {}))
        allowed = ", ".join(err.schema.get("properties", {}))
        return where + (key,), True, f"{name}: unknown key {key!r}; allowed: {allowed}"
    if kw == "enum":
        if where[-1:] == ("kind",):
            return where, False, f"{name}: unknown kind {v!r}; known kinds: {', '.join(KINDS)}"
        return where, False, f"{name}: {v!r} is not one of {', '.join(map(repr, err.validator_value))}"
    if where[-1:] == ("name",) and kw in ("pattern", "not"):
        label = f"object {where[1] + 1}" if len(where) == 3 else name
        if kw == "not":
            return where, False, f"{label}: the name {NO_CONTACT!r} is reserved"
        return where, False, (f"{label}: empty name" if not v.strip() else
                              f"{label}: name {v!r} begins or ends with whitespace")
    return where, False, f"{name}: {err.message}"  # a rule of the schema without words here


def _plain_json(v):
    """A decoded JSON value as plain dicts and lists."""
    if isinstance(v, dict):
        return {k: _plain_json(x) for k, x in v.items()}
    if isinstance(v, list):
        return [_plain_json(x) for x in v]
    return v


def _parse_scene(text, path):
    """(the scene, its positions): checked for syntax, repeated keys and non-finite
    numbers, against the schema, then by the synthesiser's static checks."""
    doc = _decode(text, path)
    at = _Positions(text, path)
    _check_decoded(doc, at, _scene_label)
    faults = [((_document_order(doc, e.absolute_path), _FIRST.get(e.validator, 2)), *_scene_fault(e, doc))
              for e in _scene_validator().iter_errors(doc)]
    if faults:  # the first in file order, a value's own fault before its contents'
        _, where, key, message = min(faults, key=lambda f: f[0])
        at.fail(where, message, key=key)
    doc = _plain_json(doc)
    try:
        check_scene(doc)
    except SceneError as e:
        at.fail(e.where, e.message, key=e.key)
    return doc, at


def read_scene(path):
    """Read and check a scene JSON file (README, "Scene format"; its JSON Schema is
    :func:`scene_schema`). Returns the scene as plain dicts and lists, as written
    (:func:`golden.scenes.synth.synthesize` fills in the defaults).

    Raises :class:`InputError` at the line and column of the offending value or key: a
    JSON syntax error, a repeated key or a number that is not finite, then the first fault
    against the schema in file order, then the synthesiser's checks beyond the schema (an
    unknown object in a stroke, a true value outside its prior box, ...). What depends on
    the seed (clearances, a path leaving its object's extent) is checked by
    :func:`synthesize_scene`."""
    text = _read_text(path, lambda before: len(before.decode("utf-8", "replace")) + 1)
    return _parse_scene(text, path)[0]


def synthesize_scene(path, seed=0):
    """The :class:`golden.scenes.synth.Demo` of the scene file ``path`` for ``seed``: as
    :func:`read_scene`, and a fault found while synthesising (a probe too close to an
    object, a path leaving its object's extent, a tilt outside the tool's range) is an
    :class:`InputError` located at the part of the scene it concerns."""
    text = _read_text(path, lambda before: len(before.decode("utf-8", "replace")) + 1)
    doc, at = _parse_scene(text, path)
    try:
        return synthesize(doc, seed)
    except SceneError as e:
        at.fail(e.where, e.message, key=e.key)


# --------------------------------------------------------------------------- result

def _plain(v, where):
    """``v`` as plain JSON types (NumPy arrays and scalars converted, tuples as lists);
    ValueError for NaN or infinity, TypeError for anything JSON cannot hold."""
    if isinstance(v, np.ndarray):
        v = v.tolist()
    elif isinstance(v, np.generic):
        v = v.item()
    if v is None or isinstance(v, (bool, str)):
        return v
    if isinstance(v, int):
        return int(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            raise ValueError(f"result{where} is {v!r}; the result must hold finite numbers")
        return float(v)
    if isinstance(v, dict):
        out = {}
        for k, x in v.items():
            if not isinstance(k, str):
                raise TypeError(f"result{where}: key {k!r} is not a string")
            out[k] = _plain(x, f"{where}[{k!r}]")
        return out
    if isinstance(v, (list, tuple)):
        return [_plain(x, f"{where}[{i}]") for i, x in enumerate(v)]
    raise TypeError(f"result{where}: {type(v).__name__} cannot be written as JSON")


def _dumps(v, level=0):
    """Readable, compact, deterministic JSON: containers of scalars on one line,
    everything else one item per line."""
    pad = " " * level
    if isinstance(v, dict) and v and not all(_flat(x) for x in v.values()):
        items = [f"{pad} {json.dumps(k)}: {_dumps(x, level + 1)}" for k, x in v.items()]
        return "{\n" + ",\n".join(items) + "\n" + pad + "}"
    if isinstance(v, list) and v and not all(_flat(x) for x in v):
        items = [f"{pad} {_dumps(x, level + 1)}" for x in v]
        return "[\n" + ",\n".join(items) + "\n" + pad + "]"
    return json.dumps(v, allow_nan=False, separators=(", ", ": "))


def _flat(v):
    return not isinstance(v, (dict, list))


def write_result(path, result):
    """Write the result JSON atomically. Floats are written so they read back exactly;
    NaN or infinity anywhere is a ValueError and nothing is written. Returns the path."""
    if not isinstance(result, dict):
        raise TypeError("the result must be a dict")
    return atomic_write(path, _dumps(_plain(result, "")) + "\n")
