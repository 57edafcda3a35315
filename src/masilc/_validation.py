"""The one place where numbers coming into masilc are converted and range-checked.

Scenario files (:mod:`masilc.scenario`), the API's constructors and the
plant boundary (:func:`masilc.system.plant.run_trials`) all convert through
these functions, so every field gets the same treatment:

- a number is a real ``int`` or ``float`` (not a bool, a string, a complex
  number), finite, and within the field's range; an integer too large for a
  float (a 400-digit literal) is refused, never an ``OverflowError``;
- an array is real (no strings, booleans, complex values, objects, ragged
  nesting or masked entries), finite, and of the expected dimensions;
- a count (N, M, Q, K, a group's ``count``) is an integer in
  ``[minimum, MAX_COUNT]``; whether a run of that size fits in memory is
  the business of :mod:`masilc.running.budget`.

Messages name the field and never echo more than a short piece of the value.
"""

from __future__ import annotations

import json
import math
from numbers import Integral, Real

import numpy as np

from masilc._text import printable
from masilc.errors import MasilcError

#: Largest count (N, M, Q, K, ...) the loader holds: numpy's index range on every platform.
MAX_COUNT = 2**31 - 1
#: Largest magnitude of a number in a scenario file: products and squares of two such numbers stay finite.
MAX_MAGNITUDE = 1e100


def describe(value, limit: int = 40) -> str:
    """A short, printable description of ``value`` for messages."""
    if isinstance(value, bool):
        return repr(value)
    if isinstance(value, Integral) and not isinstance(value, np.integer):
        bits = int(value).bit_length()
        if bits > 64:
            return f"an integer of about {int(bits * math.log10(2)) + 1} digits"
        return str(int(value))
    if isinstance(value, (float, np.floating, np.integer)):
        return repr(value.item() if isinstance(value, np.generic) else value)
    if isinstance(value, str):
        text = value.encode("unicode_escape").decode("ascii")
        return repr(text if len(text) <= limit else text[:limit] + "...")
    return f"a {type(value).__name__}"


def finite_real(value, name: str, *, positive: bool = False, nonnegative: bool = False,
                max_magnitude: float | None = None) -> float:
    """A finite real scalar in range, as a float."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, Real):
        raise MasilcError(f"{name}: expected a number, got {describe(value)}")
    try:
        out = float(value)
    except OverflowError:
        raise MasilcError(f"{name}: {describe(value)} is too large for a floating-point number") from None
    if not math.isfinite(out):
        raise MasilcError(f"{name}: must be finite, got {out}")
    if max_magnitude is not None and abs(out) > max_magnitude:
        raise MasilcError(f"{name}: |{out:.3g}| exceeds {max_magnitude:g}, the largest magnitude masilc accepts")
    if positive and out <= 0:
        raise MasilcError(f"{name}: must be > 0, got {out:g}")
    if nonnegative and out < 0:
        raise MasilcError(f"{name}: must be >= 0, got {out:g}")
    return out


def positive_int(value, name: str, *, minimum: int = 1, maximum: int = MAX_COUNT) -> int:
    """An integer count such as N, Q or K in ``[minimum, maximum]``."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, Integral):
        raise MasilcError(f"{name}: expected an integer, got {describe(value)}")
    value = int(value)
    if value < minimum:
        raise MasilcError(f"{name}: must be >= {minimum}, got {describe(value)}")
    if value > maximum:
        raise MasilcError(f"{name}: must be <= {maximum}, got {describe(value)}")
    return value


def as_float_array(value, name: str, *, ndim: int | tuple[int, ...] | None = None,
                   max_magnitude: float | None = None) -> np.ndarray:
    """Convert ``value`` to a finite float64 array, naming ``name`` in errors.

    Strings, booleans, complex values, objects, ragged nesting and masked
    entries are refused rather than converted.
    """
    if isinstance(value, np.ma.MaskedArray):
        if np.ma.count_masked(value):
            raise MasilcError(f"{name}: has masked (missing) entries")
        value = value.filled()
    if isinstance(value, (str, bytes, dict, set)):
        raise MasilcError(f"{name}: expected numbers, got {describe(value)}")
    try:
        raw = np.asarray(value)
    except (TypeError, ValueError, OverflowError):
        raise MasilcError(f"{name}: expected numbers in a regular (non-ragged) array, "
                          f"got {describe(value)}") from None
    kind = raw.dtype.kind
    if kind == "O":
        flat = raw.reshape(-1)
        for i, v in enumerate(flat):
            finite_real(v, f"{name}: entry {np.unravel_index(i, raw.shape) if raw.ndim else ()}")
        arr = np.array(flat.tolist(), dtype=float).reshape(raw.shape)
    elif kind in "iuf":
        arr = raw.astype(float, copy=True)
    else:
        what = {"b": "booleans", "c": "complex numbers", "U": "strings", "S": "bytes",
                "M": "dates", "m": "time deltas", "V": "structured records"}.get(kind, f"dtype {raw.dtype}")
        raise MasilcError(f"{name}: expected numbers, got {what}")
    if ndim is not None:
        allowed = (ndim,) if isinstance(ndim, int) else ndim
        if arr.ndim not in allowed:
            raise MasilcError(
                f"{name}: expected an array with {' or '.join(map(str, allowed))} dimension(s), "
                f"got shape {arr.shape}"
            )
    if not np.all(np.isfinite(arr)):
        bad = np.argwhere(~np.isfinite(arr))[0]
        raise MasilcError(f"{name}: non-finite value {arr[tuple(bad)]} at index {tuple(int(i) for i in bad)}")
    if max_magnitude is not None and arr.size and np.abs(arr).max() > max_magnitude:
        bad = np.unravel_index(np.argmax(np.abs(arr)), arr.shape)
        raise MasilcError(f"{name}: |{arr[bad]:.3g}| at index {tuple(int(i) for i in bad)} exceeds "
                          f"{max_magnitude:g}, the largest magnitude masilc accepts")
    return arr


def check_shape(arr: np.ndarray, shape: tuple, name: str) -> np.ndarray:
    """Raise :class:`MasilcError` unless ``arr.shape`` matches ``shape`` (``None`` = any)."""
    ok = arr.ndim == len(shape) and all(s is None or s == a for s, a in zip(shape, arr.shape))
    if not ok:
        want = "(" + ", ".join("any" if s is None else str(s) for s in shape) + ")"
        raise MasilcError(f"{name}: expected shape {want}, got {arr.shape}")
    return arr


def per_time(value, horizon: int, name: str) -> np.ndarray:
    """A scalar or an ``(N,)`` sequence, returned as an ``(N,)`` float array."""
    arr = as_float_array(value, name, ndim=(0, 1))
    if arr.ndim == 0:
        return np.full(horizon, float(arr))
    return check_shape(arr, (horizon,), name)


def per_agent_time(value, n_agents: int, horizon: int, name: str) -> np.ndarray:
    """A scalar, an ``(N,)`` sequence shared by all agents, or an ``(M, N)`` array."""
    arr = as_float_array(value, name, ndim=(0, 1, 2))
    if arr.ndim == 0:
        return np.full((n_agents, horizon), float(arr))
    if arr.ndim == 1:
        check_shape(arr, (horizon,), name)
        return np.broadcast_to(arr, (n_agents, horizon)).copy()
    return check_shape(arr, (n_agents, horizon), name)


def json_data(value, name: str) -> str:
    """``value`` as strict JSON text (no NaN, no inf, string keys), or a MasilcError naming ``name``."""
    try:
        return json.dumps(value, allow_nan=False)
    except (TypeError, ValueError, RecursionError) as exc:
        raise MasilcError(f"{name}: must be JSON data (numbers, strings, lists, dicts with string keys): "
                          f"{printable(exc, 120)}") from None
