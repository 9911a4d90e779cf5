"""Checks of the arguments that cross the DMP API. Every failure is a ValueError that names the argument and
says what is wrong with it (and where: row, column, index)."""

from __future__ import annotations

import math
from numbers import Integral, Real

import numpy as np


def count(value, name: str, minimum: int) -> int:
    """An integer >= minimum (bool is not accepted)."""
    if isinstance(value, bool) or not isinstance(value, Integral):
        raise ValueError(f"{name}: expected an integer, got {value!r}")
    if value < minimum:
        raise ValueError(f"{name}: must be at least {minimum}, got {value}")
    return int(value)


def positive(value, name: str) -> float:
    """A finite number > 0."""
    if isinstance(value, bool) or not isinstance(value, Real):
        raise ValueError(f"{name}: expected a number, got {value!r}")
    value = float(value)
    if not math.isfinite(value) or value <= 0.0:
        raise ValueError(f"{name}: must be a finite number > 0, got {value!r}")
    return value


def finite_array(value, name: str, shape: tuple) -> np.ndarray:
    """A float64 copy of value with the given shape (None in shape: any length), every element finite."""
    try:
        array = np.array(value, dtype=np.float64, copy=True)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected an array of numbers, got {type(value).__name__}") from None
    expected = "(" + ", ".join("N" if n is None else str(n) for n in shape) + ("," if len(shape) == 1 else "") + ")"
    if array.ndim != len(shape) or any(n is not None and n != m for n, m in zip(shape, array.shape)):
        raise ValueError(f"{name}: shape {array.shape}, expected {expected}")
    bad = np.argwhere(~np.isfinite(array))
    if bad.size:
        where = bad[0]
        kind = "NaN" if np.isnan(array[tuple(where)]) else "infinite"
        if array.ndim == 1:
            place = f"element {where[0]}"
        else:
            place = "row " + str(where[0]) + "".join(f" column {i}" for i in where[1:])
        raise ValueError(f"{name}: {place} is {kind} ({bad.shape[0]} non-finite value(s))")
    return np.ascontiguousarray(array)


def time_grid(value, name: str, minimum_samples: int) -> np.ndarray:
    """Sample times (N,), finite, strictly increasing, N >= minimum_samples."""
    t = finite_array(value, name, (None,))
    if t.shape[0] < minimum_samples:
        raise ValueError(f"{name}: {t.shape[0]} samples, need at least {minimum_samples} (one per basis function)")
    steps = np.diff(t)
    bad = np.flatnonzero(steps <= 0.0)
    if bad.size:
        k = int(bad[0]) + 1
        raise ValueError(f"{name}: not strictly increasing at index {k} ({name}[{k}] = {t[k]!r} <= {t[k - 1]!r})")
    return t


def unit_quaternions(rows: np.ndarray, name: str, first_column: int, tolerance: float) -> np.ndarray:
    """Rows (N, 4) of scalar-last quaternions, each of norm 1 within tolerance; returns them normalised."""
    norms = np.linalg.norm(rows, axis=-1)
    bad = np.flatnonzero(np.abs(np.atleast_1d(norms) - 1.0) > tolerance)
    if bad.size:
        k = int(bad[0])
        columns = f"columns {first_column}..{first_column + 3} (qx qy qz qw)"
        where = f"row {k} " if rows.ndim == 2 else ""
        raise ValueError(
            f"{name}: {where}{columns} is not a unit quaternion (norm {np.atleast_1d(norms)[k]:.6g}, "
            f"expected 1 within {tolerance:g})"
        )
    return rows / norms[..., None]
