"""The plausible plant: Ĝ shrunk where its noise explains it, and the choice scored on it instead of on Ĝ.

The truth is known here (linear agents: a noise-free N-step identification is their exact lifted
matrix), so every comparison is against the plant itself, not against the code's own forecast.
"""

import dataclasses

import numpy as np
import pytest

from masilc import ILCProblem, LTVAgent, MultiAgentSystem, Topology, identify
from masilc.analysis.forecast import forecast
from masilc.identification.model_error import ModelError, identification_error, plausible_plant
from masilc.laws import NormOptimalLaw, ReciprocalIOCPLaw
from masilc.system.noise import GaussianNoise
from masilc.tuning import recommend

N = 60
POLES = (0.5, 0.6, 0.4)


def agents():
    """Three first-order agents x(t+1) = a x(t) + u(t), y = x: Markov parameters a^l, dead after ~20 lags."""
    return [LTVAgent(A=[[a]], b=[1.0], c=[1.0]) for a in POLES]


def topology():
    L = np.array([[0.5, -0.5, 0.0], [-0.5, 1.0, -0.5], [0.0, -0.5, 0.5]])
    return Topology(L, np.array([0.5, 0.0, 0.5]))


@pytest.fixture(scope="module")
def truth():
    return identify(MultiAgentSystem(agents(), N), 0.0)


@pytest.fixture(scope="module")
def noisy():
    """One N-step identification (Q = 1, δ = 1) under noise std 0.08: entry standard error √2·0.08 = 0.11, so a
    60 x 60 lower triangle of noise has a 2-norm several times the plant's."""
    plant = MultiAgentSystem(agents(), N, noise=GaussianNoise(0.08), rng=np.random.default_rng(3))
    return identify(plant, 0.0, 1.0, 1)


def test_shrinks_the_lags_of_pure_noise_and_keeps_the_measured_ones(truth, noisy):
    G, Gh = np.asarray(truth.lifted), np.asarray(noisy.lifted)
    error = identification_error(noisy)
    sigma = float(np.max(error.standard_error))
    assert sigma == pytest.approx(np.sqrt(2) * 0.08, rel=0.15)
    p = plausible_plant(noisy, error)
    for j in range(3):
        raw = np.linalg.norm(Gh[j] - G[j], 2)
        shrunk = np.linalg.norm(p.lifted[j] - G[j], 2)
        assert raw > 1.2 * np.linalg.norm(G[j], 2)   # Ĝ_j is mostly noise ...
        assert shrunk < 0.3 * raw                    # ... the plausible plant is far closer to the plant
    lags = np.arange(N)[:, None] - np.arange(N)[None, :]
    dead = lags >= 20                                # a^20 < 1e-4: nothing but noise in Ĝ there
    assert np.sqrt(np.mean(Gh[:, dead] ** 2)) == pytest.approx(sigma, rel=0.1)
    assert np.sqrt(np.mean(p.lifted[:, dead] ** 2)) < 0.25 * sigma
    # the diagonal (1, measured 9 sigma above its noise) is kept to its noise, not shrunk towards 0
    diag = np.diagonal(p.lifted, axis1=1, axis2=2)
    assert np.abs(diag - 1.0).max() < 3 * sigma and abs(diag.mean() - 1.0) < sigma
    assert np.all(p.lifted[:, lags < 0] == 0.0)     # causal, as Ĝ
    assert np.all(p.spread <= sigma * (1 + 1e-9)) and np.all(p.spread[:, lags < 0] == 0.0)   # never wider than Ĝ's


def test_no_noise_or_a_banded_design_no_plausible_plant(truth, noisy):
    error = ModelError(noise_std=0.0, standard_error=np.zeros((3, N)))
    assert plausible_plant(truth, error) is None
    # a design that estimated 5 lags only: its band is its own prior, its entries' errors are its least squares'
    assert plausible_plant(dataclasses.replace(noisy, bandwidth=5), identification_error(noisy)) is None
    assert plausible_plant(dataclasses.replace(noisy, bandwidth=N), identification_error(noisy)) is not None


def _final_on(lifted, base, law, problem, model, K):
    """The noise-free max|e| after K iterations of ``law`` (initialised on ``model``) run on ``lifted``."""
    on = dataclasses.replace(model, lifted=lifted, base_outputs=base[None], base_estimate=None)
    f = forecast(law, problem, on, K, state=law.init(problem, model))
    return f.final, f.never_above_initial


def test_scoring_on_the_plausible_plant_ranks_laws_as_the_plant_does(truth, noisy):
    """The paper's diagonal law (γ = 1/2) against a near inverse of Ĝ (norm-optimal, tiny weight): on Ĝ the near
    inverse looks perfect and the paper's law rises above the initial error; on the plant it is the other way round
    (the inverse of Ĝ's noise blows up), and the plausible plant says so."""
    K = 20
    problem = ILCProblem(np.sin(np.pi * np.arange(1, N + 1) / 30.0), topology(), 0.0)
    paper, inverse = ReciprocalIOCPLaw(gain=0.5), NormOptimalLaw(weight=1e-6)
    y0 = np.asarray(truth.base_outputs)[0]
    y0_hat = np.asarray(noisy.base_outputs)[0]
    p = plausible_plant(noisy, identification_error(noisy))
    true_paper, safe_paper = _final_on(truth.lifted, y0, paper, problem, noisy, K)
    true_inverse, _ = _final_on(truth.lifted, y0, inverse, problem, noisy, K)
    assert safe_paper and true_paper < 0.01 * true_inverse                     # the plant: paper's law is better
    hat_paper, safe_hat = _final_on(noisy.lifted, y0_hat, paper, problem, noisy, K)
    hat_inverse, _ = _final_on(noisy.lifted, y0_hat, inverse, problem, noisy, K)
    assert hat_inverse < hat_paper and not safe_hat                            # Ĝ: the opposite
    pl_paper, safe_pl = _final_on(p.lifted, y0_hat, paper, problem, noisy, K)
    pl_inverse, _ = _final_on(p.lifted, y0_hat, inverse, problem, noisy, K)
    assert safe_pl and pl_paper < 0.01 * pl_inverse                                # the plausible plant: as the plant


def test_recommend_says_it_scores_on_the_plausible_plant(truth, noisy):
    K = 30
    problem = ILCProblem(np.sin(np.pi * np.arange(1, N + 1) / 30.0), topology(), 0.0)
    rec = recommend(problem, noisy, iterations=K)
    assert any(n.startswith("forecasts run on the plausible plant") for n in rec.notes)
    # the law chosen does on the plant (noise-free, simulated on the true lifted matrices) what it was chosen for:
    # it never rises above the initial error and ends below half of it
    y0 = np.asarray(truth.base_outputs)[0]
    final, safe = _final_on(truth.lifted, y0, rec.choice, problem, noisy, K)
    initial = float(np.abs(problem.reference[None, :] - y0).max())
    assert safe and final < 0.5 * initial
    # without noise there is nothing to shrink, and the notes do not claim it
    clean = recommend(problem, truth, iterations=K)
    assert not any("plausible plant" in n for n in clean.notes)
