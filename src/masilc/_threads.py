"""Thread limits for BLAS-heavy analysis (dense eigenvalues, SVDs, matrix products).

OpenBLAS and MKL start one thread per core.  When the other core is busy
(another job, a Dask worker, the numba kernel), a two-thread dense
eigenvalue or SVD call spends most of its time waiting on the busy thread
and was measured 15-70x slower than on one thread.  :func:`blas_threads`
caps the BLAS pools (through threadpoolctl) for the duration of a block.

The cap is ``MASILC_BLAS_THREADS`` if set (a positive integer, or ``0``
for no cap), else 1.
"""

from __future__ import annotations

import contextlib
import os

__all__ = ["blas_threads", "blas_thread_cap"]


def blas_thread_cap() -> int | None:
    """The cap in force: an int >= 1, or None for no cap."""
    raw = os.environ.get("MASILC_BLAS_THREADS", "1").strip()
    try:
        n = int(raw)
    except ValueError:
        return 1
    return None if n <= 0 else n


@contextlib.contextmanager
def blas_threads(limit: int | None = -1):
    """Run the block with BLAS pools capped at ``limit`` threads.

    Parameters
    ----------
    limit : int or None
        Threads; -1 (default) takes :func:`blas_thread_cap`, None leaves the
        pools alone.  Without threadpoolctl the block runs unchanged.
    """
    if limit == -1:
        limit = blas_thread_cap()
    if limit is None:
        yield
        return
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # pragma: no cover - threadpoolctl is a dependency
        yield
        return
    with threadpool_limits(limits=limit, user_api="blas"):
        yield
