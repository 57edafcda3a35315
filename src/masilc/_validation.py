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
import sys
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


def finite_or_none(value) -> float | None:
    """``value`` as a float for a result file, or None when it is beyond the float range (JSON holds no inf)."""
    x = float(value)
    return x if math.isfinite(x) else None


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


def _is_masked(value) -> bool:
    """Whether ``value`` is a numpy masked array (numpy.ma, slow to import, is not imported to tell)."""
    ma = sys.modules.get("numpy.ma")
    return ma is not None and isinstance(value, ma.MaskedArray)


def as_float_array(value, name: str, *, ndim: int | tuple[int, ...] | None = None,
                   max_magnitude: float | None = None) -> np.ndarray:
    """Convert ``value`` to a finite float64 array, naming ``name`` in errors.

    Strings, booleans, complex values, objects, ragged nesting and masked
    entries are refused rather than converted.
    """
    if _is_masked(value):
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


def _where(first_trial, index: tuple) -> str:
    """'trial n, agent j, t = i' for an index into (B, M, N) outputs, or 'agent j, t = i' into (M, N)
    (``first_trial`` None); y[..., i] is y(i+1)."""
    index = tuple(int(i) for i in index)
    names = ([f"trial {first_trial + index[0]}"] if first_trial is not None and index else [])
    rest = index[1:] if first_trial is not None else index
    if len(rest) >= 1:
        names.append(f"agent {rest[0] + 1}")
    if len(rest) >= 2:
        names.append(f"t = {rest[1] + 1}")
    return ", ".join(names) or "the outputs"


def _first_bad(value, depth: int, index: tuple = ()):
    """Index and description of the first entry of a nested sequence that is not a real number."""
    if isinstance(value, (list, tuple)) or (isinstance(value, np.ndarray) and value.dtype.kind == "O"):
        for i, v in enumerate(value):
            found = _first_bad(v, depth - 1, index + (i,))
            if found is not None:
                return found
        return None
    if isinstance(value, np.ndarray):
        if value.dtype.kind in "iuf":
            return None
        if value.dtype.kind in "bUS" and value.size:
            what = {"b": "a boolean", "U": "a string", "S": "bytes"}[value.dtype.kind]
            return index + (0,) * value.ndim, f"{what} ({value.flat[0]!r}) in an array of {value.dtype}"
        if value.dtype.kind == "c":
            flat = np.flatnonzero(value.imag != 0)
            k = int(flat[0]) if flat.size else 0
            sub = np.unravel_index(k, value.shape) if value.ndim else ()
            return index + tuple(int(i) for i in sub), f"complex value {value.flat[k]}"
        return index, f"{value.dtype} values"
    if isinstance(value, (bool, np.bool_)):
        return index, f"a boolean ({value})"
    if isinstance(value, (complex, np.complexfloating)):
        return index, f"complex value {value}"
    if isinstance(value, Real):
        try:
            float(value)
        except OverflowError:
            return index, f"{describe(value)}, too large for a float"
        return None
    return index, describe(value)


def plant_outputs(value, shape: tuple, *, first_trial: int = 0, what: str = "plant outputs",
                  finite: bool = True) -> np.ndarray:
    """Outputs from a plant as real finite float64 of exactly ``shape`` ((B, M, N) or (M, N)).

    Strings, dicts, ragged lists, complex values, masked arrays and booleans
    are refused, never converted; the message names the trial (counted from
    ``first_trial``) and the agent.
    """
    shape = tuple(shape)
    trial0 = first_trial if len(shape) == 3 else None
    if _is_masked(value):
        if np.ma.count_masked(value):
            k = np.argwhere(np.ma.getmaskarray(value))[0]
            raise MasilcError(f"{what}: {_where(trial0, tuple(k))}: masked (missing) value")
        value = value.filled()
    if isinstance(value, (str, bytes, dict, set)) or value is None:
        raise MasilcError(f"{what}: expected an array of numbers of shape {shape}, got {describe(value)}")
    nested = isinstance(value, (list, tuple))
    if nested:   # Python sequences: every entry must be a real number (no bool or string hidden in ints)
        found = _first_bad(value, len(shape))
        if found is not None:
            index, desc = found
            raise MasilcError(f"{what}: {_where(trial0, tuple(index))}: expected a real number, got {desc}")
    try:
        raw = np.asarray(value)
    except (ValueError, TypeError, OverflowError):
        raw = None
    if raw is None or raw.dtype.kind not in "iuf":
        found = _first_bad(value if raw is None or raw.dtype.kind == "O" or nested else raw, len(shape))
        if found is not None:
            index, desc = found
            raise MasilcError(f"{what}: {_where(trial0, tuple(index))}: expected a real number, got {desc}")
        raise MasilcError(f"{what}: expected a regular array of shape {shape}, got nested sequences of unequal "
                          "lengths")
    if raw.shape != shape:
        raise MasilcError(f"{what}: expected shape {shape}, got {raw.shape}")
    out = raw.astype(float)
    bad = ~np.isfinite(out)
    if finite and bad.any():
        k = tuple(np.argwhere(bad)[0])
        raise MasilcError(f"{what}: {_where(trial0, k)}: non-finite value {out[k]}")
    return out


def finite_inputs(inputs: np.ndarray, *, first_trial: int = 0) -> None:
    """Refuse to send a batch of inputs ``(B, M, N)`` that holds a non-finite value."""
    bad = ~np.isfinite(inputs)
    if bad.any():
        b, j, t = np.argwhere(bad)[0]
        raise MasilcError(f"inputs: trial {first_trial + int(b)}, agent {int(j) + 1}, t = {int(t)}: non-finite "
                          f"input {inputs[b, j, t]}; it is not sent to the plant")


def refuse_lossy_outputs(outputs, tail: tuple, *, first_trial: int = 0, what: str = "plant outputs") -> None:
    """Refuse outputs ``(M, N)`` or ``(B, M, N)`` that a float conversion would silently change.

    Arrays of real numbers pass at once (their shape is checked by the
    caller); anything else (lists, masked arrays, strings, booleans,
    complex values, objects) goes through :func:`plant_outputs`.
    """
    try:
        probe = np.asarray(outputs)
    except (ValueError, TypeError, OverflowError):
        probe = None
    if probe is not None and probe.dtype.kind in "iuf" and not (isinstance(outputs, (list, tuple)) or _is_masked(outputs)):
        return
    if probe is not None and probe.ndim == len(tail):
        shape = tuple(tail)
    elif hasattr(outputs, "__len__") and not isinstance(outputs, (str, bytes, dict)):
        shape = (len(outputs), *tail)
    else:
        shape = tuple(tail)
    plant_outputs(outputs, shape, first_trial=first_trial, what=what, finite=False)
