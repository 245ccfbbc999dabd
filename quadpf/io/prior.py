"""The prior file (JSON): read, checked against its published JSON Schema
(``quadpf/schemas/prior.schema.json``) and beyond it, and written."""
import json

from golden.model.kinds import KINDS, PARAMS
from golden.model.prior import Noise, ObjectPrior, Prior

from .files import InputError, atomic_write, read_text
from .located import (
    common_fault,
    document_order,
    expected_types,
    object_label,
    parse,
    schema,
    unknown_key,
    valid_name,
    validator,
    what,
)

__all__ = ["PRIOR_SCHEMA", "prior_schema", "read_prior", "parse_prior", "write_prior"]

PRIOR_SCHEMA = "schemas/prior.schema.json"  # in the package: quadpf/schemas/prior.schema.json
_NOISE_KEYS = tuple(Noise.__dataclass_fields__)
_TOP_KEYS = ("probe_length", "noise", "objects")
_OBJECT_KEYS = ("name", "kind")
_SHAPE = ("r", "a", "b", "c")


def prior_schema():
    """The prior file's JSON Schema (draft 2020-12) as shipped in the package
    (``quadpf/schemas/prior.schema.json``), a fresh dict. Beyond it, :func:`read_prior`
    checks what a schema cannot say (see the schema's description)."""
    return schema(PRIOR_SCHEMA)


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
        label = object_label(doc["objects"][where[1]], where[1])
        return label if len(where) == 2 else f"{label}: {where[2]}"
    return where[0] if isinstance(where[0], str) else "the prior"


def _schema_fault(err, doc):
    """(path, at the key?, message) of a jsonschema error, in the reader's words."""
    where, kw, v = tuple(err.absolute_path), err.validator, err.instance
    name, parent = _label(doc, where), where[:-1]
    obj = where[:1] == ("objects",) and len(where) >= 2  # in an object of the list
    if kw == "type":
        if not where:
            return where, False, f"the prior must be a JSON object, got {what(v)}"
        if _is_range(where):
            return where, False, f"{name} must be a list [low, high] of 2 numbers, got {what(v)}"
        if _is_range(parent) or where[0] == "noise" and len(where) == 2:
            return where, False, f"{name}: expected a number, got {what(v)}"
        if obj and len(where) == 2:
            return where, False, f"object {where[1] + 1} must be a JSON object, got {what(v)}"
        if obj and where[2] == "name":
            return where, False, f"object {where[1] + 1}: name must be a string, got {what(v)}"
        if obj and where[2] == "kind":
            return where, False, f"{_label(doc, where[:2])}: kind must be a string, got {what(v)}"
        return where, False, f"{name} must be {expected_types(err)}, got {what(v)}"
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
    if kw == "required" and obj:
        key = next(k for k in err.validator_value if k not in v)
        if key == "name":
            return where, False, f'object {where[1] + 1} has no "name"'
        if key == "kind":
            return where, False, f'{name} has no "kind"; known kinds: {", ".join(KINDS)}'
    if kw == "additionalProperties":
        key = unknown_key(err)
        at = where + (key,)
        if not where:
            return at, True, f"unknown key {key!r}; the prior holds {', '.join(_TOP_KEYS)}"
        if where == ("noise",):
            return at, True, f"unknown noise key {key!r}; known: {', '.join(_NOISE_KEYS)}"
        if obj:
            kind = KINDS.get(v.get("kind")) if isinstance(v.get("kind"), str) else None
            params = kind.params if kind else PARAMS[:6] + _SHAPE
            return at, True, f"{name}: unknown key {key!r}; allowed: {', '.join(_OBJECT_KEYS + params)}"
    common = common_fault(err, doc, where, name)
    if common is not None:
        return common
    if kw == "enum" and obj and where[2:] == ("kind",):
        return where, False, (f"{_label(doc, where[:2])}: unknown kind {v!r}; known kinds: "
                              f"{', '.join(KINDS)}")
    return where, False, f"{name}: {err.message}"  # a rule of the schema without words here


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
        return (document_order(doc, where) + after, rank), where, key, message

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
        name, label = obj.get("name"), object_label(obj, i)
        if valid_name(name):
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


def parse_prior(text, path):
    """The :class:`Prior` of a prior file's text (``path`` names it in the errors)."""
    doc, _ = parse(text, path, validator(PRIOR_SCHEMA), _schema_fault, _label, _beyond_schema)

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
    """Read and check a prior JSON file (``docs/interfaces.md``; its JSON Schema is
    :func:`prior_schema`). Returns a :class:`golden.model.prior.Prior` whose ranges are
    (low, high) float tuples in the kind's parameter order; pose parameters that are not
    listed are held at 0.

    Raises :class:`InputError` at the line and column of the offending value or key: a
    JSON syntax error, a repeated key or a number that is not finite, then the first fault
    against the schema (a value before its contents, the contents in file order), then
    the checks beyond the schema (low > high, a parameter that does not matter for its
    kind, a duplicate name, a shape parameter left out)."""
    return parse_prior(read_text(path), path)


def write_prior(path, prior):
    """Write ``prior.to_json()`` (indent 2) atomically after checking that it reads back
    (ValueError otherwise). Returns the path."""
    text = json.dumps(prior.to_json(), indent=2, allow_nan=False) + "\n"
    try:
        parse_prior(text, path)
    except InputError as e:
        raise ValueError(f"not a valid prior: {e.message}") from None
    return atomic_write(path, text)
