"""Array validation helpers used where masilc objects are made."""

from __future__ import annotations

from numbers import Integral, Real

import numpy as np

from masilc.errors import MasilcError


def as_float_array(value, name: str, *, ndim: int | tuple[int, ...] | None = None) -> np.ndarray:
    """Convert ``value`` to a finite float64 array, naming ``name`` in errors."""
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise MasilcError(f"{name}: expected numbers, got {type(value).__name__} ({exc})") from None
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
    return arr


def check_shape(arr: np.ndarray, shape: tuple, name: str) -> np.ndarray:
    """Raise :class:`MasilcError` unless ``arr.shape`` matches ``shape`` (``None`` = any)."""
    ok = arr.ndim == len(shape) and all(s is None or s == a for s, a in zip(shape, arr.shape))
    if not ok:
        want = "(" + ", ".join("any" if s is None else str(s) for s in shape) + ")"
        raise MasilcError(f"{name}: expected shape {want}, got {arr.shape}")
    return arr


def positive_int(value, name: str, *, minimum: int = 1) -> int:
    """Validate an integer count such as N, Q or K."""
    if isinstance(value, bool) or not isinstance(value, Integral):
        raise MasilcError(f"{name}: expected an integer, got {value!r}")
    if value < minimum:
        raise MasilcError(f"{name}: must be >= {minimum}, got {value}")
    return int(value)


def finite_real(value, name: str, *, positive: bool = False, nonnegative: bool = False) -> float:
    """Validate a finite real scalar."""
    if isinstance(value, bool) or not isinstance(value, Real):
        raise MasilcError(f"{name}: expected a number, got {value!r}")
    value = float(value)
    if not np.isfinite(value):
        raise MasilcError(f"{name}: must be finite, got {value}")
    if positive and value <= 0:
        raise MasilcError(f"{name}: must be > 0, got {value}")
    if nonnegative and value < 0:
        raise MasilcError(f"{name}: must be >= 0, got {value}")
    return value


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
