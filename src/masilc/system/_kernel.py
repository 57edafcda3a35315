"""Compiled kernel of the simulator recurrence (eq. 2.1), with numba.

The recurrence ``x(t+1) = A(t) x(t) + b(t) u(t)``, ``y(t+1) = c(t+1) x(t+1)``
is run agent by agent and trial by trial with the state in registers.
Each agent's coefficients are one array ``(N, n·n + 2n)``: row t holds
A(t) (row-major), b(t) and c(t+1), so every time step reads one
contiguous record and a trial streams through memory once.

numba is an optional dependency (``masilc[fast]``); :func:`available`
says whether it can be used, and it is imported only on first use.
"""

from __future__ import annotations

import os

import numpy as np

__all__ = ["available", "simulate", "set_threads", "PARALLEL_MIN_WORK"]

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
                import numba  # noqa: F401
                _STATE["ok"] = True
            except ImportError:
                _STATE["ok"] = False
    return _STATE["ok"]


def _build():
    import numba

    def body(coef, x0, u, y, n, p):
        # p indexes the flattened (agent, trial) pairs, agent-major.
        B = u.shape[0]
        j = p // B
        k = p - j * B
        N = u.shape[2]
        nn = n * n
        x = np.empty(n)
        xn = np.empty(n)
        for i in range(n):
            x[i] = x0[j, i]
        cj = coef[j]
        uk = u[k, j]
        yk = y[k, j]
        for t in range(N):
            row = cj[t]
            ut = uk[t]
            acc = 0.0
            for i in range(n):
                s = row[nn + i] * ut
                for l in range(n):
                    s += row[i * n + l] * x[l]
                xn[i] = s
            for i in range(n):
                x[i] = xn[i]
                acc += row[nn + n + i] * xn[i]
            yk[t] = acc

    def body3(coef, x0, u, y, p):
        # n = 3 unrolled: the common case, state in scalars.
        B = u.shape[0]
        j = p // B
        k = p - j * B
        N = u.shape[2]
        x0_, x1_, x2_ = x0[j, 0], x0[j, 1], x0[j, 2]
        cj = coef[j]
        uk = u[k, j]
        yk = y[k, j]
        for t in range(N):
            r = cj[t]
            ut = uk[t]
            a = r[0] * x0_ + r[1] * x1_ + r[2] * x2_ + r[9] * ut
            b = r[3] * x0_ + r[4] * x1_ + r[5] * x2_ + r[10] * ut
            c = r[6] * x0_ + r[7] * x1_ + r[8] * x2_ + r[11] * ut
            x0_, x1_, x2_ = a, b, c
            yk[t] = r[12] * a + r[13] * b + r[14] * c

    jbody = numba.njit(body, cache=True, fastmath=False, inline="always")
    jbody3 = numba.njit(body3, cache=True, fastmath=False, inline="always")

    def serial(coef, x0, u, y, n):
        P = u.shape[0] * u.shape[1]
        if n == 3:
            for p in range(P):
                jbody3(coef, x0, u, y, p)
        else:
            for p in range(P):
                jbody(coef, x0, u, y, n, p)

    def parallel(coef, x0, u, y, n):
        P = u.shape[0] * u.shape[1]
        if n == 3:
            for p in numba.prange(P):
                jbody3(coef, x0, u, y, p)
        else:
            for p in numba.prange(P):
                jbody(coef, x0, u, y, n, p)

    _STATE["serial"] = numba.njit(serial, cache=True)
    _STATE["parallel"] = numba.njit(parallel, cache=True, parallel=True)
    _STATE["numba"] = numba


def set_threads(n: int | None) -> None:
    """Use at most ``n`` threads in the kernel (None: numba's default)."""
    _STATE["threads"] = n


def simulate(coef: np.ndarray, x0: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Noise-free outputs of one group of agents.

    Parameters
    ----------
    coef : ndarray, shape (m, N, n·n + 2n), C-contiguous
        Row t of agent j: A_j(t) row-major, b_j(t), c_j(t+1).
    x0 : ndarray, shape (m, n)
    u : ndarray, shape (B, m, N), C-contiguous

    Returns
    -------
    ndarray, shape (B, m, N)
    """
    if "serial" not in _STATE:
        _build()
    n = x0.shape[1]
    y = np.empty_like(u)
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
