"""The DMP file: one JSON object per primitive.

    {"format": "wmra.dmp", "format_version": 2, "kind": "DMP" | "CartesianDMP", ...fields of the primitive}

JSON writes every float as its shortest round-trip decimal (Python's repr), so a loaded primitive has
bit-identical weights, start, goal, duration and time grid, and its rollouts equal the saved one's exactly.
The basis functions are not stored: they follow from n_basis, the phase constants and the format version, and any
change to those constants must bump FORMAT_VERSION. Version 1 (weights fitted by LWR on narrower basis functions,
forcing.py) is still read, with its own basis, and a primitive loaded from it is saved as version 1 until it is
fitted again. Version 3 adds a CartesianDMP's "travel_profile" (primitive.py); a version-2 CartesianDMP has none
(Pastor's forcing term alone) and is saved as version 2 until it is fitted again. Version 4 adds a CartesianDMP's
"turn_profile" (the orientation's); a version-3 CartesianDMP has none and is saved as version 3 until it is fitted
again. A file of another format,
version or kind is refused with a ValueError naming the file and what was found.
"""

from __future__ import annotations

import json
from pathlib import Path

from learning.textfiles import write_atomic

FORMAT = "wmra.dmp"
FORMAT_VERSION = 4
#: The versions `decode` accepts.
READABLE_VERSIONS = (1, 2, 3, 4)


def encode(kind: str, fields: dict, version: int = FORMAT_VERSION) -> bytes:
    """The file's bytes (UTF-8 JSON) for a primitive of `kind` with `fields`, stated as format `version`."""
    document = {"format": FORMAT, "format_version": version, "kind": kind, **fields}
    return json.dumps(document, allow_nan=False).encode("utf-8")


def decode(data: bytes, kind: str, where: str) -> dict:
    """The fields of a primitive of `kind` from a file's bytes (with its "format_version", one of
    READABLE_VERSIONS), after checking format, version and kind; errors name `where` (the file, or the library
    record the bytes came from)."""
    try:
        document = json.loads(data.decode("utf-8"))
    except UnicodeDecodeError as e:
        raise ValueError(f"{where}: not UTF-8 text ({e.reason} at byte {e.start})") from None
    except json.JSONDecodeError as e:
        raise ValueError(f"{where}: not JSON (line {e.lineno} column {e.colno}: {e.msg})") from None
    if not isinstance(document, dict) or document.get("format") != FORMAT:
        found = document.get("format") if isinstance(document, dict) else None
        raise ValueError(f"{where}: not a {FORMAT} file (format {found!r})")
    version = document.get("format_version")
    if isinstance(version, bool) or version not in READABLE_VERSIONS:
        readable = ", ".join(str(v) for v in READABLE_VERSIONS)
        raise ValueError(f"{where}: format_version {version!r}, this wmra reads {readable}")
    if document.get("kind") != kind:
        raise ValueError(f"{where}: holds a {document.get('kind')!r}, expected a {kind!r}")
    return document


def write(path, kind: str, fields: dict, version: int = FORMAT_VERSION) -> None:
    """Write atomically (temporary file in the same folder, then rename): a crash leaves the old file."""
    path = Path(path)
    data = encode(kind, fields, version)
    write_atomic(path, data)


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
