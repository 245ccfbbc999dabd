"""The scene file of ``quadpf synth`` (JSON, ``docs/interfaces.md``, "Scene file"): read,
checked against ``quadpf/schemas/scene.schema.json`` and by the synthesiser's checks,
every fault located; and synthesised."""


from golden.model.kinds import KINDS
from golden.scenes.synth import SceneError, check_scene, synthesize

from .files import read_text
from .located import common_fault, expected_types, object_label, parse, schema, unknown_key, validator, what

__all__ = ["SCENE_SCHEMA", "scene_schema", "read_scene", "synthesize_scene"]

SCENE_SCHEMA = "schemas/scene.schema.json"  # in the package: quadpf/schemas/scene.schema.json
_BOUNDS = {"minimum": ">=", "exclusiveMinimum": ">", "maximum": "<=", "exclusiveMaximum": "<"}


def scene_schema():
    """The scene file's JSON Schema (draft 2020-12) as shipped in the package
    (``quadpf/schemas/scene.schema.json``), a fresh dict."""
    return schema(SCENE_SCHEMA)


def _dotted(where):
    return "".join(f"[{p}]" if isinstance(p, int) else f".{p}" for p in where).lstrip(".")


def _scene_label(doc, where):
    """What the messages call the value at ``where``: ``stroke 2: force.mean``,
    ``object 'drum': prior.px``, ``tool.tilt_deg``, ..."""
    if not where:
        return "the scene"
    head = where[0]
    if head in ("objects", "strokes") and len(where) > 1 and isinstance(where[1], int):
        label = (object_label(doc["objects"][where[1]], where[1]) if head == "objects"
                 else f"stroke {where[1] + 1}")
        return f"{label}: {_dotted(where[2:])}" if len(where) > 2 else label
    return _dotted(where)


def _scene_fault(err, doc):
    """(path, at the key?, message) of a jsonschema error on a scene, in the reader's words."""
    where, kw, v = tuple(err.absolute_path), err.validator, err.instance
    name = _scene_label(doc, where)
    if kw == "type":
        if not where:
            return where, False, f"the scene must be a JSON object, got {what(v)}"
        return where, False, f"{name} must be {expected_types(err)}, got {what(v)}"
    if kw in ("minItems", "maxItems"):
        if err.schema.get("minItems") == err.schema.get("maxItems"):
            n = err.schema["minItems"]
            return where, False, f"{name} must be a list of {n} numbers, got {len(v)} element{'s' * (len(v) != 1)}"
        return where, False, f"{name} is empty; list at least {err.validator_value}"
    if kw in _BOUNDS:
        return where, False, f"{name} must be {_BOUNDS[kw]} {err.validator_value!r}, got {v!r}"
    if kw == "additionalProperties":
        key = unknown_key(err)
        allowed = ", ".join(err.schema.get("properties", {}))
        return where + (key,), True, f"{name}: unknown key {key!r}; allowed: {allowed}"
    if kw == "enum":
        if where[-1:] == ("kind",):
            return where, False, f"{name}: unknown kind {v!r}; known kinds: {', '.join(KINDS)}"
        return where, False, f"{name}: {v!r} is not one of {', '.join(map(repr, err.validator_value))}"
    common = common_fault(err, doc, where, name)
    if common is not None:
        return common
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
    doc, at = parse(text, path, validator(SCENE_SCHEMA), _scene_fault, _scene_label)
    doc = _plain_json(doc)
    try:
        check_scene(doc)
    except SceneError as e:
        at.fail(e.where, e.message, key=e.key)
    return doc, at


def read_scene(path):
    """Read and check a scene JSON file (``docs/interfaces.md``, "Scene file"; its JSON Schema is
    :func:`scene_schema`). Returns the scene as plain dicts and lists, as written
    (:func:`golden.scenes.synth.synthesize` fills in the defaults).

    Raises :class:`InputError` at the line and column of the offending value or key: a
    JSON syntax error, a repeated key or a number that is not finite, then the first fault
    against the schema in file order, then the synthesiser's checks beyond the schema (an
    unknown object in a stroke, a true value outside its prior box, ...). What depends on
    the seed (clearances, a path leaving its object's extent) is checked by
    :func:`synthesize_scene`."""
    return _parse_scene(read_text(path), path)[0]


def synthesize_scene(path, seed=0):
    """The ``Demonstration`` of the scene file ``path`` for ``seed`` (its prior and truth
    with it, ``golden.scenes.synth.synthesize``): as
    :func:`read_scene`, and a fault found while synthesising (a probe too close to an
    object, a path leaving its object's extent, a tilt outside the tool's range) is an
    :class:`InputError` located at the part of the scene it concerns."""
    doc, at = _parse_scene(read_text(path), path)
    try:
        return synthesize(doc, seed)
    except SceneError as e:
        at.fail(e.where, e.message, key=e.key)
