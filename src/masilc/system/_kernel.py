"""Compiled kernel of the simulator recurrence (eq. 2.1), with numba.

The recurrence ``x(t+1) = A(t) x(t) + b(t) u(t)``, ``y(t+1) = c(t+1) x(t+1)``
is run agent by agent and trial by trial with the state in registers.
Each agent's coefficients are one array ``(N, n·n + 2n)``: row t holds
A(t) (row-major), b(t) and c(t+1), so every time step reads one
contiguous record and a trial streams through memory once.

numba is an optional dependency (``masilc[fast]``); :func:`available`
says whether it can be used, and it is imported only on first use, with
the compiled functions (:mod:`masilc.system._kernel_numba`).
"""

from __future__ import annotations

import os

import numpy as np

__all__ = ["available", "simulate", "set_threads", "usable_threads", "PARALLEL_MIN_WORK"]

#: Below this many agent-steps (m·B·N) a call runs on one thread.
PARALLEL_MIN_WORK = 200_000

_STATE: dict = {}


def available() -> bool:
    """True if numba can be imported (and ``MASILC_NO_NUMBA`` is not set)."""
    if "ok" not in _STATE:
        if os.environ.get("MASILC_NO_NUMBA"):
            _STATE["ok"] = False
        else:
            try:
                # optional: the fast extra
                import numba  # noqa: F401
                _STATE["ok"] = True
            except ImportError:
                _STATE["ok"] = False
    return _STATE["ok"]


def _build():
    """Import the compiled functions (:mod:`masilc.system._kernel_numba`): numba loads them from
    its on-disk cache, or compiles them on their first call."""
    import numba   # optional: the fast extra

    from masilc.system import _kernel_numba   # optional: needs numba (the fast extra)

    _STATE["serial"] = _kernel_numba.serial
    _STATE["parallel"] = _kernel_numba.parallel
    _STATE["numba"] = numba


def set_threads(n: int | None) -> None:
    """Use at most ``n`` threads in the kernel (None: numba's default)."""
    _STATE["threads"] = n


def usable_threads() -> int:
    """Threads a compiled kernel may use: numba's count, capped by :func:`set_threads`."""
    import numba   # optional: the fast extra

    threads = _STATE.get("threads")
    return numba.config.NUMBA_NUM_THREADS if threads is None else min(threads, numba.config.NUMBA_NUM_THREADS)


def simulate(coef: np.ndarray, x0: np.ndarray, u: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """Noise-free outputs of one group of agents.

    Parameters
    ----------
    coef : ndarray, shape (m, N, n·n + 2n), C-contiguous
        Row t of agent j: A_j(t) row-major, b_j(t), c_j(t+1).
    x0 : ndarray, shape (m, n)
    u : ndarray, shape (B, m, N), C-contiguous
    out : ndarray, shape (B, m, N), C-contiguous, optional
        Where to write the outputs (a new array if None).

    Returns
    -------
    ndarray, shape (B, m, N)
        ``out`` when given.
    """
    if "serial" not in _STATE:
        _build()
    n = x0.shape[1]
    y = np.empty_like(u) if out is None else out
    numba = _STATE["numba"]
    threads = _STATE.get("threads")
    work = u.shape[0] * u.shape[1] * u.shape[2]
    usable = numba.config.NUMBA_NUM_THREADS if threads is None else min(threads, numba.config.NUMBA_NUM_THREADS)
    if usable > 1 and work >= PARALLEL_MIN_WORK and u.shape[0] * u.shape[1] > 1:
        numba.set_num_threads(usable)
        _STATE["parallel"](coef, x0, u, y, n)
    else:
        _STATE["serial"](coef, x0, u, y, n)
    return y
