"""A faulty network inside a run: exact at zero intensity, the per-agent path, dropout, records, resume."""

import numpy as np
import pytest

from masilc import Campaign, GaussianNoise, History, ILCProblem, MultiAgentSystem, ReciprocalIOCPLaw, Topology, run
from masilc import IdentificationSpec, RunOptions
from masilc.laws.reciprocal import agent_consensus_error
from masilc.system.network import FaultyNetwork, Switching

from conftest import EX1_L, EX1_S

SETTINGS = dict(identification=IdentificationSpec(delta=5.0, repeats=2), options=RunOptions(iterations=15),
                supervision=False)   # the law's own path, unwatched


def plant(ex1, seed=5):
    return MultiAgentSystem(ex1.agents, ex1.N, noise=GaussianNoise(0.01), rng=seed)


@pytest.fixture
def problem(ex1):
    return ILCProblem(ex1.reference, ex1.topology, ex1.u0)


def cut_graph():
    L = EX1_L.copy()
    L[3] = 0.0
    return Topology(L, EX1_S)


def test_zero_intensity_gives_exactly_the_fault_free_numbers(ex1, problem):
    clean = run(plant(ex1), problem, **SETTINGS)
    net = FaultyNetwork(ex1.topology, packet_loss=0.0, dropout=0.0, policy="drop", renormalise=True, seed=3)
    faulty = run(plant(ex1), problem, network=net, **SETTINGS)
    for name in ("inputs", "outputs", "consensus", "true_outputs"):
        a, b = getattr(clean, name), getattr(faulty, name)
        assert (a is None and b is None) or np.array_equal(a, b), name
    assert all(r["lost"] == [] and r["dropped"] == [] for r in faulty.metadata["network_faults"])


@pytest.mark.filterwarnings("ignore::masilc.ConvergenceWarning")
def test_certain_loss_with_drop_is_the_graph_without_the_link(ex1):
    p = np.zeros((4, 4))
    p[1, 2] = 1.0           # agent 2 never receives agent 3
    L = EX1_L.copy()
    L[1, 2], L[1, 1] = 0.0, 0.2
    without = Topology(L, EX1_S)
    net = FaultyNetwork(ex1.topology, packet_loss=p, leader_loss=0.0, policy="drop", seed=1)
    a = run(plant(ex1), ILCProblem(ex1.reference, ex1.topology, ex1.u0), network=net, **SETTINGS)
    b = run(plant(ex1), ILCProblem(ex1.reference, without, ex1.u0), **SETTINGS)
    np.testing.assert_allclose(a.inputs, b.inputs, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(a.consensus, b.consensus, rtol=1e-9, atol=1e-11)


NETWORKS = {
    "hold": dict(packet_loss=0.3),
    "drop-renormalise": dict(packet_loss=0.3, policy="drop", renormalise=True),
    "dropout-delay": dict(packet_loss=0.1, dropout=0.2, delay=1),
    "switching": dict(packet_loss=0.2, switching=True),
}


@pytest.mark.parametrize("name", list(NETWORKS))
def test_per_agent_path_uses_the_same_received_data(ex1, problem, name):
    kw = dict(NETWORKS[name])
    graph = Switching([ex1.topology, cut_graph()], "cyclic") if kw.pop("switching", False) else ex1.topology
    hist = run(plant(ex1), problem, network=FaultyNetwork(graph, seed=4, **kw), **SETTINGS)
    # replay by hand: a second network with the same seed; each agent alone, from its inbox, with the per-agent law
    law = ReciprocalIOCPLaw()
    state = law.init(problem, hist.identification)
    agents = [law.agent_state(state, j) for j in range(4)]
    net = FaultyNetwork(graph, seed=4, **kw)
    u = hist.inputs[0].copy()
    events = 0
    for k in range(hist.iterations):
        np.testing.assert_allclose(u, hist.inputs[k], rtol=1e-11, atol=1e-12)
        y = hist.outputs[k]
        _, rec = net.consensus(k, y, problem.reference)
        assert rec == hist.metadata["network_faults"][k]
        events += len(rec["lost"]) + len(rec["dropped"])
        nxt = u.copy()
        for j in range(4):
            box = net.inbox(j)
            if not box.online:
                continue    # it missed the trial: keeps its input
            xi_j = agent_consensus_error(y[j], box.outputs, box.weights, box.pinning, box.reference)
            nxt[j], agents[j] = law.agent_step(agents[j], k, u[j], y[j], xi_j)
        u = nxt
    np.testing.assert_allclose(u, hist.inputs[-1], rtol=1e-11, atol=1e-12)
    assert events > 0


def test_dropped_agents_keep_their_input_and_records_survive_saving(tmp_path, ex1, problem):
    net = FaultyNetwork(ex1.topology, dropout=0.3, seed=9)
    hist = run(plant(ex1), problem, network=net, **SETTINGS)
    recs = hist.metadata["network_faults"]
    assert len(recs) == hist.iterations + 1 and [r["k"] for r in recs] == list(range(hist.iterations + 1))
    n = 0
    for k, rec in enumerate(recs[:-1]):
        for j in rec["dropped"]:
            np.testing.assert_array_equal(hist.inputs[k + 1, j], hist.inputs[k, j])
            assert np.all(hist.consensus[k, j] == 0)
            n += 1
        for j in set(range(4)) - set(rec["dropped"]):
            assert not np.array_equal(hist.inputs[k + 1, j], hist.inputs[k, j])
    assert n > 3
    hist.save(tmp_path / "h.npz")
    back = History.load(tmp_path / "h.npz")
    assert back.metadata["network_faults"] == recs
    assert back.metadata["network"]["dropout"] == 0.3 and back.metadata["network"]["seed"] == 9


def test_checkpointed_campaign_with_a_network_resumes_exactly(tmp_path, ex1, problem):
    graph = Switching([ex1.topology, cut_graph()], "random", probabilities=[0.5, 0.5])
    make = lambda: FaultyNetwork(graph, packet_loss=0.25, dropout=0.1, seed=12)
    reference = run(plant(ex1), problem, network=make(), **SETTINGS)
    hw = plant(ex1)
    camp = Campaign(problem, checkpoint=tmp_path / "c", network=make(), **SETTINGS)
    for _ in range(2 * 81 + 6):
        camp.record(hw.run_trials(camp.next_input()[None])[0])
    camp.close()
    camp = Campaign.resume(tmp_path / "c")
    while not camp.done:
        camp.record(hw.run_trials(camp.next_input()[None])[0])
    h = camp.history()
    np.testing.assert_array_equal(h.inputs, reference.inputs)
    np.testing.assert_array_equal(h.consensus, reference.consensus)
    assert h.metadata["network_faults"] == reference.metadata["network_faults"]


def test_network_of_the_wrong_size_is_refused(ex1, problem):
    from masilc import MasilcError

    small = FaultyNetwork(Topology([[0.0, 0.0], [-1.0, 1.0]], [1.0, 0.0]))
    with pytest.raises(MasilcError, match="network: has 2 agents, the problem has 4"):
        Campaign(problem, network=small)
    with pytest.raises(MasilcError, match="network: expected an object with consensus"):
        Campaign(problem, network=object())
