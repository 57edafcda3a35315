"""Thread limits for BLAS-heavy work (dense eigenvalues, SVDs, Cholesky, matrix products).

OpenBLAS and MKL start one thread per core.  When the other core is busy
(another job, a Dask worker, the numba kernel), a two-thread dense
eigenvalue or SVD call spends most of its time waiting on the busy thread
and was measured 15-70x slower than on one thread.  :func:`blas_threads`
caps the BLAS pools (through threadpoolctl) for the duration of a block.

The cap is ``MASILC_BLAS_THREADS`` if set (a positive integer, or ``0``
for no cap), else 1.

How it is used
--------------
Every function that makes a BLAS-heavy call runs it inside
``with blas_threads():`` (or is decorated with ``@blas_threads()``), and a
phase that makes many of them (building a law, the convergence analysis,
:func:`masilc.tuning.recommendation.recommend`) opens one block around the whole
phase.  Blocks nest: only the outermost one sets the cap (and restores the
pools when it closes, however the threads that opened blocks interleave);
an inner block costs a few microseconds (an outermost one ~10-30 µs).

A BLAS library loaded while a block is open (the first ``import
scipy.linalg`` of a process loads SciPy's own OpenBLAS) would run at its
default thread count: the cap was applied to the libraries loaded when the
block opened.  So every block that opens after ``sys.modules`` has grown
applies the cap again, to the new libraries too, and a function that
imports its solver lazily imports it *before* its own block opens.
"""

from __future__ import annotations

import contextlib
import os
import sys
import threading

__all__ = ["blas_threads", "blas_thread_cap", "blas_cap_active"]

_LOCK = threading.Lock()
# depth: open blocks; limit: the outermost block's cap; limiters: threadpoolctl limiters to undo;
# applied: len(sys.modules) when the cap was last applied; controller/scanned: the cached library scan.
_STATE: dict = {"depth": 0, "limit": None, "limiters": [], "applied": -1, "controller": None, "scanned": -1}


def blas_thread_cap() -> int | None:
    """The cap in force: an int >= 1, or None for no cap."""
    raw = os.environ.get("MASILC_BLAS_THREADS", "1").strip()
    try:
        n = int(raw)
    except ValueError:
        return 1
    return None if n <= 0 else n


def blas_cap_active() -> bool:
    """Whether a :func:`blas_threads` block with a cap is open (in any thread)."""
    return _STATE["depth"] > 0


def _controller():
    """threadpoolctl's view of the loaded libraries, scanned again only after an import."""
    modules = len(sys.modules)
    if _STATE["controller"] is None or _STATE["scanned"] != modules:
        # start-up: threadpoolctl (~0.03 s) is loaded where a BLAS cap is first set
        from threadpoolctl import ThreadpoolController

        _STATE["controller"] = ThreadpoolController()
        _STATE["scanned"] = modules
    return _STATE["controller"]


def _release_control() -> None:
    """Let any thread set OpenBLAS's pool next.

    threadpoolctl (3.8 on) lets only one thread, the first to set a limit,
    change a process-wide (pthreads) OpenBLAS pool, and ignores the others
    silently; a Dask worker runs masilc in pool threads, and the block that
    restores the pools may close in another thread than the one that capped
    them.  This module counts its blocks process-wide under one lock, so it
    clears that claim around each change it makes.
    """
    import threadpoolctl   # start-up: threadpoolctl (~0.03 s) is loaded where a BLAS cap is first set

    clear = getattr(getattr(threadpoolctl, "OpenBLASController", None), "clear_controlling_thread", None)
    if clear is not None:
        clear(force=True)


def _enter(limit: int) -> None:
    with _LOCK:
        if _STATE["depth"] == 0:
            _STATE["limit"] = limit
            _STATE["limiters"] = []
        if _STATE["depth"] == 0 or _STATE["applied"] != len(sys.modules):
            controller = _controller()
            _release_control()
            _STATE["limiters"].append(controller.limit(limits=_STATE["limit"], user_api="blas"))
            _release_control()
            _STATE["applied"] = len(sys.modules)
        _STATE["depth"] += 1


def _exit() -> None:
    with _LOCK:
        _STATE["depth"] -= 1
        if _STATE["depth"] == 0:
            _release_control()
            for limiter in reversed(_STATE["limiters"]):
                limiter.restore_original_limits()
            _release_control()
            _STATE["limiters"] = []


@contextlib.contextmanager
def blas_threads(limit: int | None = -1):
    """Run the block (or, as a decorator, each call) with BLAS pools capped at ``limit`` threads.

    Parameters
    ----------
    limit : int or None
        Threads; -1 (default) takes :func:`blas_thread_cap`, None leaves the
        pools alone.  Inside an open block the outermost block's cap holds.
        Without threadpoolctl the block runs unchanged.
    """
    if limit == -1:
        limit = blas_thread_cap()
    if limit is None:
        yield
        return
    try:
        _enter(limit)
    except ImportError:  # pragma: no cover - threadpoolctl is a dependency
        yield
        return
    try:
        yield
    finally:
        _exit()
