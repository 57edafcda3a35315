"""What a choice computes from the model alone, computed once per model: a memo keyed by the operands' bytes.

``auto`` chooses again during a run on the model re-centred at a measured
trial (a validation's re-choice, a drift's: the same Ĝ_j and graph, another
base), and ``masilc check --predict`` repeats the run on stand-in plants,
each with its own re-choices on that model.  Part of every choice depends
on Ĝ, P and a law's parameters alone, not on the base output or the input
it starts from: a linear law's K_j (built at γ = 1,
:class:`~masilc.laws.linear.LinearLaw`), the polynomial law's period rate
ρ(Φ)^(1/p) (:func:`~masilc.analysis.convergence.periodic_rate`), the
heavy-ball recursion's rate (:func:`~masilc.analysis.convergence.momentum_rate`).
:func:`remembered` returns what an earlier call computed from operands of
the same bytes (the same object: the same numbers), else computes and
keeps it.

The key holds a digest (BLAKE2b) of every array operand's dtype, shape and
bytes, so a model identified anew, or any other operand, is a new key.
Each thread keeps its own memo (a sweep's workers do not share one), of
at most :data:`MEMO_BYTES` of arrays, the least recently used dropped
first.
"""

from __future__ import annotations

import hashlib
import threading
from collections import OrderedDict

import numpy as np

__all__ = ["digest", "remembered", "forget", "MEMO_BYTES"]

#: The arrays one thread's memo holds at most (bytes).
MEMO_BYTES = 32 * 2**20

_local = threading.local()


def digest(*operands) -> bytes:
    """A digest of the operands: arrays by dtype, shape and bytes, anything else by its repr."""
    h = hashlib.blake2b(digest_size=20)
    for x in operands:
        if isinstance(x, np.ndarray):
            h.update(f"{x.dtype.str}{x.shape}".encode())
            h.update(np.ascontiguousarray(x).data)
        else:
            h.update(repr(x).encode())
        h.update(b"|")
    return h.digest()


def _memo() -> OrderedDict:
    memo = getattr(_local, "memo", None)
    if memo is None:
        memo = _local.memo = OrderedDict()
        _local.held = 0
    return memo


def _nbytes(value) -> int:
    if isinstance(value, np.ndarray):
        return value.nbytes
    arrays = getattr(value, "__dict__", None) or {}
    return sum(v.nbytes for v in arrays.values() if isinstance(v, np.ndarray))


def remembered(key, compute):
    """``compute()``, or what it returned for the same ``key`` in this thread (see the module doc)."""
    memo = _memo()
    if key in memo:
        memo.move_to_end(key)
        return memo[key][0]
    value = compute()
    size = _nbytes(value)
    if size <= MEMO_BYTES:
        memo[key] = (value, size)
        _local.held += size
        while _local.held > MEMO_BYTES:
            _, (_, dropped) = memo.popitem(last=False)
            _local.held -= dropped
    return value


def forget() -> None:
    """Empty this thread's memo."""
    _memo().clear()
    _local.held = 0
