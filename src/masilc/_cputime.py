"""CPU seconds spent in named parts of a run ("design", "trials"), counted per thread.

A run records in its ``summary.json`` how its CPU time divides: the
design (law ``auto``'s choice and every re-choice,
:func:`masilc.tuning.recommendation.recommend`), the plant trials, and
the rest (learning updates, supervision, analysis).  The code of a part
runs inside ``with counting("design"):``; the runner reads
:func:`spent` before and after.  The clock is :func:`time.process_time`
(the CPU time of the process: BLAS threads included, a loaded machine's
waiting excluded), and the totals are kept per thread, so that runs in
other threads of the same process (a sweep's workers) keep their own
totals; while two runs compute at the same moment in one process, each
part's figure also holds the other's CPU time.  A part entered again
inside itself (a recommendation inside a re-choice) is counted once.
"""

from __future__ import annotations

import threading
import time
from contextlib import contextmanager

__all__ = ["counting", "spent"]

_local = threading.local()


def _totals() -> dict:
    totals = getattr(_local, "totals", None)
    if totals is None:
        totals = _local.totals = {}
        _local.open = set()
    return totals


@contextmanager
def counting(part: str):
    """Add the CPU seconds of the block to ``part``'s total in this thread (once when nested)."""
    totals = _totals()
    if part in _local.open:
        yield
        return
    _local.open.add(part)
    started = time.process_time()
    try:
        yield
    finally:
        totals[part] = totals.get(part, 0.0) + (time.process_time() - started)
        _local.open.discard(part)


def spent(part: str) -> float:
    """CPU seconds counted for ``part`` in this thread so far."""
    return _totals().get(part, 0.0)
