"""Input checks shared by the library and the CLI; each failure is one line naming the value and the fix."""

from __future__ import annotations

import math

import numpy as np

from armfleet.errors import NonFiniteError, ShapeError, UnitsError

#: joint values beyond this (rad) are taken for degrees
RADIAN_BOUND = 2 * math.pi + 1e-6


def check_array(x, *, name: str, tail: tuple[int, ...], dtype=np.float64) -> np.ndarray:
    """``x`` as an array whose trailing dimensions are ``tail``, and finite."""
    try:
        arr = np.asarray(x, dtype=dtype)
    except (TypeError, ValueError) as exc:
        raise ShapeError(f"{name} is not a numeric array ({exc})") from exc
    if arr.ndim < len(tail) or (tail and arr.shape[-len(tail):] != tail):
        want = "(..., " + ", ".join(map(str, tail)) + ")"
        raise ShapeError(f"{name} has shape {arr.shape}, expected {want}")
    if not np.all(np.isfinite(arr)):
        bad = np.argwhere(~np.isfinite(arr))[0].tolist()
        raise NonFiniteError(f"{name} holds NaN or inf (first at index {bad}): clean the input")
    return arr


def check_joints(q, *, name: str = "joints") -> np.ndarray:
    """Joint values (..., 7) in radians: finite, and within +-2 pi (else they are most likely degrees)."""
    arr = check_array(q, name=name, tail=(7,))
    if arr.size and np.max(np.abs(arr)) > RADIAN_BOUND:
        raise UnitsError(
            f"{name} has a value of {np.max(np.abs(arr)):.4g}, beyond +-2 pi: give joint values in radians "
            "(np.deg2rad converts degrees)"
        )
    return arr
