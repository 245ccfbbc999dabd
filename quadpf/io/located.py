"""The located-JSON reader the prior and scene files share: a JSON text decoded with
its repeated keys and non-finite numbers kept in place, checked against a JSON Schema
(``jsonschema``) and by checks beyond it, every fault reported at its line and column
(``json-source-map``), the first in file order, a value's own fault before its
contents'."""
import functools
import json
import math
from importlib import resources

from json_source_map import calculate as calculate_source_map
from json_source_map.errors import BaseError as SourceMapError
from jsonschema import Draft202012Validator

from golden.model.prior import NO_CONTACT

from .files import InputError

__all__ = ["schema", "validator", "decode", "Positions", "what", "valid_name", "object_label", "document_order",
           "parse", "expected_types", "unknown_key", "common_fault"]


def schema(name):
    """The JSON Schema ``quadpf/<name>`` shipped in the package, a fresh dict."""
    return json.loads(resources.files("quadpf").joinpath(name).read_text(encoding="utf-8"))


@functools.lru_cache(maxsize=None)
def validator(name):
    """A draft 2020-12 validator of the schema ``quadpf/<name>``."""
    return Draft202012Validator(schema(name))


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


def decode(text, path):
    """The JSON value of ``text``; syntax errors as the json module words and locates them."""
    try:
        return json.loads(text, object_pairs_hook=_object, parse_float=_float,
                          parse_int=_integer, parse_constant=_constant)
    except json.JSONDecodeError as e:
        raise InputError(path, e.lineno, e.colno, f"invalid JSON: {e.msg}") from None
    except RecursionError:
        raise InputError(path, 1, 1, "JSON nested too deeply") from None


class Positions:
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


def what(v):
    """A JSON value's type, as the messages name it."""
    if isinstance(v, bool):
        return "a boolean"
    if isinstance(v, (int, float)):
        return "a number"
    return ("a string" if isinstance(v, str) else "an object" if isinstance(v, dict) else
            "an array" if isinstance(v, list) else "null" if v is None else type(v).__name__)


def valid_name(name):
    return isinstance(name, str) and bool(name) and name == name.strip() and name != NO_CONTACT


def object_label(obj, i):
    """``object 'name'`` once the object has a valid name, else ``object k`` (1-based)."""
    name = obj.get("name") if isinstance(obj, dict) else None
    return f"object {name!r}" if valid_name(name) else f"object {i + 1}"


_FIRST = {"type": 0, "required": 1}  # of two faults of one value, the one reported (rank)


def document_order(doc, where):
    """A sort key that puts a value before its contents and the contents in file order."""
    order, v = [], doc
    for p in where:
        order.append(list(v).index(p) if isinstance(v, dict) else p)
        v = v[p]
    return tuple(order)


def check_decoded(doc, at, label):
    """The faults json.loads lets through: repeated keys and non-finite numbers, the
    first in file order; ``label(doc, where)`` names a value."""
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


TYPE_WORDS = {"object": "an object", "array": "a list", "number": "a number", "string": "a string",
              "integer": "an integer", "boolean": "a boolean", "null": "null"}


def expected_types(err):
    """A "type" error's expected types in words: ``a number or a string``."""
    kinds = err.validator_value if isinstance(err.validator_value, list) else [err.validator_value]
    return " or ".join(TYPE_WORDS[k] for k in kinds)


def unknown_key(err):
    """An "additionalProperties" error's first key the schema does not list."""
    return next(k for k in err.instance if k not in err.schema.get("properties", {}))


def common_fault(err, doc, where, name):
    """The words of the schema faults both files word alike, or None: a missing key and
    an object's name (empty, padded, reserved)."""
    kw, v = err.validator, err.instance
    if kw == "required":
        key = next(k for k in err.validator_value if k not in v)
        return where, False, f"missing key {key!r}" if not where else f"{name} lacks the key {key!r}"
    if where[:1] == ("objects",) and where[2:] == ("name",) and kw in ("pattern", "not"):
        label = f"object {where[1] + 1}"
        if kw == "not":
            return where, False, f"{label}: the name {NO_CONTACT!r} is reserved"
        return where, False, (f"{label}: empty name" if not v.strip() else
                              f"{label}: name {v!r} begins or ends with whitespace")
    return None


def parse(text, path, validator, fault_of, label, beyond=None):
    """(document, positions) of a JSON text, checked: its syntax, repeated keys and
    non-finite numbers, then ``validator``'s schema faults worded by ``fault_of(err,
    doc)`` (a (path, at the key?, message)) and the faults ``beyond(doc, at)`` yields
    ((sort key, path, at the key?, message)), the first in file order raised as an
    :class:`InputError`; ``label(doc, where)`` names a value in the messages."""
    doc = decode(text, path)
    at = Positions(text, path)
    check_decoded(doc, at, label)
    faults = [((document_order(doc, e.absolute_path), _FIRST.get(e.validator, 2)), *fault_of(e, doc))
              for e in validator.iter_errors(doc)]
    if beyond is not None:
        faults += beyond(doc, at)
    if faults:  # the first in file order, a value's own fault before its contents'
        _, where, key, message = min(faults, key=lambda f: f[0])
        at.fail(where, message, key=key)
    return doc, at
