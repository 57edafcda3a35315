"""Eq. 3.12 as one function for any set of agents: every row of the centralised ξ is the row an agent computes
alone, bit for bit, and an agent that does not see the leader never reads y_d."""

from __future__ import annotations

import numpy as np
import pytest

from masilc.errors import MasilcError
from masilc.laws.reciprocal import agent_consensus_error, consensus_error
from masilc.system.consensus import apply_P, consensus_sum
from masilc.system.network import FaultyNetwork, PerfectNetwork, Switching
from masilc.system.topology import Topology


def _eq_3_12_by_hand(y, yd, topology):
    """ξ_j(t) = Σ_i a_ji (y_i(t) − y_j(t)) + s_j (y_d(t) − y_j(t)) with Python floats, senders ascending."""
    A, s = topology.adjacency, topology.pinning
    M, N = y.shape
    out = np.zeros((M, N))
    for j in range(M):
        for t in range(N):
            acc = 0.0
            for i in range(M):
                if A[j, i] != 0:
                    acc = acc + float(A[j, i]) * (float(y[i, t]) - float(y[j, t]))
            if s[j] != 0:
                acc = acc + float(s[j]) * (float(yd[t]) - float(y[j, t]))
            out[j, t] = acc
    return out


def _random_topology(rng, M, p=0.4):
    adj = np.where(rng.random((M, M)) < p, rng.uniform(0.1, 1.0, (M, M)), 0.0)
    np.fill_diagonal(adj, 0.0)
    s = np.where(rng.random(M) < 0.4, rng.uniform(0.1, 1.0, M), 0.0)
    s[0] = 0.7
    return Topology.from_adjacency(adj, s, check_reachable=False)


def test_every_row_is_eq_3_12_summed_as_written_and_is_P_e():
    rng = np.random.default_rng(1)
    for M in (1, 4, 9):
        topo = _random_topology(rng, M)
        y, yd = rng.normal(size=(M, 7)), rng.normal(size=7)
        xi = consensus_error(y, yd, topo)
        assert np.array_equal(xi, _eq_3_12_by_hand(y, yd, topo))
        np.testing.assert_allclose(xi, topo.P @ (yd[None] - y), rtol=1e-12, atol=1e-13)
        np.testing.assert_allclose(apply_P(y, topo), topo.P @ y, rtol=1e-12, atol=1e-13)
        for j in range(M):      # one agent alone: its neighbours' outputs, y_d only if it is pinned
            idx, w = topo.neighbours(j)
            ref = yd if topo.pinning[j] > 0 else None
            assert np.array_equal(agent_consensus_error(y[j], y[idx], w, topo.pinning[j], ref), xi[j])


def test_an_unpinned_row_never_reads_the_reference():
    topo = Topology([[0.0, 0.0], [-0.5, 0.5]], [0.8, 0.0])
    y = np.array([[1.0, 2.0], [0.5, 0.25]])
    xi = consensus_sum(y[1:], [0], [0], [0.5], y[:1], [0.0], None)
    assert np.array_equal(xi[0], 0.5 * (y[0] - y[1]))
    with pytest.raises(MasilcError, match="needs the reference"):
        consensus_sum(y, [1], [0], [0.5], y, [0.8, 0.0], None)
    with pytest.raises(MasilcError, match="grouped by receiver"):
        consensus_sum(y, [1, 0], [0, 1], [0.5, 0.5], y, [0.0, 0.0], None)
    net = FaultyNetwork(topo, seed=0)
    with pytest.raises(MasilcError, match="needs the reference"):
        net.consensus(0, y, None, rows=[0])
    assert np.array_equal(PerfectNetwork(topo).consensus(0, y, np.ones(2))[0], consensus_error(y, np.ones(2), topo))


@pytest.mark.parametrize("kind", ["static", "switching", "hold", "drop", "renormalise", "delay"])
def test_an_agents_row_of_a_faulty_network_is_the_centralised_row(kind):
    """Each agent keeps its own network model and sees only its own and its in-neighbours' outputs (the other
    rows NaN) and y_d only if pinned; over many iterations its ξ_j is row j of the all-agents model, bit for bit."""
    rng = np.random.default_rng(7)
    M, N = 6, 5
    graphs = [_random_topology(rng, M, 0.5) for _ in range(2)]
    args = dict(seed=3)
    graph = graphs[0]
    if kind == "switching":
        graph = Switching(graphs, "random", probabilities=[0.5, 0.5])
    elif kind in ("hold", "drop", "renormalise"):
        args.update(packet_loss=0.3, policy="drop" if kind == "drop" else "hold", renormalise=kind == "renormalise",
                    dropout=0.1)
    elif kind == "delay":
        args.update(packet_loss=0.2, delay=1)
    whole = FaultyNetwork(graph, **args)
    agents = [FaultyNetwork(graph, **args) for _ in range(M)]
    rows, cols = whole.links
    pinned = np.max([g.pinning for g in whole.graphs], axis=0) > 0
    lossy = 0
    for k in range(12):
        y, yd = rng.normal(size=(M, N)), rng.normal(size=N)
        xi, record = whole.consensus(k, y, yd)
        lossy += bool(record["lost"] or record["dropped"])
        for j in range(M):
            seen = np.full_like(y, np.nan)
            mine = [j, *cols[rows == j]]
            seen[mine] = y[mine]
            got, _ = agents[j].consensus(k, seen, yd if pinned[j] else None, rows=[j])
            assert np.all(np.isfinite(got[j])) and np.array_equal(got[j], xi[j]), (k, j)
    if kind not in ("static", "switching"):
        assert lossy >= 3     # the faults really happened


def test_ten_thousand_agents_sparse_rows():
    M, N = 10_000, 50
    import scipy.sparse as sp

    rng = np.random.default_rng(0)
    adj = sp.csr_array((np.full(M - 1, 0.5), (np.arange(1, M), np.arange(M - 1))), shape=(M, M))
    s = np.zeros(M)
    s[0] = 0.5
    topo = Topology.from_adjacency(adj, s)
    y, yd = rng.normal(size=(M, N)), rng.normal(size=N)
    xi = consensus_error(y, yd, topo)
    np.testing.assert_allclose(xi, topo.P_sparse @ (yd[None] - y), rtol=1e-12, atol=1e-13)
    for j in (0, 1, 5000, M - 1):
        idx, w = topo.neighbours(j)
        assert np.array_equal(agent_consensus_error(y[j], y[idx], w, s[j], yd if s[j] else None), xi[j])
