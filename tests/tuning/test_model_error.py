"""Model error in the choice and the forecast: its estimate, robust scoring, auto's validation, the band of check."""

import dataclasses
import re

import numpy as np
import pytest

from conftest import EX1_B, SMALL_SCENARIO, ex1_A, ex1_c, write_scenario
from masilc import ILCProblem, LTVAgent, MultiAgentSystem, RunOptions, identify, run
from masilc.cli import main
from masilc.experiment import experiment
from masilc.identification.diagnostics import estimated_noise
from masilc.identification.model_error import LARGE, ModelError, identification_error, validation_error
from masilc.scenario import load_scenario
from masilc.system.noise import GaussianNoise
from masilc.tuning import AutoLaw, recommend


def scaled_agents(ex1, factor):
    """Example 1's agents (eqs. 5.1-5.4) with the input gain b scaled: the plant is ``factor`` x the nominal model."""
    return [LTVAgent(A=ex1_A, b=factor * EX1_B, c=(lambda t, j=j: ex1_c(j, t))) for j in range(4)]


@pytest.fixture(scope="module")
def ex1_model(ex1):
    return identify(MultiAgentSystem(ex1.agents, ex1.N), ex1.u0)


def test_validation_measures_a_gain_error_exactly(ex1, ex1_model):
    G = ex1_model.lifted
    rng = np.random.default_rng(1)
    u0 = np.full((4, ex1.N), ex1.u0)
    du = 0.3 * rng.normal(size=u0.shape)
    y0 = np.einsum("jts,js->jt", G, u0)
    y1 = np.einsum("jts,js->jt", 1.2 * G, u0 + du) - np.einsum("jts,js->jt", 0.2 * G, u0)   # Δy = 1.2 G Δu
    err = validation_error(ex1_model, u0, y0, u0 + du, y1, trial=1)
    np.testing.assert_allclose(err.validation, 0.2, rtol=1e-9)
    assert err.large and err.relative == pytest.approx(0.2)
    # σ_val: the residual 0.2 G Δu explained by independent entries, written out per agent
    for j in range(4):
        r = 0.2 * G[j] @ du[j]
        reach = np.mean([np.sum(du[j, :t + 1] ** 2) for t in range(ex1.N)])
        assert err.validation_sigma[j] == pytest.approx(np.sqrt(np.mean(r ** 2) / reach), rel=1e-9)
    assert err.sigma.shape == (4, ex1.N)
    # the exact model: no error
    exact = validation_error(ex1_model, u0, y0, u0 + du, np.einsum("jts,js->jt", G, u0 + du), trial=1)
    assert exact.relative < 1e-9 and not exact.large


def test_noise_alone_is_not_a_model_error(ex1, ex1_model):
    G = ex1_model.lifted
    rng = np.random.default_rng(2)
    u0 = np.full((4, ex1.N), ex1.u0)
    du = 0.3 * rng.normal(size=u0.shape)
    chi = 0.05
    base = ModelError(noise_std=chi, standard_error=np.zeros((4, ex1.N)))
    y0 = np.einsum("jts,js->jt", G, u0) + chi * rng.normal(size=u0.shape)
    y1 = np.einsum("jts,js->jt", G, u0 + du) + chi * rng.normal(size=u0.shape)
    assert validation_error(ex1_model, u0, y0, u0 + du, y1, base=base).relative == 0.0


def test_q1_identification_estimates_the_noise_from_its_own_trials(ex1):
    noisy = MultiAgentSystem(ex1.agents, ex1.N, noise=GaussianNoise(0.02), rng=np.random.default_rng(4))
    ident = identify(noisy, ex1.u0, 1.0, 1)
    assert ident.variance is None                      # Q = 1: no repeated experiments
    assert estimated_noise(ident) == pytest.approx(0.02, rel=0.1)
    se = identification_error(ident).standard_error
    np.testing.assert_allclose(se, np.sqrt(2.0) * estimated_noise(ident) / 1.0)   # Theorem 3 with Q = 1, δ = 1


def test_robust_scoring_prefers_a_robust_law_when_the_model_error_is_large(ex1, ex1_model):
    problem = ILCProblem(ex1.reference, ex1.topology, ex1.u0)
    K = 30
    on_model = recommend(problem, ex1_model, iterations=K, tolerance=1e-3)
    eps = 0.3
    error = ModelError(noise_std=0.0, standard_error=np.zeros((4, ex1.N)), validation=np.full(4, eps),
                       validation_sigma=np.zeros(4), validated_at=1)
    assert error.large and eps > LARGE
    robust = recommend(problem, ex1_model, iterations=K, tolerance=1e-3, model_error=error)
    assert robust.robust is not None and robust.choice != on_model.choice
    assert "model error" in robust.reason and "plants drawn within it" in robust.reason
    # on a plant within the error (input gain 1 + 2 eps of the model's), simulated independently of the forecast
    plant = MultiAgentSystem(scaled_agents(ex1, 1.0 + 2 * eps), ex1.N)
    peaks = {}
    for name, law in (("fragile", on_model.choice), ("robust", robust.choice)):
        h = run(plant, problem, law=law, identification=ex1_model, supervision=False,
                options=RunOptions(iterations=K, analysis=False))
        te = h.true_error_max.max(axis=1)
        peaks[name] = float(te.max() / te[0]) if np.all(np.isfinite(te)) else np.inf
    assert peaks["fragile"] > 1.05 >= peaks["robust"]


def test_auto_validates_on_its_first_trial_and_chooses_again_on_a_large_error(ex1, ex1_model):
    problem = ILCProblem(ex1.reference, ex1.topology, ex1.u0)
    law = AutoLaw(iterations=12, tolerance=1e-3, families=("paper", "gradient", "norm-optimal", "polynomial"))
    exact = run(MultiAgentSystem(ex1.agents, ex1.N), problem, law=law, identification=ex1_model,
                supervision=False, options=RunOptions(iterations=12, analysis=False))
    decisions = exact.metadata["law_choice"]["decisions"]
    assert len(decisions) == 1 and "k = 1: validation" in decisions[0] and "choice kept" in decisions[0]
    off = run(MultiAgentSystem(scaled_agents(ex1, 0.5), ex1.N), problem, law=law, identification=ex1_model,
              supervision=False, options=RunOptions(iterations=12, analysis=False))
    choice = off.metadata["law_choice"]
    assert "large; law chosen again from k = 1" in choice["decisions"][0]
    assert choice["model_error"]["validation"] == pytest.approx([0.5] * 4, rel=1e-6)   # Δy = 0.5 G Δu exactly
    assert choice["first"]["law"] != choice["law"]
    assert AutoLaw(iterations=3, validate=False).validate is False


def predicted(capsys, path):
    assert main(["check", path, "--predict"]) == 0
    out = capsys.readouterr().out
    band = re.search(r"forecast of the true max \|e\| at k = (\d+): median (\S+), 10-90 % band \[(\S+), (\S+)\] "
                     r"over (\d+) plants", out)
    alone = re.search(r"on the model alone \(no noise, no model error\): .* (\S+) at k = (\d+); max \|u\|", out)
    assert band and alone, out
    return [float(band.group(i)) for i in (2, 3, 4)], float(alone.group(1)), out


def test_check_predict_shows_a_band_that_is_the_point_without_noise_or_model_error(tmp_path, capsys):
    (median, low, high), alone, out = predicted(capsys, write_scenario(tmp_path, SMALL_SCENARIO))
    assert low == median == high == pytest.approx(alone, rel=1e-9, abs=1e-300)
    noisy = SMALL_SCENARIO + '[noise]\nkind = "gaussian"\nstd = 0.05\nseed = 1\n[identification]\ndelta = 1.0\nrepeats = 1\n'
    (median, low, high), alone, out = predicted(capsys, write_scenario(tmp_path, noisy))
    assert low < high and low <= median <= high
    assert "noise std 0.0" in out and "validated at trial 1" in out
    # the runs the band stands for: the scenario run under fresh noise (its identification included)
    sc = load_scenario(write_scenario(tmp_path, noisy))
    finals = [float(np.asarray(experiment(dataclasses.replace(sc, seed=seed)).run(
        stop_at_tolerance=False, analysis=False).true_error_max).max(axis=1)[-1]) for seed in range(8)]
    assert low <= float(np.median(finals)) <= high
