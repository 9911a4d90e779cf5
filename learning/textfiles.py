"""Reading the text and JSON files a user hands to wmra, with errors that name the file and where in it; writing
files so that they appear complete or not at all (`replaced_on_success`, `write_atomic`).

Python's own message for a byte that is not UTF-8 ("'utf-8' codec can't decode byte 0xff in position 28") names
neither the file nor the line, and json's names no file; every reader of a user's text file (demonstrations, object
poses, an exported library's manifest, a segmentation result) goes through here instead. OSError (a missing or
unreadable file) passes through, so that each caller can say what the missing file was for.
"""

from __future__ import annotations

import json
import os
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator


def read_text(path: str | os.PathLike, newline: str | None = None, error: type[Exception] = ValueError) -> str:
    """The file's UTF-8 text. newline as `open` takes it: None turns \\r\\n and \\r into \\n, "" keeps them (csv).

    A byte that is not UTF-8 raises `error` naming the file, the line, the byte and its offset in the file."""
    data = Path(path).read_bytes()
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as e:
        line = data.count(b"\n", 0, e.start) + 1
        raise error(f"{path}: line {line}: not UTF-8 text (byte {data[e.start]:#04x} at offset {e.start}: "
                    f"{e.reason})") from None
    if newline is None:
        text = text.replace("\r\n", "\n").replace("\r", "\n")
    return text


def read_json(path: str | os.PathLike, error: type[Exception] = ValueError) -> Any:
    """The file's JSON value; text that is not UTF-8 or not JSON raises `error` naming the file, line and column."""
    text = read_text(path, error=error)
    try:
        return json.loads(text)
    except json.JSONDecodeError as e:
        raise error(f"{path}: line {e.lineno}, column {e.colno}: not valid JSON: {e.msg}") from None


@contextmanager
def replaced_on_success(path: str | os.PathLike) -> Iterator[Path]:
    """A temporary path beside `path` to write; when the block ends without an error it is synced and renamed
    onto `path` (with the permissions a new file gets), otherwise removed: a crash or an error leaves the old file,
    or none, and no temporary file."""
    path = Path(path)
    fd, name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=str(path.parent))
    os.close(fd)
    tmp = Path(name)
    try:
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)   # mkstemp creates 0600
        yield tmp
        with open(tmp, "rb") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def write_atomic(path: str | os.PathLike, data: str | bytes) -> None:
    """Write `data` (text as UTF-8) to `path` through `replaced_on_success`."""
    with replaced_on_success(path) as tmp:
        if isinstance(data, bytes):
            tmp.write_bytes(data)
        else:
            tmp.write_text(data, encoding="utf-8")
