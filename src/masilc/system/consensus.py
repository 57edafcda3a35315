"""The consensus error of eq. 3.12, one definition for any set of agents.

The paper defines agent j's consensus error from what agent j has::

    ξ_j(t+1) = Σ_i a_{j,i} (y_i(t+1) − y_j(t+1)) + s_j (y_d(t+1) − y_j(t+1))      (eq. 3.12)

:func:`consensus_sum` evaluates exactly this, term by term, in one fixed
floating-point order: for each receiver its links in the order given (by
convention senders ascending), each term ``a (y_i − y_j)`` added to the sum
of the ones before it, then the leader term ``s_j (y_d − y_j)``.  Every
operation is an element-wise IEEE multiplication, subtraction or addition,
so the rows of an (M, N) call are bit for bit the one-row calls an agent
makes on its own data: the centralised run (all M rows at once,
:func:`topology_consensus`) and a deployed agent (its row alone) compute the
same numbers.

y_d enters only the leader term: a row with s_j = 0 never reads the
reference, so an agent that does not see the leader never needs it.

Two paths sum the links, with the same operations in the same order and so
the same bits: numpy's (a pass per link slot over the rows, see
:func:`_by_slot`) and, with numba (``masilc[fast]``), a compiled one
(:mod:`masilc.system._consensus_numba`: each receiver's links in one pass,
the time loop innermost).  ``backend="auto"`` takes the compiled one for
sums of at least :data:`COMPILED_MIN_WORK` link-samples (a dense graph of
200 agents at N = 200 is 8·10⁶), where numpy's several passes per link
cost the most.

Algebraically ξ = P e with e = y_d − y (eq. 3.18).  The difference form
is as sound numerically: it vanishes exactly when every y_j equals y_d
(each difference is exactly 0), whatever the rounding of L's diagonal.
"""

from __future__ import annotations

import numpy as np

from masilc.errors import MasilcError
from masilc.system import _kernel

#: Up to this many runs of consecutive links per slot, slices instead of a gather and a scatter.
_MAX_RUNS = 16
#: Elements of a chunk of rows (floats): its terms stay in the cache while every slot is added.
_CHUNK = 1 << 16
#: Fewest link-samples (links x N) of a sum that ``backend="auto"`` gives to the compiled path.
COMPILED_MIN_WORK = 1 << 16
#: Fewest link-samples of a compiled sum shared among threads (below, one pass on one thread is
#: faster: a dense graph of 200 agents at N = 200 takes about 1.4 ms).
PARALLEL_MIN_WORK = 1 << 24
BACKENDS = ("auto", "numba", "numpy")

__all__ = ["consensus_sum", "topology_consensus", "apply_P", "COMPILED_MIN_WORK", "BACKENDS"]

def consensus_sum(own, receivers, senders, weights, sources, pinning, reference, *,
                  backend: str = "auto") -> np.ndarray:
    """ξ of R receivers from the trajectories on their links, eq. 3.12 term by term.

    ξ_r = Σ_{l: receivers[l] = r} weights[l] (sources[senders[l]] − own[r]) + pinning[r] (ref_r − own[r]),
    the sum over each receiver's links in the order given (starting from the
    first term; 0 for a receiver without links), then the leader term.

    Parameters
    ----------
    own : ndarray, shape (R, N)
        The receivers' own outputs y_j.
    receivers : ndarray of int, shape (L,)
        The receiver (row of ``own``) of each link, non-decreasing (links grouped by receiver).
    senders : ndarray of int, shape (L,)
        The row of ``sources`` that each link delivers.
    weights : ndarray, shape (L,)
        a_{j,i} of each link.
    sources : ndarray, shape (S, N)
        The trajectories the links deliver (the senders' outputs, or what is held for them).
    pinning : ndarray, shape (R,)
        s_j of each receiver (0: no leader term, the reference is not read for that row).
    reference : ndarray, shape (N,) or (R, N), or None
        y_d (one for all, or per receiver: what each one holds); None when no receiver is pinned.
    backend : {"auto", "numba", "numpy"}
        Which path sums the links (the same bits on both): "auto" takes the
        compiled one when numba can be imported and the sum has at least
        :data:`COMPILED_MIN_WORK` link-samples.

    Returns
    -------
    ndarray, shape (R, N)

    Raises
    ------
    MasilcError
        Mismatched sizes, links not grouped by receiver, a receiver or
        sender out of range, a pinned receiver without the reference, or an
        unknown backend (or "numba" without numba).
    """
    own = np.asarray(own, dtype=float)
    R, N = own.shape
    receivers = np.asarray(receivers, dtype=np.intp)
    senders = np.asarray(senders, dtype=np.intp)
    weights = np.asarray(weights, dtype=float)
    pinning = np.asarray(pinning, dtype=float)
    L = receivers.size
    if senders.shape != (L,) or weights.shape != (L,) or pinning.shape != (R,):
        raise MasilcError(f"consensus: {L} receivers, {senders.size} senders, {weights.size} weights "
                          f"and {pinning.size} pinnings for {R} rows")
    if L and np.any(receivers[1:] < receivers[:-1]):
        raise MasilcError("consensus: the links must be grouped by receiver (receivers non-decreasing)")
    sources = np.asarray(sources, dtype=float)
    if sources.ndim != 2 or sources.shape[1] != N:
        raise MasilcError(f"consensus: the links' trajectories have shape {sources.shape}, expected (S, {N})")
    if L and (receivers[0] < 0 or receivers[-1] >= R):
        raise MasilcError(f"consensus: a link's receiver is out of range 0..{R - 1}")
    if L and (senders.min() < 0 or senders.max() >= sources.shape[0]):
        raise MasilcError(f"consensus: a link's sender is out of range 0..{sources.shape[0] - 1}")
    if backend not in BACKENDS:
        raise MasilcError(f"consensus: backend: expected one of {', '.join(BACKENDS)}, got {backend!r}")
    if backend == "numba" and not _kernel.available():
        raise MasilcError("consensus: backend 'numba' needs numba (pip install 'masilc[fast]')")
    if backend == "numba" or (backend == "auto" and L * N >= COMPILED_MIN_WORK and _kernel.available()):
        xi = _compiled(own, receivers, senders, weights, sources)
    else:
        xi = _by_slot(own, receivers, senders, weights, sources)
    pinned = np.flatnonzero(pinning)
    if pinned.size:
        if reference is None:
            raise MasilcError("consensus: a pinned receiver needs the reference y_d")
        ref = np.asarray(reference, dtype=float)
        ref = ref[pinned] if ref.ndim == 2 else ref[None, :]
        xi[pinned] += pinning[pinned, None] * (ref - own[pinned])
    return xi


def _compiled(own, receivers, senders, weights, sources) -> np.ndarray:
    """The link sums of :func:`_by_slot`, by the compiled kernel (the same operations per element)."""
    from masilc.system import _consensus_numba   # start-up: numba is imported only for a sum that uses it

    R, N = own.shape
    xi = np.empty((R, N))
    if R == 0 or N == 0:
        return np.zeros((R, N))
    starts = np.searchsorted(receivers, np.arange(R + 1), side="left").astype(np.intp)
    args = (np.ascontiguousarray(own), starts, np.ascontiguousarray(senders), np.ascontiguousarray(weights),
            np.ascontiguousarray(sources), xi)
    threads = _kernel.usable_threads()
    if threads > 1 and R > 1 and receivers.size * N >= PARALLEL_MIN_WORK:
        import numba   # optional: the fast extra (already imported by the kernel module)

        numba.set_num_threads(threads)
        _consensus_numba.parallel(*args)
    else:
        _consensus_numba.serial(*args)
    return xi


def _by_slot(own, receivers, senders, weights, sources) -> np.ndarray:
    """Any numbers of links per receiver: the p-th link of every receiver that has one, p = 0, 1, ...

    Rows are taken in chunks that stay in the cache, every slot of a chunk
    before the next chunk (each element's operations stay in their order).
    """
    R, N = own.shape
    xi = np.zeros((R, N))
    L = receivers.size
    if not L:
        return xi
    slot = np.arange(L) - np.searchsorted(receivers, receivers, side="left")
    order = np.argsort(slot, kind="stable")
    plan = []        # per slot: its runs of consecutive receivers fed by consecutive senders, or its links
    start = 0
    for end in np.cumsum(np.bincount(slot)):
        links = order[start:end]           # receivers ascending, one link each
        start = end
        rows, froms = receivers[links], senders[links]
        # runs of consecutive receivers fed by consecutive senders (a chain, a ring, a band) or by one sender
        # (a hub, a dense graph): slices and broadcasts, no gather
        d_rows, d_froms = np.diff(rows), np.diff(froms)
        cut = np.flatnonzero((d_rows != 1) | ((d_froms != 1) & (d_froms != 0))
                             | np.r_[False, d_froms[1:] != d_froms[:-1]]) + 1
        if cut.size == 0 or (cut.size < _MAX_RUNS and links.size * own.shape[1] > _CHUNK):   # else one gather is cheaper
            runs = []
            for a, b in zip(np.r_[0, cut], np.r_[cut, links.size]):
                same = b - a > 1 and froms[a + 1] == froms[a]
                runs.append((int(rows[a]), int(rows[b - 1]) + 1, int(froms[a]), same, weights[links[a:b], None]))
            plan.append(runs)
        else:
            plan.append((rows, froms, weights[links, None]))
    chunk = max(1, _CHUNK // max(N, 1))
    scratch = np.empty((min(chunk, R), N))   # one buffer for every term: no allocation in the loop
    for c0 in range(0, R, chunk):
        c1 = min(R, c0 + chunk)
        for p, step in enumerate(plan):
            if isinstance(step, list):
                for r0, r1, f0, same, w in step:
                    a, b = max(r0, c0), min(r1, c1)
                    if a >= b:
                        continue
                    r = slice(a, b)
                    f = slice(f0, f0 + 1) if same else slice(f0 + a - r0, f0 + b - r0)
                    if p == 0:             # the first term of each row is the start of its sum
                        np.subtract(sources[f], own[r], out=xi[r])
                        np.multiply(xi[r], w[a - r0:b - r0], out=xi[r])
                    else:
                        term = scratch[:b - a]
                        np.subtract(sources[f], own[r], out=term)
                        np.multiply(term, w[a - r0:b - r0], out=term)
                        xi[r] += term
            else:
                rows, froms, w = step
                a, b = np.searchsorted(rows, (c0, c1))
                if a >= b:
                    continue
                rr = rows[a:b]
                if int(rr[-1]) - int(rr[0]) + 1 == rr.size:    # consecutive rows: a view, not a gather
                    rr = slice(int(rr[0]), int(rr[-1]) + 1)
                term = scratch[:b - a]
                np.take(sources, froms[a:b], axis=0, mode="clip", out=term)
                np.subtract(term, own[rr], out=term)
                np.multiply(term, w[a:b], out=term)
                if p == 0:
                    xi[rr] = term
                else:
                    xi[rr] += term
    return xi


def topology_consensus(outputs, reference, topology, *, backend: str = "auto") -> np.ndarray:
    """ξ of every agent, eq. 3.12, ``(M, N)``: :func:`consensus_sum` over every link of ``topology``.

    Parameters
    ----------
    outputs : ndarray, shape (M, N)
    reference : ndarray, shape (N,)
        y_d(t), t = 1..N (read for the pinned agents only).
    topology : Topology
    backend : {"auto", "numba", "numpy"}
        As :func:`consensus_sum` (the same bits on both).
    """
    y = np.asarray(outputs, dtype=float)
    receivers, senders, weights = topology.links()
    return consensus_sum(y, receivers, senders, weights, y, topology.pinning, reference, backend=backend)


def apply_P(x, topology, *, backend: str = "auto") -> np.ndarray:
    """P x ``(M, N)`` for x ``(M, N)``, in the order of eq. 3.12: Σ_i a_{j,i} (x_j − x_i) + s_j x_j.

    (P x)_j = −ξ_j(outputs x, reference 0), so a prediction P Ĝ Δu (eq. 3.18)
    is summed as an agent sums its consensus error.
    """
    x = np.asarray(x, dtype=float)
    receivers, senders, weights = topology.links()
    return -consensus_sum(x, receivers, senders, weights, x, topology.pinning, np.zeros(x.shape[1]),
                          backend=backend)
