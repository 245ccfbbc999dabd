"""Files of the public contract (``docs/interfaces.md``): the demonstration CSV
(``demo``), the prior JSON (``prior``), the scene JSON of ``quadpf synth`` (``scene``)
and the result JSON (``result``).

Readers check everything and raise :class:`InputError`, which names the file, the line
and the column of the fault (1-based; in a CSV the column is the field's index); the
JSON files share one located reader (``located``: a JSON Schema through jsonschema, the
checks beyond it, positions through json-source-map). Writers check their input, then
write atomically (``files.atomic_write``), so a failed write leaves nothing behind.
"""
from golden.model.demonstration import QUAT_TOL

from .demo import DEMO_COLUMNS, read_demo, write_demo
from .files import InputError, InputWarning, atomic_write
from .prior import PRIOR_SCHEMA, prior_schema, read_prior, write_prior
from .result import result_document, write_result
from .scene import SCENE_SCHEMA, read_scene, scene_schema, synthesize_scene

__all__ = ["InputError", "InputWarning", "DEMO_COLUMNS", "QUAT_TOL", "PRIOR_SCHEMA", "atomic_write",
           "read_demo", "write_demo", "prior_schema", "read_prior", "write_prior", "result_document", "write_result",
           "SCENE_SCHEMA", "scene_schema", "read_scene", "synthesize_scene"]
