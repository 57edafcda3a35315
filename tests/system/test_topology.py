"""The leader-follower graph: L, S, P, orientation, Assumption 1, ρ (Section 2.1, eq. 3.12)."""

import networkx as nx
import numpy as np
import pytest

import masilc.system.topology as topology_mod
from masilc import AssumptionError, Topology, agent_consensus_error, consensus_error


def test_paper_rho_and_spectral_radius(ex1):
    topo = ex1.topology
    assert round(topo.rho, 4) == 0.9428
    assert round(topo.spectral_radius, 3) == 0.886
    I_P = np.eye(4) - (ex1.L + np.diag(ex1.S))
    # second path: largest singular value from the eigenvalues of (I-P)^T (I-P)
    assert topo.rho == pytest.approx(np.sqrt(np.max(np.linalg.eigvalsh(I_P.T @ I_P))), rel=1e-12)
    np.testing.assert_array_equal(topo.P, ex1.L + np.diag(ex1.S))
    np.testing.assert_array_equal(topo.laplacian, ex1.L)
    np.testing.assert_array_equal(topo.pinning, ex1.S)


def test_large_size_paths_agree(ex1, monkeypatch):
    """The sparse svds/eigs paths used for M > DENSE_LIMIT give the dense numbers."""
    dense = (ex1.topology.rho, ex1.topology.spectral_radius)
    monkeypatch.setattr(topology_mod, "DENSE_LIMIT", 1)
    topo = Topology(ex1.L, ex1.S)
    assert topo.rho == pytest.approx(dense[0], rel=1e-10)
    assert topo.spectral_radius == pytest.approx(dense[1], rel=1e-10)


def _paper_adjacency():
    # row j: weights a_{j,i} with which agent j receives agent i's output
    return np.array([
        [0.0, 0.4, 0.0, 0.0],
        [0.2, 0.0, 0.5, 0.0],
        [0.0, 0.2, 0.0, 0.5],
        [0.0, 0.0, 0.2, 0.0],
    ])


def test_from_adjacency_gives_paper_L(ex1):
    topo = Topology.from_adjacency(_paper_adjacency(), ex1.S)
    np.testing.assert_allclose(topo.laplacian, ex1.L, atol=1e-15)
    np.testing.assert_allclose(topo.adjacency, _paper_adjacency(), atol=1e-15)


def test_from_networkx_edge_u_to_v_means_v_receives(ex1):
    adj = _paper_adjacency()
    g = nx.DiGraph()
    g.add_nodes_from(["a1", "a2", "a3", "a4"])
    names = ["a1", "a2", "a3", "a4"]
    for j in range(4):          # receiver
        for i in range(4):      # sender
            if adj[j, i]:
                g.add_edge(names[i], names[j], weight=adj[j, i])
    topo = Topology.from_networkx(g, ex1.S)
    np.testing.assert_allclose(topo.laplacian, ex1.L, atol=1e-15)
    # pinning given as a dict node -> s
    topo2 = Topology.from_networkx(g, {"a1": 0.2, "a4": 0.2})
    np.testing.assert_allclose(topo2.P, ex1.P, atol=1e-15)
    # a different nodelist permutes the agents
    perm = ["a4", "a3", "a2", "a1"]
    topo3 = Topology.from_networkx(g, {"a1": 0.2, "a4": 0.2}, nodelist=perm)
    idx = [3, 2, 1, 0]
    np.testing.assert_allclose(topo3.laplacian, ex1.L[np.ix_(idx, idx)], atol=1e-15)


def test_undirected_networkx_graph_is_symmetric():
    g = nx.path_graph(3)
    topo = Topology.from_networkx(g, [1.0, 0.0, 0.0])
    np.testing.assert_allclose(topo.laplacian, [[1, -1, 0], [-1, 2, -1], [0, -1, 1]])


def test_neighbours_are_the_receiving_row(ex1):
    topo = ex1.topology
    adj = _paper_adjacency()
    for j in range(4):
        idx, w = topo.neighbours(j)
        got = dict(zip(idx.tolist(), w.tolist()))
        want = {i: adj[j, i] for i in range(4) if adj[j, i] != 0}
        assert got.keys() == want.keys()
        for i in want:
            assert got[i] == pytest.approx(want[i], abs=1e-15)


def _xi_double_loop(y, yd, adj, s):
    """Eq. 3.12 written out: ξ_j(t+1) = Σ_i a_{j,i} (y_i - y_j) + s_j (y_d - y_j)."""
    M, N = y.shape
    xi = np.zeros((M, N))
    for j in range(M):
        for t in range(N):
            acc = 0.0
            for i in range(M):
                acc += adj[j, i] * (y[i, t] - y[j, t])
            xi[j, t] = acc + s[j] * (yd[t] - y[j, t])
    return xi


def test_consensus_error_is_P_e_and_eq_3_12(ex1):
    rng = np.random.default_rng(0)
    y = rng.normal(size=(4, ex1.N))
    yd = ex1.reference
    xi = consensus_error(y, yd, ex1.topology)
    np.testing.assert_allclose(xi, ex1.P @ (yd[None, :] - y), rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(xi, _xi_double_loop(y, yd, _paper_adjacency(), ex1.S), rtol=1e-12, atol=1e-14)
    # the per-agent function (hardware path) gives the same
    for j in range(4):
        idx, w = ex1.topology.neighbours(j)
        xj = agent_consensus_error(y[j], y[idx], w, ex1.topology.pinning[j], yd)
        np.testing.assert_allclose(xj, xi[j], rtol=1e-12, atol=1e-14)


def test_consensus_error_random_weighted_graph():
    rng = np.random.default_rng(8)
    M, N = 6, 7
    adj = rng.uniform(0, 1, (M, M)) * (rng.uniform(size=(M, M)) < 0.5)
    np.fill_diagonal(adj, 0)
    adj[np.arange(1, M), np.arange(M - 1)] += 0.3  # chain 1 -> 2 -> ... so all are reachable
    s = np.zeros(M)
    s[0] = 0.7
    topo = Topology.from_adjacency(adj, s)
    y = rng.normal(size=(M, N))
    yd = rng.normal(size=N)
    np.testing.assert_allclose(consensus_error(y, yd, topo), _xi_double_loop(y, yd, adj, s), rtol=1e-12, atol=1e-13)


def test_unreachable_agents_are_named():
    # 1 <-> 2 connected and pinned; 3 and 4 only talk to each other
    L = np.array([[0.5, -0.5, 0, 0], [-0.5, 0.5, 0, 0], [0, 0, 1.0, -1.0], [0, 0, -1.0, 1.0]])
    with pytest.raises(AssumptionError, match=r"agent\(s\) 3, 4"):
        Topology(L, [0.3, 0, 0, 0])
    # opt-out keeps the object and reports the agents
    topo = Topology(L, [0.3, 0, 0, 0], check_reachable=False)
    assert topo.unreachable() == [2, 3]
    # no pinned agent at all: everyone is unreachable
    with pytest.raises(AssumptionError, match=r"agent\(s\) 1, 2, 3, 4"):
        Topology(L, [0, 0, 0, 0])


def test_direction_matters():
    """Agent 2 only SENDS to the pinned agent 1 and receives nothing: unreachable."""
    g = nx.DiGraph()
    g.add_nodes_from([1, 2])
    g.add_edge(2, 1, weight=0.5)   # 1 receives 2's output
    with pytest.raises(AssumptionError, match=r"agent\(s\) 2\b"):
        Topology.from_networkx(g, [1.0, 0.0])
    with pytest.raises(AssumptionError, match=r"agent\(s\) 2\b"):
        Topology.from_adjacency([[0.0, 0.5], [0.0, 0.0]], [1.0, 0.0])
    # reversing the edge (2 receives 1's output) makes agent 2 reachable
    h = nx.DiGraph()
    h.add_nodes_from([1, 2])
    h.add_edge(1, 2, weight=0.5)
    topo = Topology.from_networkx(h, [1.0, 0.0])
    np.testing.assert_allclose(topo.laplacian, [[0.0, 0.0], [-0.5, 0.5]])
    assert topo.unreachable() == []


def test_reachability_through_a_chain():
    # leader -> 1 -> 2 -> 3 (directed)
    adj = np.array([[0, 0, 0], [1.0, 0, 0], [0, 1.0, 0]])
    assert Topology.from_adjacency(adj, [1.0, 0, 0]).unreachable() == []
    # pin agent 3 instead: 1 and 2 cannot be reached (edges only go forward)
    with pytest.raises(AssumptionError, match=r"agent\(s\) 1, 2 "):
        Topology.from_adjacency(adj, [0, 0, 1.0])
