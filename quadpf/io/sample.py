"""One sample at a time (``docs/interfaces.md``, "Live stream"): a line of the
demonstration's CSV (a header optional) or a JSON object with its columns, checked as
``read_demo`` checks a row, each fault located by line and column."""
import json
import math
from typing import NamedTuple

from golden.model.demonstration import QUAT_TOL

from .demo import _NONFINITE, _NUMBER, DEMO_COLUMNS, LABEL

__all__ = ["Sample", "SampleError", "SampleReader", "sample_from"]


class Sample(NamedTuple):
    """One row of a demonstration: time (s), the tool pose (p in m, q unit), the wrench
    (N, Nm) on the probe in the tool frame about its origin."""
    t: float
    px: float
    py: float
    pz: float
    qw: float
    qx: float
    qy: float
    qz: float
    fx: float
    fy: float
    fz: float
    mx: float
    my: float
    mz: float

    @property
    def p(self):
        return (self.px, self.py, self.pz)

    @property
    def q(self):
        return (self.qw, self.qx, self.qy, self.qz)

    @property
    def wrench(self):
        return (self.fx, self.fy, self.fz, self.mx, self.my, self.mz)


class SampleError(ValueError):
    """A sample that cannot be filtered: ``line`` and ``column`` (1-based; the field's
    index in a CSV line, 0 where no column is to blame) and what is wrong."""

    def __init__(self, line, column, what):
        super().__init__(f"line {line}, column {column}: {what}")
        self.line, self.column, self.what = line, column, what


def _number(s, name, line, column):
    if isinstance(s, bool) or not isinstance(s, (int, float, str)):
        raise SampleError(line, column, f"column {name!r}: expected a number, got {type(s).__name__}")
    if isinstance(s, str):
        s = s.strip()
        if not _NUMBER.fullmatch(s):
            what = ("empty field; expected a number" if not s else
                    f"{s!r} is not allowed; numbers must be finite" if _NONFINITE.fullmatch(s) else
                    f"not a number: {s!r}")
            raise SampleError(line, column, f"column {name!r}: {what}")
    x = float(s)
    if not math.isfinite(x):
        raise SampleError(line, column, f"column {name!r}: {s!r} is not finite")
    return x


def sample_from(values, line=0, where=None, after=None):
    """A checked ``Sample`` from a mapping of the columns (extra keys ignored), a
    sequence in the columns' order, or a ``Sample``; ``where[name]`` the column a value
    came from (for the message), ``after`` the previous sample's time. The quaternion
    is normalised (its norm must be 1 within ``QUAT_TOL``), as ``read_demo`` does."""
    if hasattr(values, "_asdict"):
        values = values._asdict()
    if isinstance(values, dict):
        missing = [c for c in DEMO_COLUMNS if c not in values]
        if missing:
            raise SampleError(line, 0, f"missing column{'s' * (len(missing) > 1)} {', '.join(map(repr, missing))}")
        raw = [values[c] for c in DEMO_COLUMNS]
    else:
        raw = list(values)
        if len(raw) != len(DEMO_COLUMNS):
            raise SampleError(line, 0, f"{len(raw)} values; expected {len(DEMO_COLUMNS)} ({','.join(DEMO_COLUMNS)})")
    where = where or {c: i + 1 for i, c in enumerate(DEMO_COLUMNS)}
    x = [_number(v, c, line, where.get(c, 0)) for v, c in zip(raw, DEMO_COLUMNS)]
    if after is not None and not x[0] > after:
        raise SampleError(line, where.get("t", 0), f"column 't': time {x[0]!r} is not after the previous "
                                                   f"sample's {after!r}; time must be strictly increasing")
    norm = math.sqrt(sum(v * v for v in x[4:8]))
    if abs(norm - 1.0) > QUAT_TOL:
        raise SampleError(line, where.get("qw", 0), f"columns 'qw','qx','qy','qz': the quaternion has norm "
                                                    f"{norm:.6g}; it must be 1 within {QUAT_TOL:g}")
    if abs(norm - 1.0) > 4 * 2.220446049250313e-16:  # as read_demo: unit ones kept bit-exact
        x[4:8] = [v / norm for v in x[4:8]]
    return Sample(*x)


class SampleReader:
    """Lines in, samples out: ``read(text)`` returns the line's ``Sample``, or None for a
    blank line or the CSV header (which may come first and then sets the columns'
    order; without one the columns are in ``DEMO_COLUMNS``' order, a label last
    optional). JSON lines hold an object with the columns. Raises ``SampleError`` for a
    bad line, which leaves the reader as it was: the caller reports it and goes on."""

    def __init__(self):
        self.line = 0
        self.where = None  # column -> 1-based field index, from the header
        self.width = None
        self.last_t = None

    def read(self, text):
        self.line += 1
        lead = len(text) - len(text.lstrip())
        text = text.strip()
        if not text:
            return None
        if text.startswith("{"):
            try:
                doc = json.loads(text)
            except json.JSONDecodeError as e:
                raise SampleError(self.line, lead + e.colno, f"not JSON: {e.msg}") from None
            if not isinstance(doc, dict):
                raise SampleError(self.line, 0, "a JSON line must hold an object of the columns")
            s = sample_from(doc, self.line, {c: 0 for c in DEMO_COLUMNS}, self.last_t)
        else:
            fields = [f.strip() for f in text.split(",")]
            if not all(_NUMBER.fullmatch(f) or _NONFINITE.fullmatch(f) or not f for f in fields[:len(DEMO_COLUMNS)]):
                if self.line == 1 or (self.where is None and self.last_t is None):
                    return self._header(fields)
            where = self.where or {c: i + 1 for i, c in enumerate(DEMO_COLUMNS)}
            width = self.width or len(DEMO_COLUMNS)
            if len(fields) != width and not (self.width is None and len(fields) == width + 1):
                raise SampleError(self.line, min(len(fields), width) + 1,
                                  f"{len(fields)} fields; expected {width}")
            s = sample_from({c: fields[i - 1] for c, i in where.items()}, self.line, where, self.last_t)
        self.last_t = s.t
        return s

    def _header(self, fields):
        where = {}
        for i, name in enumerate(fields):
            if name in where:
                raise SampleError(self.line, i + 1, f"duplicate column {name!r}")
            where[name] = i + 1
        missing = [c for c in DEMO_COLUMNS if c not in where]
        if missing:
            raise SampleError(self.line, len(fields) + 1, f"a header without {', '.join(map(repr, missing))}; "
                                                          f"it must hold {','.join(DEMO_COLUMNS)} (and optionally "
                                                          f"{LABEL})")
        self.where = {c: where[c] for c in DEMO_COLUMNS}
        self.width = len(fields)
        return None
