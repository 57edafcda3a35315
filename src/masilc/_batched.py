"""Products of every agent's matrix with its own vector: ``A_j x_j`` for j = 1..M.

One definition for the laws, the forecasts and the analysis.  A stacked
``(M, N, N)`` operand goes through ``np.matmul`` (a BLAS matrix-vector
product per agent), which on ``(100, 200, 200)`` is about 1.3 times
faster than the equivalent ``einsum``; a ``(M, N)`` operand is diagonal.
"""

from __future__ import annotations

import numpy as np

__all__ = ["matvec", "rmatvec"]


def matvec(A: np.ndarray, x: np.ndarray) -> np.ndarray:
    """``A_j x_j``: A ``(M, N)`` (diagonal) or ``(M, N, N)``, x ``(M, N)`` -> ``(M, N)``."""
    return A * x if A.ndim == 2 else np.matmul(A, x[:, :, None])[:, :, 0]


def rmatvec(A: np.ndarray, x: np.ndarray) -> np.ndarray:
    """``A_jᵀ x_j``, shapes as :func:`matvec`."""
    return A * x if A.ndim == 2 else np.matmul(x[:, None, :], A)[:, 0, :]
