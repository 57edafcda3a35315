"""Law auto deployed: its choice commissioned by a coordinator, its learning on every agent.

The agents' N-step estimates stack into the centralised model bit for bit; a deployed run with law auto (its
choice, its validation trials and its re-choices made by the coordinator with masilc run's own function)
equals masilc run's, with and without the supervisor.  Agents run as threads with their own Zenoh sessions
(as in test_deploy_supervised.py), and once as processes through ``masilc deploy``.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

pytest.importorskip("zenoh")

import agent_threads  # noqa: E402
from agent_threads import EXAMPLE1_AGENTS, EXAMPLE1_TOPOLOGY, assert_same_signals, run_and_deploy  # noqa: E402
from conftest import SMALL_SCENARIO, write_scenario  # noqa: E402
from masilc.cli import main  # noqa: E402
from masilc.deploy.auto import (AutoChoice, ProbedNStepDesign, SessionKeeper, assembled_model,  # noqa: E402
                                model_request)
from masilc.deploy.commission import CommissionError, Coordinator, decode, encode  # noqa: E402
from masilc.deploy.endpoints import session_config  # noqa: E402
from masilc.deploy.launch import free_ports  # noqa: E402
from masilc.deploy.local import SimulatedAgentPlant, agent_view, check_distributed  # noqa: E402
from masilc.errors import MasilcError  # noqa: E402
from masilc.experiment import experiment  # noqa: E402
from masilc.identification.diagnostics import NoiseProbe  # noqa: E402
from masilc.identification.model import DEFAULT_MEMORY  # noqa: E402
from masilc.laws.base import make_law  # noqa: E402
from masilc.scenario import load_scenario  # noqa: E402
from masilc.system.simulator import MultiAgentSystem  # noqa: E402

#: Example 1's graph and agents at N = 16, with noise and Q = 2 (variances, noise diagnostics).
SCENARIO = """
name = "auto"
horizon = 16
iterations = {K}
[reference]
expr = "1.1*sin(pi*t/8) + 0.25*cos(pi*t/8)"
""" + EXAMPLE1_TOPOLOGY + """{noise}
[identification]
delta = 1.0
repeats = 2
[law]
kind = "auto"
{extra}
""" + EXAMPLE1_AGENTS
NOISE = '[noise]\nkind = "gaussian"\nstd = 0.002\nseed = 5'


def scenario(tmp_path, K=6, noise=NOISE, extra=""):
    path = tmp_path / "s.toml"
    path.write_text(SCENARIO.format(K=K, noise=noise, extra=extra))
    return load_scenario(path)


def agent_models(exp):
    """Every agent's own N-step estimate and its request, as a deployed agent makes them on its own plant."""
    sc = exp.scenario
    M, N = sc.n_agents, sc.horizon
    metas, arrays, models = [], [], []
    for j in range(M):
        view = agent_view(exp, j)
        plant = SimulatedAgentPlant(sc.agents[j], j, M, N, sc.noise, exp.seed)
        keeper = SessionKeeper()
        design = ProbedNStepDesign(delta=view.design.delta, repeats=view.design.repeats, keeper=keeper)
        keep = 16 * design.repeats * M * N <= DEFAULT_MEMORY // 4
        session = design.session(view.u0[None], lifted="full", keep_experiments=keep)
        while not session.done:
            session.record(plant.run(session.next_input()[0])[0][None, None])
        model = session.result()
        meta, arr = model_request(model, keeper.probe(model), view.u0)
        metas.append(meta)
        arrays.append(arr)
        models.append(model)
    return metas, arrays, models


def centralised_model(exp):
    camp = exp.campaign()
    plant = exp.plant()
    while camp.phase == "identification":
        camp.run_batch(plant, camp.pending_inputs())
    return camp.identification


def test_the_agents_requests_stack_into_what_the_choice_reads_of_the_centralised_model(tmp_path):
    """Every part of the centralised N-step model the choice reads is the stacked requests' bit for bit (the base
    trials by their mean, which the forecasts start from); the single-experiment estimates are not sent, and the
    choice made on the stacked model is the one made on the centralised model."""
    exp = experiment(scenario(tmp_path))
    central = centralised_model(exp)
    metas, arrays, _ = agent_models(exp)
    stacked = assembled_model(metas, arrays)
    assert central.experiments is not None and stacked.experiments is None
    assert np.array_equal(stacked.base_outputs.mean(axis=0), central.base_outputs.mean(axis=0))
    for f in dataclasses.fields(central):
        if f.name in ("experiments", "base_outputs"):
            continue
        a, b = getattr(stacked, f.name), getattr(central, f.name)
        if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
            assert a is not None and b is not None and a.shape == b.shape and np.array_equal(a, b), f.name
        else:
            assert a == b, f.name
    assert central.variance is not None and central.diagnostics["noise_std"] is not None
    # a request carries G_j's lower triangle, not the N x N block, and N numbers of its base trials
    assert arrays[0]["markov"].size == 16 * 17 // 2 and arrays[0]["base_output"].shape == (16,)
    assert "experiments" not in arrays[0]
    U0 = np.stack([a["u0"] for a in arrays])
    assert np.array_equal(U0, exp.problem.u0)
    a, b = (exp.law.init(exp.problem, m, safeguards=exp.safeguards) for m in (central, stacked))
    assert a.law.to_dict() == b.law.to_dict() and a.recommendation.reason == b.recommendation.reason


def test_stacked_noise_probes_equal_one_probe_of_all_agents():
    """Pooled over the agents, the drift test of one probe (its largest ratio) is that of the stacked probes."""
    rng = np.random.default_rng(3)
    M, N = 3, 7
    whole, parts = NoiseProbe(M), [NoiseProbe(1) for _ in range(M)]
    base = rng.normal(size=(M, N))
    drift = np.array([0.0, 0.0, 0.4])   # agent 3 drifts between trials: the pooled test switches every agent
    for s in range(1, N):
        out = base + rng.normal(scale=0.01, size=(M, N)) + drift[:, None] * s
        whole.add(s, out, base)
        for j, p in enumerate(parts):
            p.add(s, out[j:j + 1], base[j:j + 1])
    stacked = NoiseProbe.stacked(parts)
    assert np.array_equal(stacked.noise_std(), whole.noise_std())
    assert stacked.drift() == whole.drift() and whole.drift() is not None
    assert parts[0].drift() is None          # agent 1 alone does not drift: only the pooled probe says so
    with pytest.raises(ValueError, match="same trials"):
        NoiseProbe.stacked([parts[0], NoiseProbe(1)])


def test_commissioning_messages_round_trip_and_refusals():
    data = encode("run-1", 3, 2, "observe", {"ref": 1, "k": 4}, {"u": np.arange(3.0), "y": np.ones((2, 2))})
    header, arrays = decode(data)
    assert header["seq"] == 3 and header["agent"] == 2 and header["meta"] == {"ref": 1, "k": 4}
    assert np.array_equal(arrays["u"], np.arange(3.0)) and arrays["y"].shape == (2, 2)
    for bad in (b"nonsense", data[:-8], data + b"\0" * 8, data.replace(b'"observe"', b'"Observe"')):
        with pytest.raises(CommissionError):
            decode(bad)


# -- deployed runs with law auto --------------------------------------------------------

class Stiffened:
    """The plant's outputs scaled by ``gain`` after the identification (a plant unlike its model).

    ``of(j)`` is agent j's own plant (a deployed agent's), the object itself the centralised plant of all agents.
    """

    def __init__(self, scenario, trials: int, gain: float):
        self.sc, self.trials, self.gain = scenario, trials, gain
        self.system = MultiAgentSystem(list(scenario.agents), scenario.horizon)
        self.n_agents, self.horizon = scenario.n_agents, scenario.horizon
        self.count = 0

    def run_trials(self, U):
        U = np.asarray(U, dtype=float)
        y = self.system.noise_free_outputs(U)
        for b in range(U.shape[0]):
            if self.count + b >= self.trials:
                y[b] = y[b] * self.gain
        self.count += U.shape[0]
        return y

    def of(self, j):
        outer = self

        class Agent:
            simulated, trials = True, 0

            def __init__(self):
                self.system = MultiAgentSystem([outer.sc.agents[j]], outer.horizon)

            def noise_free(self, u):
                return self.system.noise_free_outputs(np.asarray(u, dtype=float)[None, None])[0, 0]

            def skip(self, trials):
                self.trials += trials

            def run(self, u):
                y = self.noise_free(u)
                if self.trials >= outer.trials:
                    y = y * outer.gain
                self.trials += 1
                return y, y

        return Agent()


def deployed(exp, folder, plants=None):
    """The agents as threads with their own Zenoh sessions, the coordinator as one more; merged results."""
    hub = f"tcp/127.0.0.1:{free_ports(1)[0]}"
    coordinator = Coordinator.open(session_config([hub], []), "auto", exp.scenario.n_agents,
                                   AutoChoice(exp.law, exp.problem, exp.safeguards))
    try:
        history, check, facts = agent_threads.deployed(exp, folder, "auto", plants, also_connect=[hub])
    finally:
        coordinator.close()
    return history, check, facts, coordinator


@pytest.mark.parametrize("supervised", [True, False], ids=["supervised", "unsupervised"])
def test_deployed_auto_equals_masilc_run_choice_and_decisions_included(supervised, tmp_path):
    extra = "" if supervised else "[supervision]\nenabled = false"
    exp = experiment(scenario(tmp_path, extra=extra))
    assert exp.supervision.enabled == supervised
    central = exp.run()
    history, check, facts, coordinator = deployed(exp, tmp_path / "dep")
    assert_same_signals(central, history, check)
    choice = central.metadata["law_choice"]
    assert history.metadata["law_choice"] == choice
    final = coordinator.handler.final()
    assert final["law"] == choice["law"] and final["decisions"] == choice.get("decisions", [])
    if supervised:
        assert check["decision_mismatch"] == 0
    # one choice, then one validation request per learning step while the validation runs
    by_kind = coordinator.facts()["by_kind"]
    assert by_kind["choice"]["requests"] == 1
    assert by_kind["observe"]["requests"] == history.iterations   # steps from trials 0 .. K - 1
    assert all(f["commissioning"]["requests"] == 1 + history.iterations for f in facts)


def test_a_plant_unlike_its_model_is_chosen_for_again_as_masilc_run_chooses(tmp_path):
    """After the identification the plant's gain is 1.3 x: auto's validation finds the model error large and
    chooses again (twice, its limit); the coordinator's re-choices are masilc run's, and so are the inputs."""
    exp = experiment(scenario(tmp_path, K=6, noise="", extra="[supervision]\nenabled = false"))
    trials = exp.design.n_trials(exp.scenario.horizon)
    camp = exp.campaign()
    camp.drive(Stiffened(exp.scenario, trials, 1.3))
    central = camp.history()
    decisions = central.metadata["law_choice"]["decisions"]
    assert sum("law chosen again" in d for d in decisions) == 2
    plants = Stiffened(exp.scenario, trials, 1.3)
    history, check, facts, coordinator = deployed(exp, tmp_path / "dep",
                                                  plants=[plants.of(j) for j in range(exp.scenario.n_agents)])
    assert_same_signals(central, history, check, ("inputs", "outputs", "consensus"))
    assert history.metadata["law_choice"] == central.metadata["law_choice"]
    rechosen = [m for m in coordinator.facts()["messages"] if "offset" in m]
    assert [m["offset"] for m in rechosen] == [1, 2]


def test_masilc_deploy_with_law_auto_equals_masilc_run_and_lists_the_commissioning(tmp_path, capsys):
    a, b = run_and_deploy(tmp_path, write_scenario(tmp_path, SMALL_SCENARIO + '[law]\nkind = "auto"\n'))
    assert a["metadata"]["law_choice"] == b["metadata"]["law_choice"]
    com = b["metadata"]["deploy"]["commissioning"]
    assert com["choice_mismatch"] == 0
    first = com["messages"][0]
    assert first["kind"] == "choice" and first["law"] == a["metadata"]["law_choice"].get("first", a["metadata"]["law_choice"])["law"]
    assert first["bytes_received"] > 0 and "Markov parameters" in first["carried"]
    assert com["coordinator"]["by_kind"]["observe"]["requests"] == b["iterations"]


def test_what_cannot_be_commissioned_is_refused_in_one_line(tmp_path, capsys):
    comb = write_scenario(tmp_path, SMALL_SCENARIO + '[law]\nkind = "auto"\n[identification]\nmethod = "comb"\nspacing = 2\n')
    assert main(["deploy", comb, "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "law 'auto' cannot run distributed with identification method 'comb'" in err
    assert not (tmp_path / "out").exists()
    paper = write_scenario(tmp_path, SMALL_SCENARIO)
    assert main(["coordinate", paper, "--out", str(tmp_path / "c")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "has no design-time choice to commission" in err
    with pytest.raises(MasilcError, match="inside another law"):
        check_distributed(dataclasses.replace(make_law("averaged"), base=make_law("auto")))
