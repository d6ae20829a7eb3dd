"""Private helpers that value objects use to check what they are given."""

from __future__ import annotations

import math

import numpy as np

from .errors import InvalidModelError

_REAL = (int, float, np.floating, np.integer)


def _only_numbers(value) -> bool:
    """False if a (nested) list/tuple holds anything but real numbers (bools and strings are not)."""
    if isinstance(value, (list, tuple)):
        return all(_only_numbers(v) for v in value)
    if isinstance(value, np.ndarray):
        return value.dtype.kind in "iuf"
    return isinstance(value, _REAL) and not isinstance(value, (bool, np.bool_))


def _float_array(field: str, value, shape: tuple, what: str, shape_text: str, got: str, list_values: bool) -> np.ndarray:
    """A read-only float array of ``shape`` with finite entries, or InvalidModelError."""
    try:
        if not _only_numbers(value):
            raise TypeError
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError, OverflowError):
        raise InvalidModelError(field, f"expected {what}, got {value!r}") from None
    if arr.shape != shape:
        raise InvalidModelError(field, f"expected {shape_text}, got {got}{arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise InvalidModelError(field, f"must be finite, got {arr.tolist()}" if list_values else "must be finite")
    arr.setflags(write=False)
    return arr


def finite_vector(field: str, value, n: int) -> np.ndarray:
    """A read-only float array of shape ``(n,)`` with finite entries, or InvalidModelError."""
    return _float_array(field, value, (n,), f"a list of {n} numbers", f"{n} numbers", "shape ", True)


def finite_matrix(field: str, value, shape: tuple[int, int]) -> np.ndarray:
    """A read-only float array of ``shape`` with finite entries, or InvalidModelError."""
    return _float_array(field, value, shape, f"a {shape[0]}x{shape[1]} matrix", f"shape {shape}", "", False)


def positive(field: str, value, *, allow_zero: bool = False) -> float:
    v = finite_number(field, value)
    if v < 0 or (v == 0 and not allow_zero):
        raise InvalidModelError(field, f"must be {'>= 0' if allow_zero else '> 0'}, got {v}")
    return v


def finite_number(field: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise InvalidModelError(field, f"expected a number, got {value!r}")
    try:
        v = float(value)
    except OverflowError:
        raise InvalidModelError(field, "must be finite, got an integer too large for a float") from None
    if not math.isfinite(v):
        raise InvalidModelError(field, f"must be finite, got {v}")
    return v


def unit_quaternion(field: str, value, tol: float = 1e-6) -> np.ndarray:
    """A scalar-last unit quaternion. Never silently normalized: ``| |q| - 1 | > tol`` is an error."""
    q = finite_vector(field, value, 4)
    norm = float(np.linalg.norm(q))
    if abs(norm - 1.0) > tol:
        raise InvalidModelError(field, f"quaternion [qx, qy, qz, qw] must have unit norm (|norm - 1| <= {tol:g}), got norm {norm:.9g}")
    return q


def argument_number(name: str, value, *, low: float | None = None, high: float | None = None,
                    low_open: bool = False, integer: bool = False) -> float:
    """A finite real number (an integral one if ``integer``) within ``[low, high]`` (``low``
    excluded if ``low_open``), or :class:`~qpmpc.errors.InvalidArgumentError` naming ``name``.
    Bools and strings are not numbers."""
    from .errors import InvalidArgumentError

    if isinstance(value, (bool, np.bool_)) or not isinstance(value, _REAL):
        raise InvalidArgumentError(name, f"expected {'an integer' if integer else 'a number'}, got {value!r}")
    try:
        v = float(value)
    except OverflowError:
        raise InvalidArgumentError(name, "must be finite, got an integer too large for a float") from None
    if not math.isfinite(v):
        raise InvalidArgumentError(name, f"must be finite, got {v}")
    if integer and v != int(v):
        raise InvalidArgumentError(name, f"expected an integer, got {value!r}")
    if low is not None and (v < low or (low_open and v == low)):
        raise InvalidArgumentError(name, f"must be {'>' if low_open else '>='} {low:g}, got {value!r}")
    if high is not None and v > high:
        raise InvalidArgumentError(name, f"must be <= {high:g}, got {value!r}")
    return v
