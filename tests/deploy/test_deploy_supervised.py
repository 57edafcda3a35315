"""Deployed runs with supervision on: every agent's supervisor decides on its own row with the numbers the agents
share (max-consensus along the graph), and the run equals the centralised one bit for bit, decisions included.

The agents run as threads of this process, each with its own Zenoh session on loopback (``tests/agent_threads.py``:
the runtime of ``masilc agent`` without a process start per agent); ``tests/deploy/test_deploy_runs.py`` runs processes.
"""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("zenoh")

import agent_threads  # noqa: E402
from agent_threads import EXAMPLE1_AGENTS, EXAMPLE1_TOPOLOGY, assert_same_signals  # noqa: E402
from masilc.deploy.agent import DEFAULT_SHARING, DeployedAgent  # noqa: E402
from masilc.deploy.endpoints import session_config  # noqa: E402
from masilc.deploy.launch import free_ports  # noqa: E402
from masilc.deploy.local import FunctionAgentPlant, SimulatedAgentPlant, agent_view  # noqa: E402
from masilc.deploy.merge import read_agent  # noqa: E402
from masilc.experiment import experiment  # noqa: E402
from masilc.laws.base import make_law  # noqa: E402
from masilc.scenario import load_scenario  # noqa: E402
from masilc.system.simulator import MultiAgentSystem  # noqa: E402

#: Example 1's graph and agents (shortened to N = 24), with noise: the supervisor has bands and decisions to take.
SCENARIO = """
name = "supervised"
horizon = 24
iterations = {K}
{top}
[reference]
expr = "1.1*sin(pi*t/8) + 0.25*cos(pi*t/8)"
""" + EXAMPLE1_TOPOLOGY + """
[noise]
kind = "gaussian"
std = 0.002
seed = 5
[identification]
delta = 1.0
repeats = 2
""" + EXAMPLE1_AGENTS + """
{extra}
"""


def scenario(tmp_path, K=10, extra="", top=""):
    path = tmp_path / "s.toml"
    path.write_text(SCENARIO.format(K=K, extra=extra, top=top))
    return load_scenario(path)


def deployed(exp, folder, plants=None, sharing=DEFAULT_SHARING):
    """Every agent of ``exp`` as a thread with its own Zenoh session (its simulator, or ``plants[j]``), its
    max-consensus shared as ``sharing`` says; (history, check, facts) as merged."""
    return agent_threads.deployed(exp, folder, "supervised", plants, sharing=sharing)


def assert_equal_runs(central, history, check, facts, signals=("inputs", "outputs", "consensus", "true_outputs")):
    assert_same_signals(central, history, check, signals)
    decisions = [(d["k"], d["action"]) for d in central.metadata["supervision"]["decisions"]]
    for f in facts:        # each agent took every decision itself
        assert [(d["k"], d["action"]) for d in f["supervision"]["decisions"]] == decisions
    assert check["decision_mismatch"] == 0
    return decisions


def shared_part(decisions):
    """What every agent decides alike from the shared numbers: all of a decision but the trust region's own
    prediction and text (the trust region is local: each agent records its own predicted max|e_j|)."""
    return [{k: v for k, v in d.items() if not (k == "text" or (k == "predicted" and d["action"] == "trust"))}
            for d in decisions]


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
    assert shared["sharing"] == DEFAULT_SHARING and shared["max_consensus_calls"] >= 2 * exp.iterations
    assert shared["rounds"] == {"broadcast": 1, "flood": 3}[DEFAULT_SHARING]


@pytest.mark.parametrize("policy", ["hold", "drop"])
def test_supervision_over_a_lossy_network_decides_as_the_centralised_supervisor(policy, tmp_path):
    """30 % of the outputs and of y_d lost by the [faults] pattern, injected at reception: the law learns from
    what arrived (held or dropped), the supervisor measures the nominal ξ_j, for which each agent asks the senders
    of the outputs it lost again.  Every number of every decision is the centralised supervisor's under the same
    [faults] table (a supervisor measuring what arrived instead takes other decisions under both policies)."""
    extra = f'[faults]\npacket_loss = 0.3\nleader_loss = 0.3\npolicy = "{policy}"\nseed = 3\n'
    exp = experiment(scenario(tmp_path, K=12, extra=extra), law=make_law("paper", gain=1.9))
    central = exp.run()
    faults = central.metadata["network_faults"]
    assert sum(len(r["lost"]) for r in faults) >= 10 and sum(len(r["leader_lost"]) for r in faults) >= 2
    history, check, facts = deployed(exp, tmp_path / "dep")
    assert assert_equal_runs(central, history, check, facts)
    for f in facts:       # the measured and best numbers, the bands and the scales, too
        assert shared_part(f["supervision"]["decisions"]) == shared_part(central.metadata["supervision"]["decisions"])
    # each lost in-neighbour output of a trial the supervisor judged was fetched once
    lost = {j: sum(1 for r in faults[:-1] for l in r["lost"] if l[0] == j) for j in range(4)}
    assert [f["shared"]["outputs_fetched"] for f in facts] == [lost[j] for j in range(4)]
    assert all(f["messages"]["fetched"] == f["shared"]["outputs_fetched"] for f in facts)
    if policy == "drop":    # restarted on its finished checkpoint, agent 2 replays the fetched outputs from it
        sc, j = exp.scenario, 1
        first = read_agent(tmp_path / "dep" / "agent_2")
        view = agent_view(exp, j)
        cfg = session_config([f"tcp/127.0.0.1:{free_ports(1)[0]}"], [])
        again = DeployedAgent(view, SimulatedAgentPlant(sc.agents[j], j, 4, sc.horizon, sc.noise, exp.seed),
                              iterations=exp.iterations, run_id="supervised", fingerprint="t",
                              out=tmp_path / "dep" / "agent_2", link_config=cfg, timeout=2.0, sync=False).run()
        assert again["resumed_from_record"] > 0 and again["shared"]["outputs_fetched"] == lost[j]
        assert again["messages"]["fetched"] == 0 and again["supervision"] == first[0]["supervision"]
        second = read_agent(tmp_path / "dep" / "agent_2")[1]
        assert all(np.array_equal(first[1][name], second[name]) for name in first[1])


JUMP = """
name = "jump"
horizon = 10
iterations = 40
[reference]
expr = "sin(pi*t/5)"
[topology]
laplacian = [[0.4, -0.4, 0, 0], [-0.2, 0.7, -0.5, 0], [0, -0.2, 0.7, -0.5], [0, 0, -0.2, 0.2]]
pinning = [0.2, 0, 0, 0.2]
[identification]
delta = 1.0
repeats = 1
[[agents]]
A = [[0.5]]
b = [1.0]
c = [1.0]
u0 = 0.0
count = 4
"""


class GainJump:
    """The scenario's agents, agent ``who``'s output gain times ``gain`` from its plant trial ``at`` on."""

    def __init__(self, system, who: int, at: int, gain: float):
        self.system, self.who, self.at, self.gain = system, who, at, gain
        self.n_agents, self.horizon = system.n_agents, system.horizon
        self.trials = 0

    def run_trials(self, inputs):
        out = []
        for u in np.asarray(inputs, dtype=float):
            y = self.system.noise_free_outputs(u[None])[0]
            if self.trials >= self.at:
                y[self.who] = self.gain * y[self.who]
            self.trials += 1
            out.append(y)
        return np.array(out)

    def agent(self, j: int):
        """Agent j alone, as a deployed agent's plant function ``u_j (N,) -> y_j (N,)``."""
        alone = GainJump(MultiAgentSystem([self.system.agents[j]], self.horizon), 0, self.at,
                         self.gain if j == self.who else 1.0)
        return lambda u: alone.run_trials(np.asarray(u, dtype=float)[None, None])[0, 0]


def test_a_plant_whose_gain_jumps_is_identified_again_by_every_agent_as_by_masilc_run(tmp_path):
    """Agent 2's gain drops to 0.3 three learning trials in: the model's predictions miss, the line search is
    exhausted, the best input is measured again, and every agent runs the N-step design again around it on
    its own plant (11 trials) and rebuilds its law on its new Ĝ_j, from the shared numbers alone, at the trials
    and with the numbers of the centralised supervisor."""
    path = tmp_path / "jump.toml"
    path.write_text(JUMP)
    sc = load_scenario(path)
    exp = experiment(sc)
    at = sc.horizon + 1 + 3          # the identification's N + 1 trials, then 3 learning trials
    central = exp.run(plant=GainJump(sc.plant(exp.seed), 1, at, 0.3))
    jump = GainJump(sc.plant(exp.seed), 1, at, 0.3)
    plants = [FunctionAgentPlant(jump.agent(j), j, sc.horizon, name=f"jump{j + 1}") for j in range(sc.n_agents)]
    history, check, facts = deployed(exp, tmp_path / "dep", plants)
    # (plant functions report no noise-free outputs)
    actions = [a for _, a in assert_equal_runs(central, history, check, facts, ("inputs", "outputs", "consensus"))]
    assert "reidentify" in actions and "reidentified" in actions
    steady = exp.run()               # the same agents without the jump: nothing to identify again
    assert "reidentify" not in [d["action"] for d in steady.metadata["supervision"]["decisions"]]
    record = central.metadata["supervision"]
    assert record["reidentifications"] == 1 and record["reidentification_trials"] == sc.horizon + 1
    for f in facts:
        assert shared_part(f["supervision"]["decisions"]) == shared_part(record["decisions"])
        assert f["supervision"]["reidentification_trials"] == sc.horizon + 1
        assert f["plant_trials"] == sc.horizon + 1 + exp.iterations    # the base trial is the identification's
    assert central.metadata["stop_reason"] == history.metadata["stop_reason"] == "completed"


@pytest.mark.parametrize("sharing", ["broadcast", "flood"])
def test_a_supervised_trial_shares_two_max_consensus_calls(sharing, tmp_path):
    """With nothing to decide, a supervised trial costs two max-consensus calls: after the trial (m_k, max|e|,
    the predicted max|ξ̂| and the miss, together) and before the next is sent (the flags "a step is not finite",
    the precheck's predicted max|ξ̂| and the trust region's three flags, together), plus two exchanges of
    Ĝ_jΔu_j (the step measured, the step proposed; none before the first trial's measure); once before
    learning, the max-consensus of the agents' noise probes (deploy.noise), the χ̂_j exchange and one
    max-consensus of the bands.  A call is one round run-wide (each agent publishes once and hears from the
    M − 1 others) or D = 3 rounds flooded (each agent publishes once a round and hears from its neighbours);
    the numbers, and so the runs, are the same either way."""
    exp = experiment(scenario(tmp_path, K=10), law=make_law("paper"))
    central = exp.run()
    history, check, facts = deployed(exp, tmp_path / "dep", sharing=sharing)
    assert assert_equal_runs(central, history, check, facts) == []     # no decision taken
    K, M = exp.iterations, 4
    calls, exchanges = 2 + 2 * K, 1 + (K - 1) + K
    rounds = {"broadcast": 1, "flood": 3}[sharing]
    for j, f in enumerate(facts):
        assert f["shared"]["sharing"] == sharing and f["shared"]["rounds"] == rounds
        assert f["shared"]["max_consensus_calls"] == calls and f["shared"]["exchanges"] == exchanges
        # each round of a max-consensus and each exchange is one message published by each agent
        assert f["messages"]["shared_sent"] == rounds * calls + exchanges
        # an exchange is heard by the neighbours both ways (chain 1-2-3-4); a round by them, or by every agent
        neighbours = 1 if j in (0, M - 1) else 2
        heard = (M - 1) if sharing == "broadcast" else rounds * neighbours
        assert f["messages"]["shared_received"] == heard * calls + neighbours * exchanges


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
    history, check, facts = deployed(exp, tmp_path / "dep", sharing="flood")
    for name in ("inputs", "outputs", "consensus"):
        assert np.array_equal(getattr(central, name), getattr(history, name)), name
    assert all(f["stop_reason"] == "tolerance" for f in facts)
    if not supervised:     # y_d at agents 1 and 4 of the chain 1-2-3-4: the second max-consensus in 1 round, not 3
        assert all(f["shared"]["rounds"] == 3 for f in facts)
        # per trial 3 + 1 rounds for max |e|, then 3 for the flags "an input is not finite / too large" (not
        # after the last, which stopped)
        n = history.inputs.shape[0]
        assert [f["messages"]["shared_sent"] for f in facts] == [(n - 1) * (3 + 1 + 3) + 3 + 1] * 4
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


def test_steps_scaled_to_the_input_limit_are_decided_alike_on_every_agent(tmp_path):
    """Supervised under input_limit 1.15: each agent scales its own step to the limit (its own row), every
    agent takes the same decisions from the shared flags, and the deployed run is the centralised one."""
    exp = experiment(scenario(tmp_path, K=12, extra="[safety]\ninput_limit = 1.15\n"))
    central = exp.run()
    assert central.metadata["stop_reason"] == "completed" and np.abs(central.inputs).max() <= 1.15
    history, check, facts = deployed(exp, tmp_path / "dep")
    actions = {a for _, a in assert_equal_runs(central, history, check, facts)}
    assert "input" in actions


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
    # from a set of sources: the largest distance to the nearest one
    assert flood_rounds(10, chain, sources=[0]) == 9 and flood_rounds(10, chain, sources=[0, 9]) == 4
    assert flood_rounds(10, directed_ring, sources=[3]) == 5 and flood_rounds(10, chain, sources=range(10)) == 0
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


@pytest.mark.parametrize("sharing", ["broadcast", "flood"])
def test_an_agent_whose_identification_fails_stops_every_agent_with_its_reason(sharing, tmp_path):
    """Agent 3's actuator is dead (its output never moves): its N-step identification refuses Assumption 2.
    It says so before it leaves, and every other agent, waiting for it (or for an agent waiting for it) in the
    max-consensus of the noise probes, stops with agent 3's reason instead of waiting out its timeout; along
    the chain 1-2-3-4 an agent that is not agent 3's neighbour hears it from one that is."""
    exp = experiment(scenario(tmp_path, K=4))
    sc = exp.scenario
    M, N = sc.n_agents, sc.horizon
    plants = [FunctionAgentPlant(lambda u: np.full(N, 0.3), j, N, name="dead") if j == 2 else
              SimulatedAgentPlant(sc.agents[j], j, M, N, sc.noise, exp.seed) for j in range(M)]
    agents = agent_threads.deployed_agents(exp, tmp_path, "failing", plants, sharing=sharing, timeout=600.0)
    with pytest.raises(AssertionError) as failed:
        agent_threads.run_threads(agents)
    errors = failed.value.args[0]
    assert len(errors) == M, errors          # every agent stopped (none is still waiting)
    own = [str(e) for e in errors if not str(e).startswith("the run stopped")]
    assert len(own) == 1 and ("Assumption 2" in own[0] or "IOCP" in own[0]), errors
    others = [str(e) for e in errors if str(e).startswith("the run stopped")]
    assert len(others) == M - 1 and all(e == f"the run stopped: agent 3: {own[0]}" for e in others), errors
