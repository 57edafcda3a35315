"""The compiled sum of eq. 3.12 gives numpy's bits: the same operations per element in the same order, on dense,
sparse and irregular graphs, and the numpy path is what runs without numba."""

from __future__ import annotations

import numpy as np
import pytest

from masilc.errors import MasilcError
from masilc.system import consensus
from masilc.system.consensus import apply_P, consensus_sum, topology_consensus
from masilc.system.topology import Topology


def _by_hand(own, receivers, senders, weights, sources, pinning, reference):
    """Eq. 3.12 with Python floats: each receiver's links in the order given, then the leader term."""
    R, N = own.shape
    out = np.zeros((R, N))
    ref = None if reference is None else np.broadcast_to(reference, (R, N))
    for r in range(R):
        links = [p for p in range(len(receivers)) if receivers[p] == r]
        for t in range(N):
            acc = None
            for p in links:
                term = (float(sources[senders[p], t]) - float(own[r, t])) * float(weights[p])
                acc = term if acc is None else acc + term
            acc = 0.0 if acc is None else acc
            if pinning[r] != 0:
                acc = acc + float(pinning[r]) * (float(ref[r, t]) - float(own[r, t]))
            out[r, t] = acc
    return out


def _case(rng, R, S, N, density):
    """Random links grouped by receiver (senders in any order, repeated senders allowed), some rows without."""
    receivers, senders = [], []
    for r in range(R):
        k = rng.binomial(S, density)
        receivers += [r] * k
        senders += list(rng.integers(0, S, size=k))
    weights = rng.uniform(0.05, 1.5, size=len(receivers))
    pinning = np.where(rng.random(R) < 0.4, rng.uniform(0.1, 1.0, R), 0.0)
    sources = rng.normal(size=(S, N)) * 10.0 ** rng.integers(-3, 4, size=(S, 1))
    own = rng.normal(size=(R, N))
    return own, np.array(receivers, dtype=np.intp), np.array(senders, dtype=np.intp), weights, sources, pinning


@pytest.mark.parametrize("R,S,N,density", [(1, 1, 1, 1.0), (5, 5, 7, 0.6), (9, 4, 33, 0.9), (12, 30, 5, 0.2),
                                           (25, 25, 64, 1.0), (6, 6, 3, 0.0)])
def test_compiled_sum_is_numpy_sum_bit_for_bit(R, S, N, density):
    rng = np.random.default_rng(R * 1000 + N)
    own, rec, snd, w, src, pin = _case(rng, R, S, N, density)
    for ref in (rng.normal(size=N), rng.normal(size=(R, N))):
        fast = consensus_sum(own, rec, snd, w, src, pin, ref, backend="numba")
        slow = consensus_sum(own, rec, snd, w, src, pin, ref, backend="numpy")
        assert fast.tobytes() == slow.tobytes()
        if R * N <= 400:
            assert fast.tobytes() == _by_hand(own, rec, snd, w, src, pin, ref).tobytes()


def test_dense_and_ring_graphs_agree_on_both_paths():
    """The two shapes the numpy path treats most differently (broadcast runs and slices), large enough for
    backend "auto" to take the compiled path."""
    rng = np.random.default_rng(4)
    M, N = 60, 1200
    adj = rng.uniform(0.1, 1.0, (M, M))
    np.fill_diagonal(adj, 0.0)
    pin = np.zeros(M)
    pin[[0, 7]] = [0.5, 0.25]
    ring = np.zeros((M, M))
    ring[np.arange(M), np.arange(M) - 1] = 0.5
    y, yd = rng.normal(size=(M, N)), rng.normal(size=N)
    for a in (adj, ring):
        topo = Topology.from_adjacency(a, pin, check_reachable=False)
        assert topo.links()[0].size * N >= consensus.COMPILED_MIN_WORK
        auto = topology_consensus(y, yd, topo)
        assert auto.tobytes() == topology_consensus(y, yd, topo, backend="numpy").tobytes()
        assert auto.tobytes() == topology_consensus(y, yd, topo, backend="numba").tobytes()
        assert apply_P(y, topo, backend="numba").tobytes() == apply_P(y, topo, backend="numpy").tobytes()
        np.testing.assert_allclose(auto, topo.P @ (yd[None] - y), rtol=1e-11, atol=1e-11)


def test_without_numba_the_numpy_path_runs(monkeypatch):
    rng = np.random.default_rng(5)
    own, rec, snd, w, src, pin = _case(rng, 40, 40, 2000, 0.8)
    ref = rng.normal(size=2000)
    expected = consensus_sum(own, rec, snd, w, src, pin, ref, backend="numpy")
    monkeypatch.setattr(consensus._kernel, "available", lambda: False)
    monkeypatch.setattr(consensus, "_compiled", None)    # calling it would fail: auto must not reach it
    assert consensus_sum(own, rec, snd, w, src, pin, ref).tobytes() == expected.tobytes()
    with pytest.raises(MasilcError, match="needs numba"):
        consensus_sum(own, rec, snd, w, src, pin, ref, backend="numba")


def test_bad_links_and_backend_are_refused():
    y = np.ones((2, 3))
    with pytest.raises(MasilcError, match="sender is out of range"):
        consensus_sum(y, [0], [2], [0.5], y, [0.0, 0.0], None, backend="numba")
    with pytest.raises(MasilcError, match="receiver is out of range"):
        consensus_sum(y, [0, 2], [1, 0], [0.5, 0.5], y, [0.0, 0.0], None)
    with pytest.raises(MasilcError, match=r"trajectories have shape \(2, 4\)"):
        consensus_sum(y, [0], [1], [0.5], np.ones((2, 4)), [0.0, 0.0], None)
    with pytest.raises(MasilcError, match="backend: expected one of auto, numba, numpy"):
        consensus_sum(y, [0], [1], [0.5], y, [0.0, 0.0], None, backend="fast")
