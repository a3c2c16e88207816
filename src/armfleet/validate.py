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


def _matches(value, default) -> bool:
    if isinstance(default, bool):
        return isinstance(value, bool)
    if isinstance(default, int | float):
        return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value) and (
            isinstance(default, float) or float(value).is_integer())
    if isinstance(default, str):
        return isinstance(value, str)
    if isinstance(default, tuple):
        return isinstance(value, list | tuple) and all(
            isinstance(v, int | float) and not isinstance(v, bool) for v in value)
    return True


def config_from_dict(cls, data, *, source: str):
    """A frozen dataclass config ``cls`` from stored JSON ``data``: unknown keys, values of the wrong type and a
    non-object are one-line :class:`~armfleet.errors.FileFormatError` s naming ``source``; missing keys take the
    defaults; the dataclass's own checks then run."""
    import dataclasses

    from armfleet.errors import ConfigError, FileFormatError

    if not isinstance(data, dict):
        raise FileFormatError(f"{source} is a {type(data).__name__}, expected an object: regenerate it")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise FileFormatError(f"{source} has unknown keys {unknown}: it was written by another armfleet version")
    values = {}
    for name, value in data.items():
        f = fields[name]
        default = f.default if f.default is not dataclasses.MISSING else None
        if default is not None and not _matches(value, default):
            raise FileFormatError(f"{source}: {name} = {value!r} is not a valid {type(default).__name__}: "
                                  "regenerate it")
        values[name] = tuple(value) if isinstance(default, tuple) else value
    try:
        return cls(**values)
    except ConfigError as exc:
        raise FileFormatError(f"{source}: {exc}") from exc
