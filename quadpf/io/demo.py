"""The demonstration file (CSV, ``docs/interfaces.md``, "Demonstration file"): read with
every value checked and every fault located, and written so it reads back exactly."""
import csv
import io
import re
import warnings

import numpy as np

from golden.model.demonstration import QUAT_TOL, Demonstration

from .files import InputError, InputWarning, atomic_write, fmt_float, read_text

__all__ = ["DEMO_COLUMNS", "LABEL", "read_demo", "write_demo"]

DEMO_COLUMNS = ("t", "px", "py", "pz", "qw", "qx", "qy", "qz", "fx", "fy", "fz", "mx", "my", "mz")
LABEL = "label"
_UNIT_EPS = 4 * np.finfo(float).eps  # norms this close to 1 count as unit and are kept as is


_NUMBER = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?")
_NONFINITE = re.compile(r"[+-]?(?:nan|inf|infinity)", re.IGNORECASE)


def read_demo(path):
    """Read and check a demonstration CSV. Returns a ``Demonstration`` (its ``source``
    the path).

    Raises :class:`InputError` naming the file, the line and the column (the field's
    1-based index) of the first fault; warns with :class:`InputWarning` about ignored
    columns, after the whole file has been checked."""
    text = read_text(path, lambda before: before.count(b",") + 1)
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
            if "\n" in fields[lab] or "\r" in fields[lab]:
                raise InputError(path, line, lab + 1, f"column {LABEL!r}: {fields[lab]!r} holds a line break")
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
                         f"column 't': time {fmt_float(t[r])} is not after the previous time "
                         f"{fmt_float(t[r - 1])} (line {data[r - 1][0]}); time must be strictly "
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
    return Demonstration(t, values[:, 1:4], q, values[:, 8:14],
                         labels=tuple(labels) if labels is not None else None, source=str(path))


def write_demo(path, demo):
    """Write a ``Demonstration`` as CSV: the header ``t,px,...,mz`` (``label`` last when it
    has labels), numbers written so they read back exactly. Returns the path."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(DEMO_COLUMNS + ((LABEL,) if demo.labels is not None else ()))
    values = np.column_stack([demo.t, demo.p, demo.q, demo.wrench]).tolist()
    for k, row in enumerate(values):
        fields = [repr(x) for x in row]
        if demo.labels is not None:
            fields.append(demo.labels[k])
        w.writerow(fields)
    return atomic_write(path, buf.getvalue())
