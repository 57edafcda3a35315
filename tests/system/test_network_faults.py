"""Communication faults: what each agent receives (packet loss, switching, dropout, delays).

The reference implementation below is written from eq. 3.12 and the stated
semantics of each policy, one agent and one link at a time, independently
of the vectorised code in masilc.system.network; only the random events of
an iteration (FaultyNetwork.draw) are shared.
"""

import numpy as np
import pytest

from masilc import AssumptionError, MasilcError, Topology
from masilc.laws.reciprocal import agent_consensus_error, consensus_error
from masilc.system.network import FaultyNetwork, PerfectNetwork, Switching

from conftest import EX1_L, EX1_S


def ex1_topology():
    return Topology(EX1_L, EX1_S)


def cut_topology():
    """Example 1's graph with agent 4 no longer receiving agent 3."""
    L = EX1_L.copy()
    L[3] = [0.0, 0.0, 0.0, 0.0]
    return Topology(L, EX1_S)


def reference_xi(net, draws, outputs, ref):
    """ξ_k for k = 0..K by eq. 3.12 over what was received, link by link (hold/drop, renormalise, dropout, delay)."""
    M = outputs.shape[1]
    last = {}       # (j, i) -> last trajectory j received from i
    last_ref = {}   # j -> last y_d received
    out = []
    for k, ev in enumerate(draws):
        topo = net.graphs[ev["graph"]]
        A = topo.adjacency
        s = topo.pinning
        link_fail = {}
        rows, cols = np.nonzero(sum(np.abs(g.adjacency) for g in net.graphs))
        for l, (j, i) in enumerate(zip(rows, cols)):
            link_fail[(j, i)] = ev["link_fail"][l]
        xi = np.zeros(outputs.shape[1:])
        for j in range(M):
            if ev["dropped"][j]:
                continue
            terms, weights = [], []
            for i in range(M):
                if A[j, i] == 0:
                    continue
                d = int(net.delay[j, i])
                arrived = k - d >= 0 and not draws[k - d]["dropped"][i] and not link_fail[(j, i)]
                if arrived:
                    last[(j, i)] = outputs[k - d, i]
                    terms.append(outputs[k - d, i]); weights.append(A[j, i])
                elif net.policy == "hold" and (j, i) in last:
                    terms.append(last[(j, i)]); weights.append(A[j, i])
            pin, r = 0.0, ref
            if s[j] > 0:
                if not ev["leader_fail"][j]:
                    last_ref[j] = ref
                    pin = s[j]
                elif net.policy == "hold" and j in last_ref:
                    pin, r = s[j], last_ref[j]
            c = 1.0
            if net.renormalise:
                present = sum(weights) + pin
                c = (A[j].sum() + s[j]) / present if present > 0 else 0.0
            yj = outputs[k, j]
            xi[j] = sum(c * w * (z - yj) for w, z in zip(weights, terms)) + c * pin * (r - yj)
        out.append(xi)
    return np.array(out)


FAULTS = [
    dict(packet_loss=0.3),
    dict(packet_loss=0.3, policy="drop"),
    dict(packet_loss=0.4, policy="drop", renormalise=True),
    dict(packet_loss=0.4, policy="hold", renormalise=True),
    dict(packet_loss=0.2, dropout=0.25),
    dict(packet_loss=0.1, delay=1, policy="drop"),
    dict(packet_loss=0.2, delay=np.array([[0, 1, 0, 0], [2, 0, 0, 0], [0, 0, 0, 1], [0, 0, 0, 0]])),
    dict(packet_loss=np.full((4, 4), 0.5), leader_loss=[0.9, 0, 0, 0.1]),
]


@pytest.mark.parametrize("switch", [False, True])
@pytest.mark.parametrize("kw", FAULTS, ids=range(len(FAULTS)))
def test_vectorised_per_agent_and_reference_agree(kw, switch):
    graph = Switching([ex1_topology(), cut_topology()], "random", probabilities=[0.6, 0.4]) if switch else ex1_topology()
    net = FaultyNetwork(graph, seed=11, **kw)
    rng = np.random.default_rng(3)
    K, M, N = 12, 4, 6
    outputs = rng.normal(size=(K, M, N))
    ref = rng.normal(size=N)
    draws = [net.draw(k) for k in range(K)]
    expected = reference_xi(net, draws, outputs, ref)
    n_faults = 0
    for k in range(K):
        xi, rec = net.consensus(k, outputs[k], ref)
        np.testing.assert_allclose(xi, expected[k], rtol=1e-12, atol=1e-13)
        for j in range(M):  # the per-agent path on exactly the data the vectorised one used
            box = net.inbox(j)
            if not box.online:
                assert j in rec["dropped"] and np.all(xi[j] == 0)
                continue
            xj = agent_consensus_error(outputs[k, j], box.outputs, box.weights, box.pinning, box.reference)
            np.testing.assert_allclose(xj, xi[j], rtol=1e-12, atol=1e-13)
        n_faults += len(rec["lost"]) + len(rec["leader_lost"]) + len(rec["dropped"])
    assert n_faults > 0  # the case exercised faults


def test_zero_intensity_is_exactly_the_perfect_network():
    topo = ex1_topology()
    rng = np.random.default_rng(0)
    net = FaultyNetwork(topo, packet_loss=0.0, dropout=0.0, policy="drop", renormalise=True, seed=1)
    perfect = PerfectNetwork(topo)
    ref = rng.normal(size=7)
    for k in range(5):
        y = rng.normal(size=(4, 7))
        xi, rec = net.consensus(k, y, ref)
        assert np.array_equal(xi, consensus_error(y, ref, topo))
        assert np.array_equal(xi, perfect.consensus(k, y, ref)[0])
        assert rec == {"k": k, "graph": 0, "lost": [], "held": [], "leader_lost": [], "dropped": []}


def test_drop_with_certain_loss_is_the_graph_without_the_link():
    topo = ex1_topology()
    p = np.zeros((4, 4))
    p[2, 3] = 1.0  # agent 3 never receives agent 4
    net = FaultyNetwork(topo, packet_loss=p, leader_loss=0.0, policy="drop", seed=2)
    L = EX1_L.copy()
    L[2, 3] = 0.0
    L[2, 2] = 0.2
    without = Topology(L, EX1_S)
    rng = np.random.default_rng(1)
    ref = rng.normal(size=5)
    for k in range(4):
        y = rng.normal(size=(4, 5))
        xi, rec = net.consensus(k, y, ref)
        np.testing.assert_allclose(xi, without.P @ (ref - y), rtol=1e-13, atol=1e-14)
        assert rec["lost"] == [[2, 3]]


def test_faults_are_reproducible_from_the_seed_and_recorded():
    topo = ex1_topology()
    rng = np.random.default_rng(5)
    ys = rng.normal(size=(20, 4, 5))
    ref = rng.normal(size=5)

    def go(seed):
        net = FaultyNetwork(topo, packet_loss=0.3, dropout=0.1, seed=seed)
        res = [net.consensus(k, ys[k], ref) for k in range(20)]
        return np.array([r[0] for r in res]), [r[1] for r in res]

    xa, ra = go(7)
    xb, rb = go(7)
    xc, rc = go(8)
    assert np.array_equal(xa, xb) and ra == rb
    assert ra != rc
    lost = sum(len(r["lost"]) for r in ra)
    assert 0 < lost < 20 * 6  # 6 links, p = 0.3, minus dropped receivers
    # an iteration's faults depend on (seed, k) only: draws agree with the records
    net = FaultyNetwork(topo, packet_loss=0.3, dropout=0.1, seed=7)
    for k, rec in enumerate(ra):
        ev = net.draw(k)
        assert rec["dropped"] == [int(j) for j in np.flatnonzero(ev["dropped"])]


def test_loss_frequency_matches_the_probability():
    topo = ex1_topology()
    net = FaultyNetwork(topo, packet_loss=0.2, seed=0)
    fails = np.array([net.draw(k)["link_fail"] for k in range(4000)])
    assert fails.shape == (4000, 6)
    assert abs(fails.mean() - 0.2) < 0.01       # 4 sigma of a binomial mean over 24000 draws
    corr = np.corrcoef(fails.T)[np.triu_indices(6, 1)]
    assert np.all(np.abs(corr) < 0.06)          # independent per link


def test_iterations_must_come_in_order_and_k0_restarts():
    net = FaultyNetwork(ex1_topology(), packet_loss=0.5, seed=3)
    y, ref = np.ones((4, 3)), np.zeros(3)
    first = [net.consensus(k, y * k, ref)[0] for k in range(3)]
    with pytest.raises(MasilcError, match="expected iteration 3, got 5"):
        net.consensus(5, y, ref)
    again = [net.consensus(k, y * k, ref)[0] for k in range(3)]
    for a, b in zip(first, again):
        assert np.array_equal(a, b)


def test_switching_rules():
    g = [ex1_topology(), cut_topology()]
    cyc = FaultyNetwork(Switching(g, "cyclic"), seed=0)
    assert [cyc.draw(k)["graph"] for k in range(5)] == [0, 1, 0, 1, 0]
    seq = FaultyNetwork(Switching(g, "sequence", sequence=[1, 1, 0]), seed=0)
    assert [seq.draw(k)["graph"] for k in range(6)] == [1, 1, 0, 1, 1, 0]
    rnd = FaultyNetwork(Switching(g, "random", probabilities=[0.25, 0.75]), seed=0)
    picks = np.array([rnd.draw(k)["graph"] for k in range(4000)])
    assert abs(picks.mean() - 0.75) < 0.03
    # the switching graph is used: with no loss, ξ_k is graph σ(k)'s fault-free eq. 3.12 exactly (= P_σ(k) e_k)
    rng = np.random.default_rng(2)
    ref = rng.normal(size=4)
    for k in range(4):
        y = rng.normal(size=(4, 4))
        xi, rec = cyc.consensus(k, y, ref)
        assert rec["graph"] == k % 2
        assert np.array_equal(xi, consensus_error(y, ref, g[k % 2]))
        np.testing.assert_allclose(xi, g[k % 2].P @ (ref - y), rtol=1e-13, atol=1e-14)


def test_joint_assumption_1():
    # agent 3 (index 2) is reached only in graph 1, agent 4 only in graph 0
    L0 = np.array([[0, 0, 0, 0], [-1, 1, 0, 0], [0, 0, 0, 0], [0, -1, 0, 1.0]])
    L1 = np.array([[0, 0, 0, 0], [-1, 1, 0, 0], [0, -1, 1, 0], [0, 0, 0, 0.0]])
    s = [1.0, 0, 0, 0]
    g0, g1 = Topology(L0, s, check_reachable=False), Topology(L1, s, check_reachable=False)
    assert g0.unreachable() == [2] and g1.unreachable() == [3]
    assert Switching([g0, g1]).unreachable() == []
    with pytest.raises(AssumptionError, match=r"never reaches agent\(s\) 3 \(one cycle"):
        Switching([g0, g0])
    with pytest.raises(AssumptionError, match=r"never reaches agent\(s\) 4 \(one pass of the sequence"):
        Switching([g0, g1], "sequence", sequence=[1, 1])
    with pytest.raises(AssumptionError, match=r"agent\(s\) 3 \(all graphs with positive"):
        Switching([g0, g1], "random", probabilities=[1.0, 0.0])
    assert Switching([g0, g1], "random", probabilities=[0.5, 0.5]).window() == (0, 1)


@pytest.mark.parametrize("kwargs, message", [
    (dict(packet_loss=1.5), r"packet_loss: a probability must lie in \[0, 1\], got 1.5"),
    (dict(packet_loss=-0.1), r"packet_loss: a probability must lie in \[0, 1\]"),
    (dict(dropout=[0.1, 0.2]), r"dropout: expected shape \(4\), got \(2,\)"),
    (dict(policy="keep"), "policy: expected one of hold, drop, got 'keep'"),
    (dict(delay=-1), "delay: expected non-negative whole numbers"),
    (dict(delay=0.5), "delay: expected non-negative whole numbers"),
    (dict(seed=-3), "seed: expected a non-negative integer"),
])
def test_bad_network_arguments(kwargs, message):
    with pytest.raises(MasilcError, match=message):
        FaultyNetwork(ex1_topology(), **kwargs)


def test_bad_switching_arguments():
    g = ex1_topology()
    with pytest.raises(MasilcError, match="the list of graphs is empty"):
        Switching([])
    with pytest.raises(MasilcError, match="graph 1 has 2 agents, graph 0 has 4"):
        Switching([g, Topology([[0.0, 0.0], [0.0, 0.0]], [1.0, 1.0])])
    with pytest.raises(MasilcError, match="rule: expected one of cyclic, random, sequence"):
        Switching([g], "round-robin")
    with pytest.raises(MasilcError, match=r"sum to 1"):
        Switching([g, g], "random", probabilities=[0.5, 0.6])
    with pytest.raises(MasilcError, match=r"sequence\[1\]: expected a graph index 0..1"):
        Switching([g, g], "sequence", sequence=[0, 2])
    with pytest.raises(MasilcError, match="needs a non-empty sequence"):
        Switching([g, g], "sequence")
