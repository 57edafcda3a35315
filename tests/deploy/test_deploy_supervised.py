"""Deployed runs with supervision on: every agent's supervisor decides on its own row with the numbers the agents
share (max-consensus along the graph), and the run equals the centralised one bit for bit, decisions included.

The agents run as threads of this process, each with its own Zenoh session on loopback (the same runtime as
``masilc agent``, without a process start per agent); ``tests/deploy/test_deploy_runs.py`` runs processes.
"""

from __future__ import annotations

import threading

import numpy as np
import pytest

pytest.importorskip("zenoh")

from masilc.deploy.agent import DeployedAgent  # noqa: E402
from masilc.deploy.endpoints import session_config  # noqa: E402
from masilc.deploy.launch import free_ports  # noqa: E402
from masilc.deploy.local import SimulatedAgentPlant, agent_view  # noqa: E402
from masilc.deploy.merge import merge_history, read_agent  # noqa: E402
from masilc.experiment import experiment  # noqa: E402
from masilc.laws.base import make_law  # noqa: E402
from masilc.scenario import load_scenario  # noqa: E402

#: Example 1's graph and agents (shortened to N = 24), with noise: the supervisor has bands and decisions to take.
SCENARIO = """
name = "supervised"
horizon = 24
iterations = {K}
{top}
[reference]
expr = "1.1*sin(pi*t/8) + 0.25*cos(pi*t/8)"
[topology]
laplacian = [[0.4, -0.4, 0, 0], [-0.2, 0.7, -0.5, 0], [0, -0.2, 0.7, -0.5], [0, 0, -0.2, 0.2]]
pinning = [0.2, 0, 0, 0.2]
[noise]
kind = "gaussian"
std = 0.002
seed = 5
[identification]
delta = 1.0
repeats = 2
[[agents]]
A = [[1, 0.009, 0], [0, 1, 0.009], [-0.0540, -0.2711, "0.237 - 0.27*exp(-2*t)"]]
b = [0, 0, 0.009]
c = [6, 30, "84 + 30*exp(-2*t)"]
u0 = 0.1
[[agents]]
A = [[1, 0.009, 0], [0, 1, 0.009], [-0.0540, -0.2711, "0.237 - 0.27*exp(-2*t)"]]
b = [0, 0, 0.009]
c = [6, 30, "55 + 30*exp(-2*t)"]
u0 = 0.1
[[agents]]
A = [[1, 0.009, 0], [0, 1, 0.009], [-0.0540, -0.2711, "0.237 - 0.27*exp(-2*t)"]]
b = [0, 0, 0.009]
c = [6, 30, "75 + 20*exp(-2*t)"]
u0 = 0.1
[[agents]]
A = [[1, 0.009, 0], [0, 1, 0.009], [-0.0540, -0.2711, "0.237 - 0.27*exp(-2*t)"]]
b = [0, 0, 0.009]
c = [6, 25, "60 + 30*exp(-2*t)"]
u0 = 0.1
{extra}
"""


def scenario(tmp_path, K=10, extra="", top=""):
    path = tmp_path / "s.toml"
    path.write_text(SCENARIO.format(K=K, extra=extra, top=top))
    return load_scenario(path)


def deployed(exp, folder):
    """Every agent of ``exp`` as a thread with its own Zenoh session; (history, check, facts) as merged."""
    sc = exp.scenario
    M, N = sc.n_agents, sc.horizon
    ends = [f"tcp/127.0.0.1:{p}" for p in free_ports(M)]
    runners = []
    for j in range(M):
        view = agent_view(exp, j)
        cfg = session_config([ends[j]], [ends[i] for i in sorted(set(view.senders) | set(view.receivers))])
        plant = SimulatedAgentPlant(sc.agents[j], j, M, N, sc.noise, exp.seed)
        runners.append(DeployedAgent(view, plant, iterations=exp.iterations, run_id="supervised", fingerprint="t",
                                     out=folder / f"agent_{j + 1}", link_config=cfg, timeout=60.0, sync=False))
    errors = []

    def run(agent):
        try:
            agent.run()
        except BaseException as exc:   # reported below
            errors.append(exc)

    threads = [threading.Thread(target=run, args=(a,)) for a in runners]
    for t in threads:
        t.start()
    for t in threads:
        t.join(120)
    assert not errors, errors
    agents = [read_agent(folder / f"agent_{j + 1}") for j in range(M)]
    history, check = merge_history(exp, agents)
    return history, check, [f for f, _ in agents]


def assert_equal_runs(central, history, check, facts):
    for name in ("inputs", "outputs", "consensus", "true_outputs"):
        a, b = getattr(central, name), getattr(history, name)
        assert a.shape == b.shape and np.array_equal(a, b), name
    assert check["input_mismatch"] == 0.0 and check["consensus_mismatch"] == 0.0
    decisions = [(d["k"], d["action"]) for d in central.metadata["supervision"]["decisions"]]
    for f in facts:        # each agent took every decision itself
        assert [(d["k"], d["action"]) for d in f["supervision"]["decisions"]] == decisions
    assert check["decision_mismatch"] == 0
    return decisions


LAWS = [("paper", {"gain": 1.9}), ("p-type", {}), ("pd-type", {}), ("gradient", {}), ("norm-optimal", {}),
        ("constrained", {"limit": 3.0}), ("momentum", {}), ("averaged", {}), ("polynomial", {}),
        ("adaptive", {"refine": "rls"}), ("adaptive", {"refine": "broyden"}), ("gated", {})]


@pytest.mark.parametrize("kind, params", LAWS, ids=[k + "".join(f"-{v}" for v in p.values()) for k, p in LAWS])
def test_deployed_supervised_run_equals_the_centralised_one(kind, params, tmp_path):
    exp = experiment(scenario(tmp_path), law=make_law(kind, **params))
    assert exp.supervision.enabled
    central = exp.run()
    history, check, facts = deployed(exp, tmp_path / "dep")
    decisions = assert_equal_runs(central, history, check, facts)
    if kind == "paper":     # γ = 1.9: the supervisor really acts (steps halved before they are sent)
        assert decisions
    shared = facts[0]["shared"]
    assert shared["rounds"] == 3 and shared["max_consensus_calls"] >= 2 * exp.iterations


def test_rejected_trials_a_remeasure_and_a_hand_over_are_decided_alike_on_every_agent(tmp_path):
    """γ = 3 without the precheck: worse trials are taken back, the best input is measured again, and the
    gradient law takes over; every agent decides each of these from the shared numbers, as masilc run does."""
    sc = scenario(tmp_path, K=14, extra="[supervision]\nprecheck = false\nmax_halvings = 1\n")
    exp = experiment(sc, law=make_law("paper", gain=3.0))
    central = exp.run()
    history, check, facts = deployed(exp, tmp_path / "dep")
    actions = {a for _, a in assert_equal_runs(central, history, check, facts)}
    assert {"reject", "remeasure", "remeasured", "escalate"} <= actions


@pytest.mark.parametrize("supervised", [True, False], ids=["supervised", "unsupervised"])
def test_the_tolerance_stop_is_taken_by_every_agent_at_the_trial_of_masilc_run(supervised, tmp_path):
    """max_j max_t |e_j| <= tolerance needs y_d, which only the pinned agents hold: the outputs' extremes go by
    max-consensus, a pinned agent forms max |e| and a second max-consensus gives it to every agent."""
    extra = "" if supervised else "[supervision]\nenabled = false\n"
    exp = experiment(scenario(tmp_path, K=20, extra=extra, top="tolerance = 0.5"))
    central = exp.run()
    assert central.metadata["stop_reason"] == "tolerance" and central.inputs.shape[0] < 21
    history, check, facts = deployed(exp, tmp_path / "dep")
    for name in ("inputs", "outputs", "consensus"):
        assert np.array_equal(getattr(central, name), getattr(history, name)), name
    assert all(f["stop_reason"] == "tolerance" for f in facts)
    # the supervisor's envelope is on each agent's own e_j: supervised, every agent holds y_d; else the pinned only
    assert [f["reference_held"] for f in facts] == ([True] * 4 if supervised else [True, False, False, True])


def test_an_input_limit_stops_every_agent_at_the_same_trial(tmp_path):
    """Unsupervised, an input beyond [safety] input_limit at any agent stops every agent before it is sent
    (a shared flag per trial), as masilc run stops the whole run."""
    extra = "[supervision]\nenabled = false\n[safety]\ninput_limit = 1.15\n"
    exp = experiment(scenario(tmp_path, K=12, extra=extra))
    central = exp.run()
    assert central.metadata["stop_reason"] == "input_limit"
    history, check, facts = deployed(exp, tmp_path / "dep")
    assert np.array_equal(central.inputs, history.inputs) and np.array_equal(central.outputs, history.outputs)
    assert {f["stop_reason"] for f in facts} == {"input_limit"}
    assert len({f["iterations"] for f in facts}) == 1


def test_shared_messages_round_trip_and_refusals():
    from masilc.deploy import wire

    msg = wire.Message("run-1", 3, 2, "shared", np.array([0.5, -1.0]), "4.1")
    data = wire.encode(msg)
    back = wire.decode(data, "masilc/run-1/shared/3.4.1/2")
    assert (back.kind, back.k, back.agent, back.tag) == ("shared", 3, 2, "4.1")
    assert np.array_equal(back.values, msg.values)
    with pytest.raises(wire.WireError, match="tag"):
        wire.decode(wire.encode(wire.Message("run-1", 3, 2, "shared", np.zeros(1), "4/1")))
    with pytest.raises(wire.WireError, match="lacks or adds"):     # a tag on an output message
        wire.decode(data.replace(b'"kind":"shared"', b'"kind":"output"'))


def test_flooding_rounds_are_the_diameter_and_a_graph_whose_parts_never_meet_is_refused():
    from masilc.deploy.shared import flood_rounds
    from masilc.errors import MasilcError

    chain = (np.arange(1, 10), np.arange(9))                 # a directed chain of 10: diameter 9 both ways
    assert flood_rounds(10, chain) == 9
    directed_ring = (np.r_[np.arange(1, 10), 0], np.r_[np.arange(9), 9])
    assert flood_rounds(10, directed_ring) == 5               # taken both ways: a cycle of 10
    assert flood_rounds(1, (np.zeros(0, int), np.zeros(0, int))) == 0
    with pytest.raises(MasilcError, match="share no link"):
        flood_rounds(4, (np.array([1, 3]), np.array([0, 2])))   # {1, 2} and {3, 4}


def test_gated_thresholds_are_commissioned_from_the_pooled_noise_without_a_supervisor(tmp_path):
    """law 'gated' pools χ̂ over every agent's IOCP variances: each agent sends its N numbers once (one
    max-consensus), every agent forms the same χ̂ and its own threshold; the run equals masilc run."""
    exp = experiment(scenario(tmp_path, K=8, extra="[supervision]\nenabled = false\n"), law=make_law("gated"))
    central = exp.run()
    history, check, facts = deployed(exp, tmp_path / "dep")
    for name in ("inputs", "outputs", "consensus"):
        assert np.array_equal(getattr(central, name), getattr(history, name)), name
    assert all(f["shared"]["max_consensus_calls"] == 1 for f in facts)     # the commissioning, nothing per trial
    assert check["input_mismatch"] == 0.0
