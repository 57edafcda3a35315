"""Plant faults deployed: each agent draws the [faults] initial shifts and disturbances of its own trials as the
centralised plant draws them for all agents, so its outputs are the centralised plant's row, bit for bit, and a
deployed run equals masilc run's; saturation is refused in one line."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("zenoh")

from agent_threads import assert_same_signals, run_and_deploy  # noqa: E402
from conftest import SMALL_SCENARIO, write_scenario  # noqa: E402
from test_deploy_supervised import assert_equal_runs, deployed, scenario  # noqa: E402
from masilc.cli import main  # noqa: E402
from masilc.deploy.faulted import FaultedAgentPlant, simulated_agent_plant  # noqa: E402
from masilc.deploy.local import agent_view  # noqa: E402
from masilc.deploy.noise import pooled_noise  # noqa: E402
from masilc.experiment import experiment  # noqa: E402
from masilc.laws.base import make_law  # noqa: E402

FAULTS = {
    "output": '[faults]\nseed = 7\ninitial_shift = {{ std = 0.01 }}\n'
              'disturbance = {{ std = 0.003, repeating = "0.02*sin(pi*t/6)", where = "output" }}',
    "input": '[faults]\nseed = 7\ninitial_shift = {{ bound = 0.02 }}\n'
             'disturbance = {{ std = 0.01, where = "input" }}',
}


@pytest.mark.parametrize("where", sorted(FAULTS))
def test_each_agent_s_faulted_trials_are_the_centralised_plant_s_row(where, tmp_path):
    exp = experiment(scenario(tmp_path, extra=FAULTS[where].format()))
    sc = exp.scenario
    M, N = sc.n_agents, sc.horizon
    central = exp.plant()
    agents = [simulated_agent_plant(exp, j) for j in range(M)]
    assert all(isinstance(a, FaultedAgentPlant) for a in agents)
    rng = np.random.default_rng(0)
    for i in range(5):
        U = 0.1 + rng.normal(size=(M, N))
        Y = central.run_trials(U[None])[0]
        true = central.noise_free_outputs(U[None])[0]
        for j, a in enumerate(agents):
            y, t = a.run(U[j])
            assert np.array_equal(y, Y[j]) and np.array_equal(t, true[j]), (i, j)
    # the faults change the outputs (an independent check that they are there at all)
    plain = experiment(scenario(tmp_path)).plant()
    assert not np.array_equal(plain.noise_free_outputs(U[None])[0], true)
    # a resumed agent skips trials and draws the next trial's faults
    late = simulated_agent_plant(exp, 2)
    late.skip(5)
    U = 0.1 + rng.normal(size=(M, N))
    assert np.array_equal(late.run(U[2])[0], central.run_trials(U[None])[0][2])


@pytest.mark.parametrize("supervised", [True, False], ids=["supervised", "unsupervised"])
def test_a_deployed_run_with_plant_faults_equals_masilc_run(supervised, tmp_path):
    """Supervised, the shifts make the trials drift (the noise and drift test pooled over the agents,
    deploy.noise), and with these draws an agent whose step was held predicts no change and measures one: a
    prediction miss of inf, which the max-consensus carries."""
    extra = (FAULTS["output"].format().replace("seed = 7", "seed = 5")
             + ("" if supervised else "\n[supervision]\nenabled = false"))
    exp = experiment(scenario(tmp_path, K=6, extra=extra), law=make_law("paper"))
    central = exp.run()
    plants = [simulated_agent_plant(exp, j) for j in range(exp.scenario.n_agents)]
    if supervised:
        history, check, facts = deployed(exp, tmp_path / "dep", plants=plants)
        assert_equal_runs(central, history, check, facts)
    else:
        history, check, _ = deployed(exp, tmp_path / "dep", plants=plants)
        assert_same_signals(central, history, check)


def test_saturation_and_plant_faults_without_a_seed_are_refused_in_one_line(tmp_path, capsys):
    sat = write_scenario(tmp_path, SMALL_SCENARIO + "[faults]\nseed = 1\nsaturation = { limit = 2.0 }\n")
    assert main(["deploy", sat, "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "saturation cannot run deployed" in err
    assert not (tmp_path / "out").exists()
    unseeded = write_scenario(tmp_path, SMALL_SCENARIO + "[faults]\ninitial_shift = { std = 0.01 }\n")
    assert main(["deploy", unseeded, "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "needs a seed in a deployed run" in err


def test_masilc_deploy_draws_the_faults_of_the_faults_seed_not_the_noise_seed(tmp_path):
    text = (SMALL_SCENARIO + '[noise]\nkind = "gaussian"\nstd = 0.01\nseed = 3\n'
            '[faults]\nseed = 11\ninitial_shift = { std = 0.05 }\ndisturbance = { std = 0.02 }\n')
    run_and_deploy(tmp_path, write_scenario(tmp_path, text))


def test_the_agents_pooled_noise_probes_give_the_centralised_noise_and_drift_test(tmp_path):
    """Initial shifts make the trials drift: every agent's χ̂_j then comes from consecutive trials, which one
    agent's own probe cannot tell; pooled by one max-consensus (deploy.noise), each agent holds the centralised
    χ̂_j and drift test, bit for bit."""
    exp = experiment(scenario(tmp_path, extra=FAULTS["output"].format()))
    sc = exp.scenario
    M = sc.n_agents
    camp, plant = exp.campaign(), exp.plant()
    while camp.phase == "identification":
        camp.run_batch(plant, camp.pending_inputs())
    central = camp.identification.diagnostics
    assert central.get("drift") is not None          # the plant's trials drift
    models, probes = [], []
    for j in range(M):
        agent_plant = simulated_agent_plant(exp, j)
        session = agent_view(exp, j).design.session(exp.problem.u0[[j]], lifted="none")
        while not session.done:
            session.record(agent_plant.run(session.next_input()[0])[0][None, None])
        models.append(session.result())
        probes.append(session.probe)

    class Flood:   # the max-consensus of every agent's numbers, as AgentShared.max returns it
        def __init__(self):
            self.sent = []

        def max(self, values):
            self.sent.append(np.asarray(values, dtype=float))
            return list(values if self.result is None else self.result)

    flood = Flood()
    flood.result = None
    for j in range(M):
        pooled_noise(models[j], probes[j], flood, j, M)
    flood.result = np.max(flood.sent, axis=0)
    own = [m.diagnostics["noise_std"][0] for m in models]
    for j in range(M):
        d = pooled_noise(models[j], probes[j], flood, j, M).diagnostics
        assert d["noise_std"] == [central["noise_std"][j]] and d["drift"] == central["drift"], j
    assert own != central["noise_std"]                 # an agent alone would not have the centralised χ̂_j
