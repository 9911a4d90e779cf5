"""Reading numeric tables from CSV files with a header row, with errors that name the file, line and column.

Used for demonstrations handed to `wmra segment` and for any other numeric CSV the project reads. A cell that is
missing, empty, not a number, NaN or infinite in a selected column is an error: the message names the file, the
1-based line number in the file (the header is line 1) and the column, so the user can fix the right cell.
"""

from __future__ import annotations

import csv
import io
import math
import os
from pathlib import Path

import numpy as np

from learning.textfiles import read_text

DEFAULT_EXCLUDE = ("t", "time", "label", "phase")


def _parse_cell(text: str, path: Path, line: int, column: str) -> float:
    cell = text.strip()
    if cell == "":
        raise ValueError(f"{path}: line {line}, column '{column}': empty cell")
    try:
        value = float(cell)
    except ValueError:
        raise ValueError(f"{path}: line {line}, column '{column}': not a number: {cell!r}") from None
    if math.isnan(value):
        raise ValueError(f"{path}: line {line}, column '{column}': NaN is not allowed")
    if math.isinf(value):
        raise ValueError(f"{path}: line {line}, column '{column}': infinite value is not allowed")
    return value


def read_numeric_csv(path: str | os.PathLike, columns: list[str] | tuple[str, ...] | None = None,
                     exclude: tuple[str, ...] | list[str] = DEFAULT_EXCLUDE,
                     keep: tuple[str, ...] | list[str] = (), keep_numeric: bool = False, text: str | None = None,
                     ) -> tuple[list[str], np.ndarray] | tuple[list[str], np.ndarray, dict[str, np.ndarray]]:
    """Read the numeric channels of a CSV file with a header row.

    columns: the channel columns to read, in this order (each must exist in the header); None selects every
        column whose name is not in `exclude` (compared case-insensitively, after stripping spaces).
    keep: further columns to return as well (e.g. ("label",) or ("t",)); when given, the function returns a third
        item, a dict name -> array: raw strings (dtype str), or float64 checked like channels when keep_numeric.
    Returns (names, data) with data of shape (rows, channels), float64; or (names, data, kept) when keep is given.
    Raises ValueError naming the file (and line and column where one is at fault) for: an empty file, text that is
    not UTF-8, an empty or duplicated header name, a requested column that is absent, a row with too few or too
    many cells, and an empty, non-numeric, NaN or infinite cell in a selected column. OSError passes through
    (missing file). `text`: the file's content already read (`path` then only names it in errors).
    """
    path = Path(path)
    # The whole text first (newlines kept, as csv wants them): a byte that is not UTF-8 is reported with its line.
    with io.StringIO(read_text(path, newline="") if text is None else text, newline="") as f:
        reader = csv.reader(f)
        try:
            header = next(reader)
        except StopIteration:
            raise ValueError(f"{path}: empty file (a header row is required)") from None
        except csv.Error as e:
            raise ValueError(f"{path}: line 1: {e}") from None
        header = [h.strip() for h in header]
        for j, name in enumerate(header):
            if name == "":
                raise ValueError(f"{path}: line 1: header column {j + 1} has no name")
        seen: set[str] = set()
        for name in header:
            if name in seen:
                raise ValueError(f"{path}: line 1: column '{name}' appears twice in the header")
            seen.add(name)
        index = {name: j for j, name in enumerate(header)}
        if columns is None:
            excluded = {e.strip().lower() for e in exclude}
            names = [h for h in header if h.lower() not in excluded]
            if not names:
                raise ValueError(f"{path}: no channel columns (every column is one of {', '.join(exclude)})")
        else:
            names = [c.strip() for c in columns]
            if not names:
                raise ValueError(f"{path}: no columns requested")
            for c in names:
                if c not in index:
                    raise ValueError(f"{path}: line 1: column '{c}' not in the header ({', '.join(header)})")
        for c in keep:
            if c not in index:
                raise ValueError(f"{path}: line 1: column '{c}' not in the header ({', '.join(header)})")
        picks = [index[c] for c in names]
        keep_picks = [index[c] for c in keep]
        rows: list[list[float]] = []
        kept_cells: list[list[str]] = [[] for _ in keep]
        row_lines: list[int] = []
        width = len(header)
        line = 1
        try:
            for cells in reader:
                line = reader.line_num
                if not cells or all(c.strip() == "" for c in cells):
                    continue  # blank lines (e.g. a trailing newline) are not data rows
                if len(cells) < width:
                    missing = header[len(cells)]
                    if index[missing] in picks or index[missing] in keep_picks:
                        raise ValueError(f"{path}: line {line}, column '{missing}': missing cell "
                                         f"(row has {len(cells)} of {width} cells)")
                    raise ValueError(f"{path}: line {line}: row has {len(cells)} cells, header has {width}")
                if len(cells) > width:
                    raise ValueError(f"{path}: line {line}: row has {len(cells)} cells, header has {width}")
                rows.append([_parse_cell(cells[j], path, line, header[j]) for j in picks])
                row_lines.append(line)
                for store, j in zip(kept_cells, keep_picks):
                    store.append(cells[j].strip())
        except csv.Error as e:
            raise ValueError(f"{path}: line {line + 1}: {e}") from None
    data = np.asarray(rows, dtype=np.float64).reshape(len(rows), len(names))
    if not keep:
        return names, data
    kept: dict[str, np.ndarray] = {}
    for name, store in zip(keep, kept_cells):
        if keep_numeric:
            values = [_parse_cell(cell, path, ln, name) for cell, ln in zip(store, row_lines)]
            kept[name] = np.asarray(values, dtype=np.float64)
        else:
            kept[name] = np.asarray(store, dtype=str)
    return names, data, kept
