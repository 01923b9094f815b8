"""Input validation shared by every public boundary (messages quote the bad value)."""

from __future__ import annotations

import numpy as np

from gpatlas._params import NON_NEGATIVE, POSITIVE, Integer

__all__ = ["NumericalWarning", "as_points", "integer_at_least", "positive"]


def as_points(values, name: str, *, allow_empty: bool = True, min_points: int = 0) -> np.ndarray:
    """Return ``values`` as a finite float (n, 3) array or raise ``ValueError`` naming ``name``.

    A single (3,) point is accepted and returned as (1, 3).
    """
    arr = np.asarray(values, dtype=float)
    if arr.size == 0 and allow_empty and min_points == 0:
        return np.zeros((0, 3))
    if arr.ndim == 1 and arr.shape[0] == 3:
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"{name} must have shape (n, 3), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        bad = int(np.sum(~np.all(np.isfinite(arr), axis=1)))
        raise ValueError(f"{name} contains {bad} point(s) with NaN or inf coordinates")
    if arr.shape[0] < max(min_points, 0 if allow_empty else 1):
        raise ValueError(f"{name} needs at least {max(min_points, 1)} points, got {arr.shape[0]}")
    return arr


def positive(value, name: str, *, allow_zero: bool = False) -> float:
    """Return ``value`` as a float, raising ``ValueError`` unless it is finite and > 0
    (>= 0 with ``allow_zero``)."""
    return (NON_NEGATIVE if allow_zero else POSITIVE).check(value, name)


def integer_at_least(value, name: str, low: int) -> int:
    """Return ``value`` as an int, raising ``ValueError`` unless it is a whole number >= ``low``
    (bools, strings, NaN and inf are refused)."""
    return Integer(low=low).check(value, name)


class NumericalWarning(UserWarning):
    """A numerical fallback was taken (jitter added, points merged, a cap applied)."""
