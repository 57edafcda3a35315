"""``P X`` for a small sparse P with the numbers of scipy's CSR product, without its per-call overhead.

The noisy forecasts (:mod:`masilc.analysis.noise_forecast`) multiply the
error by P (ξ = P e, eq. 3.18) at every iteration; on the shipped graphs
(M = 4) scipy's ``P @ X`` spends about a hundred microseconds in Python
dispatch for a product of a few dozen nanoseconds.  :class:`RowProduct`
makes the same operations in the same order as scipy's ``csr_matvecs``
(for each row i, ``y_i += a_ij x_j`` over the row's stored entries, from
``y = 0``), one numpy operation per rank of a stored entry within its row,
so its result is scipy's bit for bit.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

__all__ = ["RowProduct"]


class RowProduct:
    """``P @ X`` of the CSR matrix ``P`` ``(M, M')`` for ``X`` ``(M', ...)``, as scipy computes it."""

    __slots__ = ("rows", "steps")

    def __init__(self, P):
        P = sp.csr_array(P)
        counts = np.diff(P.indptr)
        self.rows = P.shape[0]
        self.steps = []
        for k in range(int(counts.max(initial=0))):     # the k-th stored entry of every row that has one
            rows = np.flatnonzero(counts > k)
            at = P.indptr[rows] + k
            self.steps.append((rows, P.indices[at], P.data[at].astype(float)))

    def __matmul__(self, X):
        X = np.asarray(X, dtype=float)
        y = np.zeros((self.rows,) + X.shape[1:])
        for rows, cols, data in self.steps:
            y[rows] += data.reshape((-1,) + (1,) * (X.ndim - 1)) * X[cols]
        return y
