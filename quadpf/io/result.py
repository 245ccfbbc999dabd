"""The result file (JSON, ``docs/interfaces.md``, "Result file"): a run's
``RunResult`` as the file's document (``result_document``), written atomically, every
float so it reads back exactly, readable and deterministic."""
import json
import math

import numpy as np

from golden.model.estimate import RunResult

from .files import atomic_write

__all__ = ["result_document", "write_result"]


def result_document(r: RunResult):
    """The result file's content of a run: every field of ``docs/interfaces.md``'s list,
    in its order."""
    doc = {"names": list(r.names), "t": [float(x) for x in r.t], "prob": [[float(x) for x in row] for row in r.prob],
           "map": r.map, "objects": [o.to_json() for o in r.objects], "probe_length": r.probe_length.to_json(),
           "backend": r.backend, "particles": r.particles, "seed": r.seed, "stats": dict(r.stats)}
    if r.sensor_noise is not None:
        doc["sensor_noise"] = dict(r.sensor_noise)
    if r.refinement is not None:
        doc["refinement"] = r.refinement
    return doc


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
    """Write a ``RunResult`` (or a result document, a dict) as the result JSON,
    atomically. Floats are written so they read back exactly; NaN or infinity anywhere is
    a ValueError and nothing is written. Returns the path."""
    if isinstance(result, RunResult):
        result = result_document(result)
    if not isinstance(result, dict):
        raise TypeError("the result must be a RunResult or a dict")
    return atomic_write(path, _dumps(_plain(result, "")) + "\n")
