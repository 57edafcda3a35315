"""The numba-compiled functions of :mod:`masilc.system._kernel` (imported on first use).

They are module-level functions that refer to each other as globals, so
numba's on-disk cache (``cache=True``) keys them by this file and their
bytecode alone: a second process loads what the first compiled instead of
compiling again.
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["serial", "parallel"]


@numba.njit(cache=True, fastmath=False, inline="always")
def _agent_trial(coef, x0, u, y, n, p):
    """One (agent, trial) pair p (agent-major) of eq. 2.1, any state size n."""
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


@numba.njit(cache=True, fastmath=False, inline="always")
def _agent_trial3(coef, x0, u, y, p):
    """As :func:`_agent_trial` for n = 3 (the common case), the state in scalars."""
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


@numba.njit(cache=True)
def serial(coef, x0, u, y, n):
    """Every (agent, trial) pair on the calling thread."""
    P = u.shape[0] * u.shape[1]
    if n == 3:
        for p in range(P):
            _agent_trial3(coef, x0, u, y, p)
    else:
        for p in range(P):
            _agent_trial(coef, x0, u, y, n, p)


@numba.njit(cache=True, parallel=True)
def parallel(coef, x0, u, y, n):
    """The (agent, trial) pairs shared among numba's threads."""
    P = u.shape[0] * u.shape[1]
    if n == 3:
        for p in numba.prange(P):
            _agent_trial3(coef, x0, u, y, p)
    else:
        for p in numba.prange(P):
            _agent_trial(coef, x0, u, y, n, p)
