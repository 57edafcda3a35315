"""The validation's error as a causal secant perturbation of Ĝ (masilc.identification.secant)."""

import numpy as np
import pytest

from masilc.analysis.noise_forecast import noisy_forecast
from masilc.identification.model_error import ModelError, validation_error
from masilc.identification.secant import CausalSecant


def _random_causal(rng, M, N):
    return np.tril(rng.normal(size=(M, N, N)))


def test_the_secant_reproduces_the_measured_change_and_is_the_smallest_causal_one():
    rng = np.random.default_rng(3)
    M, N = 3, 12
    G, plant = _random_causal(rng, M, N), _random_causal(rng, M, N)
    u0, du = rng.normal(size=(M, N)), rng.normal(size=(M, N))
    y0, y1 = np.einsum("jts,js->jt", plant, u0), np.einsum("jts,js->jt", plant, u0 + du)
    model = type("Model", (), {"lifted": G, "delta": np.ones(M), "repeats": 1})()
    err = validation_error(model, u0, y0, u0 + du, y1, base=ModelError(noise_std=0.0, standard_error=np.zeros((M, N))))
    E = err.secant.matrices()
    assert np.array_equal(E, np.tril(E))                                    # causal
    np.testing.assert_allclose(np.einsum("jts,js->jt", G + E, du), y1 - y0, atol=1e-10)   # (Ĝ + E) Δu = Δy
    x = rng.normal(size=(M, N))
    np.testing.assert_allclose(err.secant.apply(x), np.einsum("jts,js->jt", E, x), atol=1e-10)
    # row t is the minimum-norm solution of e · Δu[:t+1] = r(t) (a second path: numpy's least squares)
    r = (y1 - y0) - np.einsum("jts,js->jt", G, du)
    for j in range(M):
        for t in range(N):
            row = np.linalg.lstsq(du[j, None, :t + 1], r[j, t:t + 1], rcond=None)[0]
            np.testing.assert_allclose(E[j, t, :t + 1], row, atol=1e-10)


def test_a_plant_without_error_and_pure_noise_give_no_perturbation():
    rng = np.random.default_rng(4)
    M, N, chi = 2, 40, 0.05
    G = _random_causal(rng, M, N)
    model = type("Model", (), {"lifted": G, "delta": np.ones(M), "repeats": 1})()
    u0, du = np.zeros((M, N)), rng.normal(size=(M, N))
    y0 = chi * rng.normal(size=(M, N))
    y1 = np.einsum("jts,js->jt", G, du) + chi * rng.normal(size=(M, N))
    err = validation_error(model, u0, y0, du, y1, base=ModelError(noise_std=chi, standard_error=np.zeros((M, N))))
    assert not np.any(err.secant.residual)


def test_a_forecast_on_the_secant_plant_is_the_forecast_on_the_perturbed_matrices():
    # the product form against the dense plant Ĝ + 2 E handed to the same forecast
    from masilc import ILCProblem
    from masilc.laws.optimal import GradientLaw
    from masilc.system.topology import Topology

    rng = np.random.default_rng(5)
    M, N = 3, 10
    G = _random_causal(rng, M, N) + 3.0 * np.eye(N)[None]
    secant = CausalSecant(residual=0.3 * rng.normal(size=(M, N)), step=rng.normal(size=(M, N)))
    topology = Topology.from_adjacency(np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]]), [1, 0, 0])
    problem = ILCProblem(np.sin(np.arange(1, N + 1) / 3.0), topology, 0.0)
    model = type("Model", (), {"lifted": G, "base_outputs": np.zeros((1, M, N)), "base_estimate": np.zeros((M, N)),
                               "iocp": np.diagonal(G, axis1=1, axis2=2).copy()})()
    law = GradientLaw(gain=0.5)
    with_secant = noisy_forecast(law, problem, model, 8, 0.0, sequences=2, secant=secant, secant_scales=[0.0, 2.0])
    dense = noisy_forecast(law, problem, model, 8, 0.0, sequences=1, plant=G + 2.0 * secant.matrices())
    plain = noisy_forecast(law, problem, model, 8, 0.0, sequences=1)
    np.testing.assert_allclose(with_secant.error_max[1], dense.error_max[0], rtol=1e-10)
    np.testing.assert_allclose(with_secant.error_max[0], plain.error_max[0], rtol=1e-12)


def test_the_residuals_shape_is_kept_only_where_the_model_error_outweighs_the_noise():
    rng = np.random.default_rng(6)
    M, N, chi = 2, 400, 0.05
    G = np.eye(N)[None].repeat(M, axis=0)
    model = type("Model", (), {"lifted": G, "delta": np.ones(M), "repeats": 1})()
    du = rng.normal(size=(M, N))
    # agent 1: a model error of a quarter of the two trials' noise energy 2χ²; agent 2: ten times it
    a = np.sqrt(np.array([0.25, 10.0]) * 2 * chi ** 2)[:, None]
    error = a * rng.normal(size=(M, N))
    y0, y1 = chi * rng.normal(size=(M, N)), du + error + chi * rng.normal(size=(M, N))
    err = validation_error(model, np.zeros((M, N)), y0, du, y1,
                           base=ModelError(noise_std=chi, standard_error=np.zeros((M, N))))
    assert err.validation[0] > 0 and not np.any(err.secant.residual[0])
    r = (y1 - y0)[1] - du[1]
    kept = err.secant.residual[1]
    assert np.allclose(kept / r, kept[0] / r[0])                 # r itself, scaled
    assert np.mean(kept ** 2) == pytest.approx(np.mean(error[1] ** 2), rel=0.25)   # to about the model error's size
