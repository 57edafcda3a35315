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

Algebraically ξ = P e with e = y_d − y (eq. 3.18).  The difference form
is as sound numerically: it vanishes exactly when every y_j equals y_d
(each difference is exactly 0), whatever the rounding of L's diagonal.
"""

from __future__ import annotations

import numpy as np

from masilc.errors import MasilcError

#: Up to this many runs of consecutive links per slot, slices instead of a gather and a scatter.
_MAX_RUNS = 16
#: Elements of a chunk of rows (floats): its terms stay in the cache while every slot is added.
_CHUNK = 1 << 16

__all__ = ["consensus_sum", "topology_consensus", "apply_P"]

def consensus_sum(own, receivers, senders, weights, sources, pinning, reference) -> np.ndarray:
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

    Returns
    -------
    ndarray, shape (R, N)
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
    xi = _by_slot(own, receivers, senders, weights, sources)
    pinned = np.flatnonzero(pinning)
    if pinned.size:
        if reference is None:
            raise MasilcError("consensus: a pinned receiver needs the reference y_d")
        ref = np.asarray(reference, dtype=float)
        ref = ref[pinned] if ref.ndim == 2 else ref[None, :]
        xi[pinned] += pinning[pinned, None] * (ref - own[pinned])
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


def topology_consensus(outputs, reference, topology) -> np.ndarray:
    """ξ of every agent, eq. 3.12, ``(M, N)``: :func:`consensus_sum` over every link of ``topology``.

    Parameters
    ----------
    outputs : ndarray, shape (M, N)
    reference : ndarray, shape (N,)
        y_d(t), t = 1..N (read for the pinned agents only).
    topology : Topology
    """
    y = np.asarray(outputs, dtype=float)
    receivers, senders, weights = topology.links()
    return consensus_sum(y, receivers, senders, weights, y, topology.pinning, reference)


def apply_P(x, topology) -> np.ndarray:
    """P x ``(M, N)`` for x ``(M, N)``, in the order of eq. 3.12: Σ_i a_{j,i} (x_j − x_i) + s_j x_j.

    (P x)_j = −ξ_j(outputs x, reference 0), so a prediction P Ĝ Δu (eq. 3.18)
    is summed as an agent sums its consensus error.
    """
    x = np.asarray(x, dtype=float)
    receivers, senders, weights = topology.links()
    return -consensus_sum(x, receivers, senders, weights, x, topology.pinning, np.zeros(x.shape[1]))
