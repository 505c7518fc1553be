"""Checks of user-facing configuration values, shared by every constructor of the package.

Each function returns the value in its canonical type (``float``, ``int``, a tuple of floats,
a float array) or raises ``ValueError`` naming the field, the expected type and the allowed
range, and showing the value received.  ``bool`` is not a number here (``True`` for a float
field is refused), strings are never parsed as numbers, and complex or object values are
refused instead of being silently converted.
"""

from __future__ import annotations

import math
import numbers
from typing import Any

import numpy as np

__all__ = ["real", "integer", "boolean", "reals", "real_array", "interval"]


def interval(low: float, high: float, low_open: bool, high_open: bool) -> str:
    """The interval ``[low, high)`` etc. as text."""
    lo = "(" if low_open or low == -math.inf else "["
    hi = ")" if high_open or high == math.inf else "]"
    return f"{lo}{low:g}, {high:g}{hi}"


def _in_range(v: float, low: float, high: float, low_open: bool, high_open: bool) -> bool:
    if not math.isfinite(v):
        return False
    if v < low or (low_open and v == low):
        return False
    return not (v > high or (high_open and v == high))


def _short(value: Any, limit: int = 160) -> str:
    text = " ".join(repr(value).split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _describe(value: Any) -> str:
    return f"{_short(value)} ({type(value).__name__})"


def is_real(value: Any) -> bool:
    """A real scalar: ``int``, ``float`` or a numpy integer/floating scalar, not a ``bool``."""
    return isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_))


def _non_real_item(value: Any) -> Any:
    """The first item of a (nested) list/tuple that is not a real number, else ``None``."""
    if isinstance(value, (list, tuple)):
        for item in value:
            if isinstance(item, (list, tuple)):
                bad = _non_real_item(item)
                if bad is not None:
                    return bad
            elif not is_real(item) and not (isinstance(item, np.ndarray) and item.dtype.kind in "iuf"):
                return item
    return None


def real(name: str, value: Any, *, low: float = -math.inf, high: float = math.inf,
         low_open: bool = False, high_open: bool = False, unit: str = "") -> float:
    """``value`` as a finite ``float`` in the interval, else ``ValueError`` naming ``name``."""
    rng = interval(low, high, low_open, high_open) + (f" {unit}" if unit else "")
    if not is_real(value):
        raise ValueError(f"{name} must be a real number (int or float) in {rng}, "
                         f"got {_describe(value)}")
    v = float(value)
    if not _in_range(v, low, high, low_open, high_open):
        raise ValueError(f"{name} must be a finite number in {rng}, got {value!r}")
    return v


def integer(name: str, value: Any, *, low: int | None = None, high: int | None = None) -> int:
    """``value`` as an ``int`` in ``[low, high]`` (``int`` or numpy integer, not ``bool`` and
    not a float), else ``ValueError`` naming ``name``."""
    rng = f"[{'-inf' if low is None else low}, {'inf' if high is None else high}]"
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Integral):
        raise ValueError(f"{name} must be an integer in {rng}, got {_describe(value)}")
    v = int(value)
    if (low is not None and v < low) or (high is not None and v > high):
        raise ValueError(f"{name} must be an integer in {rng}, got {value!r}")
    return v


def boolean(name: str, value: Any) -> bool:
    """``value`` as a ``bool`` (``True``/``False`` or a numpy bool only)."""
    if not isinstance(value, (bool, np.bool_)):
        raise ValueError(f"{name} must be True or False, got {_describe(value)}")
    return bool(value)


def real_array(name: str, value: Any, shape: tuple[int, ...] | tuple[tuple[int, ...], ...], *,
               scalar: bool = False, low: float = -math.inf, high: float = math.inf,
               low_open: bool = False, high_open: bool = False,
               what: str = "") -> np.ndarray:
    """``value`` as a float64 array of ``shape`` (or of one of several shapes), every entry
    finite and in the interval; with ``scalar`` a single number is broadcast to ``shape``.

    The messages say which check failed: the type (not real numbers), the shape (naming the
    expected one) or the values (non-finite, or out of range).
    """
    shapes = shape if shape and isinstance(shape[0], tuple) else (shape,)
    rng = interval(low, high, low_open, high_open)
    want = " or ".join(str(s) for s in shapes)
    what = what or f"{'a number or ' if scalar else ''}real numbers of shape {want} in {rng}"
    if isinstance(value, (str, bytes)) or value is None:
        raise ValueError(f"{name} must be {what}, got {_describe(value)}")
    if scalar and np.ndim(value) == 0:
        if not is_real(value if not isinstance(value, np.ndarray) else value.item()):
            raise ValueError(f"{name} must be {what}, got {_describe(value)}")
        arr = np.full(shapes[0], float(value))
    else:
        try:
            arr = np.asarray(value)
        except (TypeError, ValueError):  # ragged nested sequences
            raise ValueError(f"{name} must be {what}, got {_short(value)}") from None
        bad = _non_real_item(value)
        if bad is not None:  # numpy would turn True or "1" inside a list into a number
            raise ValueError(f"{name} must be {what}, got an item {_describe(bad)}: {_short(value)}")
        if arr.dtype.kind not in "iuf":
            kind = {"b": "booleans", "c": "complex numbers", "U": "strings", "S": "bytes",
                    "O": "objects"}.get(arr.dtype.kind, f"dtype {arr.dtype}")
            raise ValueError(f"{name} must be {what}, got {kind}: {_short(value)}")
        if arr.shape not in shapes:
            raise ValueError(f"{name} must have shape {want} (real numbers in {rng}), got "
                             f"shape {arr.shape}: {_short(value)}")
        arr = arr.astype(np.float64)
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains non-finite values (NaN or inf); it must be "
                         f"finite, got {_short(value)}")
    ok = (arr >= low) & (arr <= high)
    if low_open:
        ok &= arr > low
    if high_open:
        ok &= arr < high
    if not np.all(ok):
        raise ValueError(f"{name} must be in {rng}, got {_short(value)}")
    return arr


def reals(name: str, value: Any, n: int, *, scalar: bool = True, low: float = -math.inf,
          high: float = math.inf, low_open: bool = False,
          high_open: bool = False) -> tuple[float, ...]:
    """``value`` as a tuple of ``n`` floats (:func:`real_array` of shape ``(n,)``; with
    ``scalar`` one number stands for all ``n``)."""
    rng = interval(low, high, low_open, high_open)
    what = f"{'a number or ' if scalar else ''}a sequence of length {n} of real numbers in {rng}"
    if not (scalar and np.ndim(value) == 0) and not isinstance(value, (str, bytes)) \
            and value is not None and np.ndim(value) == 1 and len(value) != n:
        raise ValueError(f"{name} must be {what}: expected length {n}, got length "
                         f"{len(value)}: {_short(value)}")
    arr = real_array(name, value, (n,), scalar=scalar, low=low, high=high, low_open=low_open,
                     high_open=high_open, what=what)
    return tuple(float(v) for v in arr)
