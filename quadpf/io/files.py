"""What every file of the contract shares: the located error, reading text, and
writing atomically (a temporary file in the same directory, then ``os.replace``, so a
failed write leaves nothing behind)."""
import os
import uuid
from pathlib import Path

__all__ = ["InputError", "InputWarning", "read_text", "char_column", "atomic_write", "fmt_float"]


class InputError(ValueError):
    """A fault in an input file, located at ``path:line:column`` (1-based)."""

    def __init__(self, path, line, column, message):
        super().__init__(str(path), int(line), int(column), message)
        self.path, self.line, self.column, self.message = str(path), int(line), int(column), message

    def __str__(self):
        return f"{self.path}:{self.line}:{self.column}: {self.message}"


class InputWarning(UserWarning):
    """Something in an input file was ignored."""


def char_column(before):
    """The 1-based column of the character after ``before`` (the line's bytes)."""
    return len(before.decode("utf-8", "replace")) + 1


def read_text(path, column_of=char_column):
    """The file's text (UTF-8, an optional BOM dropped). Bytes that are not UTF-8 are an
    InputError at their line and at ``column_of(the line's bytes before them)`` (by
    default the character's column; a CSV's is the field's)."""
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


def fmt_float(x):
    """A float as the shortest text that reads back to the same float."""
    return repr(float(x))
