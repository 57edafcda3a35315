"""Laws under measurement noise: iterate averaging, the wake-up gate, the Monte Carlo forecast, auto's choice."""

import numpy as np
import pytest

from masilc import GaussianNoise, ILCProblem, IdentificationSpec, LTVAgent, MultiAgentSystem, RunOptions, Topology, run
from masilc.analysis.forecast import forecast
from masilc.analysis.noise_forecast import noisy_forecast
from masilc.identification.auto import AutoDesign
from masilc.identification.comb import CombDesign
from masilc.laws import (AveragedLaw, GatedLaw, MomentumLaw, NormOptimalLaw, ReciprocalIOCPLaw, Schedule,
                         law_from_dict)
from masilc.laws.gated import wake_thresholds
from masilc.tuning.noise_choice import averaging_start, noise_aware
from masilc.scenario import builtin_scenario_path, load_scenario

EX2 = load_scenario(builtin_scenario_path("example2"))


def _ex2_run(law, seed, iterations=120):
    """Example 2 (noise std 0.01) identified by a comb of spacing 4 (5 trials), then ``law``."""
    return run(EX2.plant(seed), EX2.problem(), law=law,
               identification=IdentificationSpec(design=CombDesign(spacing=4, delta=10.0)),
               options=RunOptions(iterations=iterations, analysis=False))


def _ident(plant, problem):
    """The paper's N-step identification, keeping the lifted matrices (no learning trial)."""
    return run(plant, problem, law=NormOptimalLaw(), options=RunOptions(iterations=0, analysis=False)).identification


# ------------------------------------------------------------ averaging

def test_averaging_lowers_the_true_error_floor_on_example_2_at_the_same_seeds():
    K = 120
    for seed in (1, 2, 3):
        constant = _ex2_run(ReciprocalIOCPLaw(), seed, K)
        decreasing = _ex2_run(ReciprocalIOCPLaw(schedule=Schedule("decreasing", k0=30.0)), seed, K)
        averaged = _ex2_run(AveragedLaw(base=ReciprocalIOCPLaw(), start=40, final=K), seed, K)
        floor = constant.true_error_max[60:].max(axis=1).mean()   # the constant gain's floor, after the transient
        assert decreasing.true_error_max[-1].max() < floor
        assert averaged.true_error_max[-1].max() < 0.5 * decreasing.true_error_max[-1].max()
        # the identification trials and the noise are the same: only the learning differs
        assert constant.identification_trials == averaged.identification_trials == 5
        np.testing.assert_array_equal(constant.errors[:41], averaged.errors[:41])


def test_averaged_law_sends_the_mean_of_its_base_iterates_then_holds_it(ex1, ex1_plant):
    problem = ILCProblem(ex1.reference, ex1.topology, ex1.u0)
    ident = _ident(ex1_plant, problem)
    base = MomentumLaw(base=NormOptimalLaw(weight=1e-3), momentum=0.3)
    law = AveragedLaw(base=base, start=2, final=5)
    state, bstate = law.init(problem, ident), base.init(problem, ident)
    rng = np.random.default_rng(4)
    u = ub = np.full((4, ex1.N), ex1.u0)
    iterates = [ub]
    for k in range(5):   # the same measurements for both: the law's own iterates (k < final) are its base's
        y = rng.normal(size=u.shape)
        xi = ex1.P @ (ex1.reference[None] - y)
        u, state = law.step(state, k, u, y, xi)
        ub, bstate = base.step(bstate, k, ub, y, xi)
        iterates.append(ub)
        if k < 4:
            np.testing.assert_array_equal(u, ub)
            ub = u
    np.testing.assert_allclose(u, np.mean(iterates[2:6], axis=0), rtol=1e-13)
    held, _ = law.step(state, 5, u, rng.normal(size=u.shape), rng.normal(size=u.shape))
    np.testing.assert_array_equal(held, u)


def test_averaging_start_balances_the_transient_and_the_noise():
    d = 1.0 * 0.5 ** np.arange(101)                 # a geometric transient, K = 100
    assert averaging_start(d, 0.0, 100) == int(np.argmin([d[s:].mean() for s in range(100)]))
    assert averaging_start(np.zeros(101), 0.01, 100) == 0  # nothing to wait for: average everything
    s = averaging_start(d, 0.01, 100)
    assert 0 < s < 30                               # waits for the transient, keeps most of the budget


# ------------------------------------------------------------ the wake-up gate

def _identical_agents(noise, seed=5, M=3, N=10):
    agents = [LTVAgent([[0.4]], [1.0], [1.0])] * M
    plant = MultiAgentSystem(agents, N, noise=GaussianNoise(noise) if noise else None, rng=seed)
    # a chain leader -> 1 -> 2 -> 3: agents 2 and 3 see no leader and start at agent 1's output
    adj = np.zeros((M, M))
    for j in range(1, M):
        adj[j, j - 1] = 0.6
    pin = np.zeros(M)
    pin[0] = 0.8
    problem = ILCProblem(np.ones(N), Topology.from_adjacency(adj, pin), u0=0.0)
    return plant, problem


def test_gate_holds_exactly_the_agents_whose_xi_is_noise_only_and_never_regates():
    chi = 0.01
    plant, problem = _identical_agents(chi)
    ident = _ident(plant, problem)
    law = GatedLaw(base=ReciprocalIOCPLaw(), noise_std=chi)
    state = law.init(problem, ident)
    M, N = problem.n_agents, problem.horizon
    u = np.zeros((M, N))
    rng = np.random.default_rng(0)
    y = np.full((M, N), 0.3) + chi * rng.standard_normal((M, N))   # the same true output: e = 0.7 on every agent
    xi = problem.topology.P @ (problem.reference[None] - y)
    u1, state = law.step(state, 0, u, y, xi)
    # agent 1 sees the leader (xi_1 = 0.8 e, far above the noise) and learns; agents 2 and 3 measure noise only
    assert state.awake.tolist() == [True, False, False]
    np.testing.assert_array_equal(u1[1:], u[1:])
    np.testing.assert_allclose(u1[0], xi[0] / ident.iocp[0], rtol=1e-12)
    # once agent 1 has moved, agent 2's xi is significant; agent 3 (behind agent 2, which has not moved) is not
    y2 = y.copy()
    y2[0] = 0.9 + chi * rng.standard_normal(N)
    xi2 = problem.topology.P @ (problem.reference[None] - y2)
    _, state = law.step(state, 1, u1, y2, xi2)
    assert state.awake.tolist() == [True, True, False]
    # an awake agent is never held again: a pure-noise xi moves it
    noise_xi = chi * rng.standard_normal((M, N))
    u3, state = law.step(state, 2, u1, y2, noise_xi)
    assert state.awake.tolist()[:2] == [True, True]
    np.testing.assert_allclose(u3[:2], u1[:2] + noise_xi[:2] / ident.iocp[:2], rtol=1e-12)


def test_gate_threshold_is_the_chi_square_quantile_of_the_noise_of_xi():
    P = np.array([[1.0, 0.0, 0.0], [-0.6, 0.6, 0.0], [0.0, -0.6, 0.6]])
    N, chi, level = 40, 0.02, 0.05
    thr = wake_thresholds(P, N, chi, level)
    rng = np.random.default_rng(1)
    v = chi * rng.standard_normal((20000, 3, N))
    xi = np.einsum("ji,bit->bjt", P, v)            # noise only: xi = -P v (sign irrelevant)
    alarms = (np.sum(xi ** 2, axis=2) > thr).mean(axis=0)
    np.testing.assert_allclose(alarms, level, atol=0.006)


def test_gate_changes_nothing_without_noise(ex1, ex1_plant):
    problem = ILCProblem(ex1.reference, ex1.topology, ex1.u0)
    base = NormOptimalLaw(weight=1e-3)
    plain = run(ex1_plant, problem, law=base, options=RunOptions(iterations=6, analysis=False))
    gated = run(ex1_plant, problem, law=GatedLaw(base=base), options=RunOptions(iterations=6, analysis=False))
    np.testing.assert_array_equal(plain.inputs, gated.inputs)


# ------------------------------------------------------------ per-agent path, round trip

@pytest.mark.parametrize("law", [
    AveragedLaw(base=NormOptimalLaw(weight=1e-3), start=1, final=3),
    GatedLaw(base=MomentumLaw(base=NormOptimalLaw(weight=1e-3), momentum=0.3), noise_std=0.05),
    AveragedLaw(base=GatedLaw(base=ReciprocalIOCPLaw(gain=0.7), noise_std=0.05), start=0, final=2),
], ids=lambda law: law.describe()[:40])
def test_per_agent_path_equals_vectorised_path(law):
    plant, problem = _identical_agents(0.05, M=3, N=8)
    ident = _ident(plant, problem)
    state = law.init(problem, ident)
    M = problem.n_agents
    agents = [law.agent_state(state, j) for j in range(M)]
    u = u_ag = np.zeros((M, problem.horizon))
    for k in range(5):
        y = plant.run_trials(u[None])[0]
        xi = problem.topology.P @ (problem.reference[None] - y)
        u_next, state = law.step(state, k, u, y, xi)
        rows = []
        for j in range(M):
            row, agents[j] = law.agent_step(agents[j], k, u_ag[j], y[j], xi[j])
            rows.append(row)
        u_ag = np.array(rows)
        np.testing.assert_allclose(u_ag, u_next, rtol=1e-12, atol=1e-15)
        u = u_next
    assert law_from_dict(law.to_dict()) == law


# ------------------------------------------------------------ Monte Carlo forecast and auto's choice

def test_noisy_forecast_without_noise_is_the_forecast_and_with_noise_shows_the_floor(ex1, ex1_plant):
    problem = ILCProblem(ex1.reference, ex1.topology, ex1.u0)
    ident = _ident(ex1_plant, problem)
    law = NormOptimalLaw(weight=1e-4)
    clean = noisy_forecast(law, problem, ident, 30, 0.0, sequences=2)
    np.testing.assert_allclose(clean.error_max[0], forecast(law, problem, ident, 30).error_max, rtol=1e-12)
    noisy = noisy_forecast(law, problem, ident, 60, 0.01, sequences=3, seed=1)
    assert noisy.error_max.shape == (3, 61)
    assert 0.005 < noisy.final < 0.2                 # a constant gain keeps a floor of the noise's order
    again = noisy_forecast(law, problem, ident, 60, 0.01, sequences=3, seed=1)
    np.testing.assert_array_equal(noisy.error_max, again.error_max)


def test_noise_aware_choice_prefers_averaging_on_example_2():
    hist = run(EX2.plant(3), EX2.problem(),
               identification=IdentificationSpec(design=CombDesign(spacing=4, delta=10.0)),
               options=RunOptions(iterations=0, analysis=False))
    choice = noise_aware(ReciprocalIOCPLaw(), EX2.problem(), hist.identification, 100, 0.01, sequences=2)
    finals = {label: f.final for label, _, f in choice.variants}
    assert isinstance(choice.law, AveragedLaw) and "averaged" in choice.label
    assert finals[choice.label] == min(finals.values()) < 0.5 * finals["as chosen"]
    assert any("under noise" in n for n in choice.notes)


def test_a_residual_at_the_rounding_level_is_not_noise_and_auto_under_noise_does_not_blow_up():
    from conftest import hidden_case

    from masilc.tuning import AutoLaw
    from masilc.tuning.noise_choice import is_measurement_noise

    plant, problem = hidden_case(1)
    ident = _ident(plant, problem)
    assert not is_measurement_noise(1e-9, problem, ident) and is_measurement_noise(1e-4, problem, ident)
    choice = noise_aware(ReciprocalIOCPLaw(), problem, ident, 20, 1e-9)
    assert choice.law == ReciprocalIOCPLaw() and "rounding" in choice.notes[0]
    noisy = MultiAgentSystem(plant.agents, problem.horizon, noise=GaussianNoise(0.01), rng=2)
    hist = run(noisy, problem, law=AutoLaw(iterations=30),
               identification=IdentificationSpec(design=AutoDesign(delta=1.0)),
               options=RunOptions(iterations=30, analysis=False))
    e = hist.true_error_max.max(axis=1)
    assert np.all(np.isfinite(e)) and e[-1] < 0.5 * e[0] and e.max() <= 1.05 * e[0]
