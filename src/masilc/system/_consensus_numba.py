"""The numba-compiled sum of eq. 3.12 for :mod:`masilc.system.consensus` (imported on first use).

One pass over each receiver's links in their given order, the time loop
innermost (vectorised by LLVM: every element is independent), four links
per pass over the receiver's row.  Each element gets exactly the operations
of the numpy path, in the same order::

    ξ_r(t) = (y_s0(t) − y_r(t))·a_0            the first link starts the sum
    ξ_r(t) = ξ_r(t) + (y_sp(t) − y_r(t))·a_p   p = 1, 2, ... one after the other

(no fused multiply-add: ``fastmath`` is off), so the two paths give the
same bits.  Module-level functions with ``cache=True``: a later process
loads what the first compiled.
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["serial", "parallel"]


@numba.njit(cache=True, fastmath=False, error_model="numpy", inline="always")
def _row(own, starts, senders, weights, sources, xi, r):
    """Row r of the link sum: its links ``starts[r]:starts[r+1]`` in order (zeros without links)."""
    N = own.shape[1]
    a = starts[r]
    b = starts[r + 1]
    o = own[r]
    x = xi[r]
    if a >= b:
        for t in range(N):
            x[t] = 0.0
        return
    s0 = sources[senders[a]]
    w0 = weights[a]
    for t in range(N):
        x[t] = (s0[t] - o[t]) * w0
    p = a + 1
    while p + 4 <= b:    # four links per pass over the row, each added after the one before
        s0 = sources[senders[p]]
        s1 = sources[senders[p + 1]]
        s2 = sources[senders[p + 2]]
        s3 = sources[senders[p + 3]]
        w0 = weights[p]
        w1 = weights[p + 1]
        w2 = weights[p + 2]
        w3 = weights[p + 3]
        for t in range(N):
            ot = o[t]
            x[t] = (((x[t] + (s0[t] - ot) * w0) + (s1[t] - ot) * w1) + (s2[t] - ot) * w2) + (s3[t] - ot) * w3
        p += 4
    while p < b:
        s0 = sources[senders[p]]
        w0 = weights[p]
        for t in range(N):
            x[t] = x[t] + (s0[t] - o[t]) * w0
        p += 1


@numba.njit(cache=True, fastmath=False, error_model="numpy")
def serial(own, starts, senders, weights, sources, xi):
    """Every receiver on the calling thread.

    Parameters
    ----------
    own : ndarray, shape (R, N), C-contiguous
    starts : ndarray of int, shape (R + 1,)
        Receiver r's links are ``starts[r]:starts[r+1]``.
    senders : ndarray of int, shape (L,)
        Rows of ``sources``, all in range.
    weights : ndarray, shape (L,)
    sources : ndarray, shape (S, N), C-contiguous
    xi : ndarray, shape (R, N), C-contiguous
        Written: the link sums.
    """
    for r in range(own.shape[0]):
        _row(own, starts, senders, weights, sources, xi, r)


@numba.njit(cache=True, fastmath=False, error_model="numpy", parallel=True)
def parallel(own, starts, senders, weights, sources, xi):
    """As :func:`serial`, the receivers shared among numba's threads (each row is computed alone)."""
    for r in numba.prange(own.shape[0]):
        _row(own, starts, senders, weights, sources, xi, r)
