"""Files of the public contract (INTERFACES.md): the demonstration CSV, the prior JSON and
the result JSON.

Readers check everything and raise :class:`InputError`, which names the file, the line
and the column of the fault (1-based; in a CSV the column is the field's index).
Writers check their input first, then write atomically (a temporary file in the same
directory, then ``os.replace``), so a failed write leaves nothing behind.
"""
import csv
import io
import json
import math
import os
import re
import uuid
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from golden.model.kinds import KINDS, PARAMS
from golden.model.prior import NO_CONTACT, Noise, ObjectPrior, Prior

__all__ = ["InputError", "InputWarning", "DemoData", "DEMO_COLUMNS", "QUAT_TOL",
           "read_demo", "write_demo", "read_prior", "write_prior", "write_result"]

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


def _atomic_write(path, data):
    """Write ``data`` (str or bytes) to ``path`` atomically; create the parent directory."""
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
    return _atomic_write(path, buf.getvalue())


# --------------------------------------------------------------------------- JSON with positions

class _Node:
    """A parsed JSON value and its offset in the text. Objects hold ``{key: (key offset,
    node)}``, arrays a list of nodes, scalars the Python value."""
    __slots__ = ("value", "pos")

    def __init__(self, value, pos):
        self.value, self.pos = value, pos


class _JSONFault(Exception):
    def __init__(self, pos, message):
        super().__init__(message)
        self.pos, self.message = pos, message


_WS = re.compile(r"[ \t\n\r]*")
_JNUMBER = re.compile(r"-?(?:0|[1-9]\d*)(\.\d+)?([eE][-+]?\d+)?")
_STRCHUNK = re.compile(r'[^"\\\x00-\x1f]*')
_ESCAPES = {'"': '"', "\\": "\\", "/": "/", "b": "\b", "f": "\f", "n": "\n", "r": "\r", "t": "\t"}
_HEX4 = re.compile(r"[0-9a-fA-F]{4}")


class _Parser:
    """Recursive descent over strict JSON (RFC 8259): no NaN/Infinity, no duplicate keys."""

    def __init__(self, text):
        self.s = text

    def parse(self):
        i = self.ws(0)
        node, i = self.value(i)
        i = self.ws(i)
        if i != len(self.s):
            raise _JSONFault(i, "extra data after the JSON value")
        return node

    def ws(self, i):
        return _WS.match(self.s, i).end()

    def value(self, i):
        s = self.s
        c = s[i:i + 1]
        if c == "{":
            return self.obj(i)
        if c == "[":
            return self.arr(i)
        if c == '"':
            v, j = self.string(i)
            return _Node(v, i), j
        for word, v in (("true", True), ("false", False), ("null", None)):
            if s.startswith(word, i):
                return _Node(v, i), i + len(word)
        m = _JNUMBER.match(s, i)
        if m:
            v = float(m.group()) if m.group(1) or m.group(2) else int(m.group())
            return _Node(v, i), m.end()
        for word in ("NaN", "Infinity", "-Infinity"):
            if s.startswith(word, i):
                raise _JSONFault(i, f"{word} is not a JSON number; numbers must be finite")
        raise _JSONFault(i, "expected a value" if c else "unexpected end of the file")

    def obj(self, start):
        out = {}
        i = self.ws(start + 1)
        if self.s.startswith("}", i):
            return _Node(out, start), i + 1
        while True:
            if not self.s.startswith('"', i):
                raise _JSONFault(i, "expected a key in double quotes")
            key, j = self.string(i)
            if key in out:
                raise _JSONFault(i, f"duplicate key {key!r}")
            j = self.ws(j)
            if not self.s.startswith(":", j):
                raise _JSONFault(j, "expected ':' after the key")
            node, j = self.value(self.ws(j + 1))
            out[key] = (i, node)
            j = self.ws(j)
            c = self.s[j:j + 1]
            if c == "}":
                return _Node(out, start), j + 1
            if c != ",":
                raise _JSONFault(j, "expected ',' or '}'")
            i = self.ws(j + 1)

    def arr(self, start):
        out = []
        i = self.ws(start + 1)
        if self.s.startswith("]", i):
            return _Node(out, start), i + 1
        while True:
            node, i = self.value(i)
            out.append(node)
            i = self.ws(i)
            c = self.s[i:i + 1]
            if c == "]":
                return _Node(out, start), i + 1
            if c != ",":
                raise _JSONFault(i, "expected ',' or ']'")
            i = self.ws(i + 1)

    def string(self, start):
        s, i, parts = self.s, start + 1, []
        while True:
            j = _STRCHUNK.match(s, i).end()
            parts.append(s[i:j])
            c = s[j:j + 1]
            if c == '"':
                return "".join(parts), j + 1
            if c != "\\":
                raise _JSONFault(j, "unterminated string" if not c else
                                 "control character in a string")
            e = s[j + 1:j + 2]
            if e in _ESCAPES:
                parts.append(_ESCAPES[e])
                i = j + 2
            elif e == "u" and _HEX4.fullmatch(s, j + 2, j + 6):
                cp = int(s[j + 2:j + 6], 16)
                i = j + 6
                if 0xD800 <= cp < 0xDC00 and s.startswith("\\u", i) and _HEX4.fullmatch(s, i + 2, i + 6):
                    lo = int(s[i + 2:i + 6], 16)
                    if 0xDC00 <= lo < 0xE000:
                        cp = 0x10000 + ((cp - 0xD800) << 10) + (lo - 0xDC00)
                        i += 6
                parts.append(chr(cp))
            else:
                raise _JSONFault(j, "invalid escape in a string")


def _line_col(text, pos):
    return text.count("\n", 0, pos) + 1, pos - text.rfind("\n", 0, pos)


# --------------------------------------------------------------------------- prior

_NOISE_KEYS = tuple(Noise.__dataclass_fields__)
_TOP_KEYS = ("probe_length", "noise", "objects")
_NOISE_MAY_BE_ZERO = ("friction",)  # 0: the paper's frictionless residue
_TYPE = {dict: "an object", list: "an array", str: "a string", bool: "a boolean",
         type(None): "null", int: "a number", float: "a number"}


def _shape_params(kind):
    return tuple(p for p in kind.params if p in ("r", "a", "b", "c"))


def _is_number(v):
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _parse_prior(text, path):
    def fail(pos, message):
        raise InputError(path, *_line_col(text, pos), message)

    def what(node):
        return _TYPE.get(type(node.value), type(node.value).__name__)

    def pair(node, name, positive=False):
        """A [low, high] range of finite numbers -> (low, high) floats."""
        v = node.value
        if not isinstance(v, list) or len(v) != 2:
            n = f"{len(v)} element{'s' * (len(v) != 1)}" if isinstance(v, list) else what(node)
            fail(node.pos, f"{name} must be a list [low, high] of 2 numbers, got {n}")
        lo_hi = []
        for e in v:
            if not _is_number(e.value):
                fail(e.pos, f"{name}: expected a number, got {what(e)}")
            x = float(e.value)
            if not math.isfinite(x):
                fail(e.pos, f"{name}: {e.value!r} is not a finite number")
            lo_hi.append(x)
        lo, hi = lo_hi
        if lo > hi:
            fail(node.pos, f"{name}: low {lo!r} is greater than high {hi!r}")
        if positive and not hi > 0:
            fail(v[1].pos, f"{name}: high must be > 0, got {hi!r}")
        return lo, hi

    try:
        root = _Parser(text).parse()
    except _JSONFault as e:
        fail(e.pos, e.message)
    except RecursionError:
        fail(0, "JSON nested too deeply")
    if not isinstance(root.value, dict):
        fail(root.pos, f"the prior must be a JSON object, got {what(root)}")
    top = root.value
    for key, (kpos, _) in top.items():
        if key not in _TOP_KEYS:
            fail(kpos, f"unknown key {key!r}; the prior holds {', '.join(_TOP_KEYS)}")
    for key in ("probe_length", "objects"):
        if key not in top:
            fail(root.pos, f"missing key {key!r}")

    probe_length = pair(top["probe_length"][1], "probe_length", positive=True)

    noise = Noise()
    if "noise" in top:
        node = top["noise"][1]
        if not isinstance(node.value, dict):
            fail(node.pos, f"noise must be an object, got {what(node)}")
        vals = {}
        for key, (kpos, v) in node.value.items():
            if key not in _NOISE_KEYS:
                fail(kpos, f"unknown noise key {key!r}; known: {', '.join(_NOISE_KEYS)}")
            if not _is_number(v.value):
                fail(v.pos, f"noise {key!r}: expected a number, got {what(v)}")
            x = float(v.value)
            if key in _NOISE_MAY_BE_ZERO:
                if not (math.isfinite(x) and x >= 0):
                    fail(v.pos, f"noise {key!r}: must be a finite number >= 0, got {v.value!r}")
            elif not (math.isfinite(x) and x > 0):
                fail(v.pos, f"noise {key!r}: must be a positive finite number, got {v.value!r}")
            vals[key] = x
        noise = Noise(**vals)

    onode = top["objects"][1]
    if not isinstance(onode.value, list):
        fail(onode.pos, f"objects must be a list, got {what(onode)}")
    if not onode.value:
        fail(onode.pos, "objects is empty; list at least one object")
    objects, seen = [], {}
    for k, node in enumerate(onode.value, 1):
        if not isinstance(node.value, dict):
            fail(node.pos, f"object {k} must be a JSON object, got {what(node)}")
        entry = node.value
        if "name" not in entry:
            fail(node.pos, f"object {k} has no \"name\"")
        nn = entry["name"][1]
        name = nn.value
        if not isinstance(name, str):
            fail(nn.pos, f"object {k}: name must be a string, got {what(nn)}")
        if not name.strip():
            fail(nn.pos, f"object {k}: empty name")
        if name != name.strip():
            fail(nn.pos, f"object {k}: name {name!r} begins or ends with whitespace")
        if name == NO_CONTACT:
            fail(nn.pos, f"object {k}: the name {NO_CONTACT!r} is reserved")
        if name in seen:
            fail(nn.pos, f"duplicate name {name!r} (also object {seen[name][0]}, line "
                         f"{_line_col(text, seen[name][1])[0]})")
        seen[name] = (k, nn.pos)
        label = f"object {name!r}"
        if "kind" not in entry:
            fail(node.pos, f"{label} has no \"kind\"; known kinds: {', '.join(KINDS)}")
        kn = entry["kind"][1]
        if not isinstance(kn.value, str):
            fail(kn.pos, f"{label}: kind must be a string, got {what(kn)}")
        if kn.value not in KINDS:
            fail(kn.pos, f"{label}: unknown kind {kn.value!r}; known kinds: {', '.join(KINDS)}")
        kind = KINDS[kn.value]
        shape = _shape_params(kind)
        given = {}
        for key, (kpos, v) in entry.items():
            if key in ("name", "kind"):
                continue
            if key not in kind.params:
                if key in PARAMS or key == "r":
                    fail(kpos, f"{label}: parameter {key!r} does not matter for a {kind.name}; "
                               f"its parameters are {', '.join(kind.params)}")
                fail(kpos, f"{label}: unknown key {key!r}; allowed: name, kind, "
                           f"{', '.join(kind.params)}")
            given[key] = pair(v, f"{label}: {key}", positive=key in shape)
        for p in shape:
            if p not in given:
                fail(node.pos, f"{label} ({kind.name}) lacks the shape parameter {p!r}: it has "
                               f"no sensible default")
        ranges = {p: given[p] for p in kind.params if p in given}
        objects.append(ObjectPrior(name=name, kind=kind.name, ranges=ranges))
    return Prior(probe_length=probe_length, objects=tuple(objects), noise=noise)


def read_prior(path):
    """Read and check a prior JSON file (see INTERFACES.md). Returns a
    :class:`golden.model.prior.Prior` whose ranges are (low, high) float tuples in the kind's
    parameter order; pose parameters that are not listed are held at 0.

    Raises :class:`InputError` at the line and column of the offending value or key."""
    text = _read_text(path, lambda before: len(before.decode("utf-8", "replace")) + 1)
    try:
        json.loads(text)  # syntax errors with the json module's own words and positions
    except json.JSONDecodeError as e:
        raise InputError(path, e.lineno, e.colno, f"invalid JSON: {e.msg}") from None
    except RecursionError:
        raise InputError(path, 1, 1, "JSON nested too deeply") from None
    return _parse_prior(text, path)


def write_prior(path, prior):
    """Write ``prior.to_json()`` (indent 2) atomically after checking that it reads back
    (ValueError otherwise). Returns the path."""
    text = json.dumps(prior.to_json(), indent=2, allow_nan=False) + "\n"
    try:
        _parse_prior(text, path)
    except InputError as e:
        raise ValueError(f"not a valid prior: {e.message}") from None
    return _atomic_write(path, text)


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
    return _atomic_write(path, _dumps(_plain(result, "")) + "\n")
