"""The DMP file: one JSON object per primitive.

    {"format": "wmra.dmp", "format_version": 1, "kind": "DMP" | "CartesianDMP", ...fields of the primitive}

JSON writes every float as its shortest round-trip decimal (Python's repr), so a loaded primitive has
bit-identical weights, start, goal, duration and time grid, and its rollouts equal the saved one's exactly.
The basis functions are not stored: they follow from n_basis and the phase constants, and any change to those
constants must bump FORMAT_VERSION. A file of another format, version or kind is refused with a ValueError
naming the file and what was found.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

FORMAT = "wmra.dmp"
FORMAT_VERSION = 1


def encode(kind: str, fields: dict) -> bytes:
    """The file's bytes (UTF-8 JSON) for a primitive of `kind` with `fields`."""
    document = {"format": FORMAT, "format_version": FORMAT_VERSION, "kind": kind, **fields}
    return json.dumps(document, allow_nan=False).encode("utf-8")


def decode(data: bytes, kind: str, where: str) -> dict:
    """The fields of a primitive of `kind` from a file's bytes, after checking format, version and kind; errors
    name `where` (the file, or the library record the bytes came from)."""
    try:
        document = json.loads(data.decode("utf-8"))
    except UnicodeDecodeError as e:
        raise ValueError(f"{where}: not UTF-8 text ({e.reason} at byte {e.start})") from None
    except json.JSONDecodeError as e:
        raise ValueError(f"{where}: not JSON (line {e.lineno} column {e.colno}: {e.msg})") from None
    if not isinstance(document, dict) or document.get("format") != FORMAT:
        found = document.get("format") if isinstance(document, dict) else None
        raise ValueError(f"{where}: not a {FORMAT} file (format {found!r})")
    if document.get("format_version") != FORMAT_VERSION:
        raise ValueError(
            f"{where}: format_version {document.get('format_version')!r}, this wmra reads {FORMAT_VERSION}"
        )
    if document.get("kind") != kind:
        raise ValueError(f"{where}: holds a {document.get('kind')!r}, expected a {kind!r}")
    return document


def write(path, kind: str, fields: dict) -> None:
    """Write atomically (temporary file in the same folder, then rename): a crash leaves the old file."""
    path = Path(path)
    data = encode(kind, fields)
    fd, temporary = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(temporary, path)
    except BaseException:
        if os.path.exists(temporary):
            os.unlink(temporary)
        raise


def read(path, kind: str) -> dict:
    """The fields of a primitive of `kind` from `path`, after checking format, version and kind."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as e:
        raise ValueError(f"{path}: cannot read: {e.strerror or e}") from None
    return decode(data, kind, str(path))


def field(record: dict, name: str, where: str):
    """record[name], or a ValueError naming the file and the missing field."""
    if not isinstance(record, dict) or name not in record:
        raise ValueError(f"{where}: missing field {name!r}")
    return record[name]
