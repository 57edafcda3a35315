"""The stand-in plants of check --predict: the model corrected along a probed path, and behind an input map."""

import numpy as np
import pytest

import masilc
from masilc.analysis.input_map import InputMapPlant, fit_input_map
from masilc.analysis.surrogate import PerAgentPlant, SurrogatePlant
from masilc.errors import MasilcError
from masilc.scenario import builtin_scenario_path, load_scenario


def random_case(rng, M=3, N=7, m=3):
    G = np.tril(rng.standard_normal((M, N, N)))
    y0, u0, D = rng.standard_normal((3, M, N))
    knots = np.cumsum(rng.uniform(0.2, 1.0, m))
    Y = rng.standard_normal((m, M, N))       # anything: the path must pass through what was measured
    return G, y0, u0, D, knots, Y


@pytest.mark.parametrize("curvature", [0.0, 0.5, 1.0])
def test_the_path_reproduces_its_probed_trials_exactly(curvature):
    rng = np.random.default_rng(3)
    G, y0, u0, D, knots, Y = random_case(rng)
    plant = SurrogatePlant(G, y0, u0, D, knots, Y, curvature=curvature)
    U = np.concatenate([u0[None], u0[None] + knots[:, None, None] * D[None]])
    np.testing.assert_allclose(plant.noise_free_outputs(U), np.concatenate([y0[None], Y]), rtol=0, atol=1e-12)
    # across the path the model holds: an input moved off the path by W (orthogonal to D per agent)
    W = rng.standard_normal(D.shape)
    W -= (np.sum(W * D, axis=1) / np.sum(D * D, axis=1))[:, None] * D
    off = plant.noise_free_outputs((U[2] + W)[None])[0]
    np.testing.assert_allclose(off, Y[1] + np.einsum("jts,js->jt", G, W), rtol=0, atol=1e-12)
    # half-way between two knots: the secant between the two trials
    mid = plant.noise_free_outputs((u0 + 0.5 * (knots[0] + knots[1]) * D)[None])[0]
    np.testing.assert_allclose(mid, 0.5 * (Y[0] + Y[1]), rtol=0, atol=1e-12)


def test_without_knots_it_is_the_model_and_noise_is_seeded():
    rng = np.random.default_rng(4)
    G, y0, u0, *_ = random_case(rng)
    U = rng.standard_normal((2, *u0.shape))
    plant = SurrogatePlant(G, y0, u0)
    np.testing.assert_allclose(plant.noise_free_outputs(U), y0 + np.einsum("jts,bjs->bjt", G, U - u0), atol=1e-12)
    a, b = (SurrogatePlant(G, y0, u0, noise_std=0.1, seed=7).run_trials(U) for _ in range(2))
    np.testing.assert_array_equal(a, b)
    assert 0.05 < np.std(a - plant.noise_free_outputs(U)) < 0.2


@pytest.fixture(scope="module")
def example1():
    """Example 1's (linear, noise-free) plant, its exact N-step model and the model's response map."""
    sc = load_scenario(builtin_scenario_path("example1"))
    plant = sc.plant()
    model = masilc.identify(plant, sc.u0, sc.delta, 1)
    return sc, plant, model


def test_on_a_linear_plant_the_path_is_the_plant(example1):
    sc, plant, model = example1
    rng = np.random.default_rng(5)
    u0 = np.broadcast_to(sc.u0, model.lifted.shape[:2])
    D = rng.standard_normal(u0.shape)
    knots = np.array([0.5, 1.0, 1.7])
    Y = plant.noise_free_outputs(u0[None] + knots[:, None, None] * D[None])
    y0 = plant.noise_free_outputs(u0[None])[0]
    stand_in = SurrogatePlant(model.lifted, y0, u0, D, knots, Y, curvature=1.0)
    U = u0[None] + 3.0 * rng.standard_normal((4, *u0.shape))       # anywhere: on, across and beyond the path
    truth = plant.noise_free_outputs(U)
    np.testing.assert_allclose(stand_in.noise_free_outputs(U), truth, rtol=0, atol=1e-9 * np.abs(truth).max())


def test_the_input_map_of_a_linear_plant_is_the_identity_and_the_stand_in_is_the_model(example1):
    sc, plant, model = example1
    rng = np.random.default_rng(6)
    u0 = np.broadcast_to(sc.u0, model.lifted.shape[:2])
    U = u0[None] + rng.standard_normal((2, *u0.shape))
    y0 = plant.noise_free_outputs(u0[None])[0]
    imap, misfit = fit_input_map(model.lifted, y0, u0, U, plant.noise_free_outputs(U), delta=model.delta)
    np.testing.assert_allclose(imap.values, imap.grids, atol=1e-7 * np.abs(imap.grids).max())
    assert np.all(misfit < 1e-7)
    V = u0[None] + rng.standard_normal((3, *u0.shape))
    truth = plant.noise_free_outputs(V)
    got = InputMapPlant(model.lifted, y0, u0, imap).noise_free_outputs(V)
    np.testing.assert_allclose(got, truth, rtol=0, atol=1e-6 * np.abs(truth).max())


def test_the_input_map_recovers_a_saturating_actuator():
    """A Hammerstein plant y = y0 + G (psi(u) - psi(u0)), psi = 2 tanh(u/2): the map fitted on two trials
    predicts a third trial it never saw (and tanh itself, up to the constant the map is known by)."""
    rng = np.random.default_rng(8)
    M, N = 2, 40
    G = np.tril(rng.uniform(0.5, 1.0, (M, N, N)))
    y0, u0 = np.zeros((M, N)), np.full((M, N), 0.1)

    def psi(u):
        return 2 * np.tanh(u / 2)

    def plant(U):
        return y0 + np.einsum("jts,bjs->bjt", G, psi(U) - psi(u0))

    t = np.linspace(0, 2 * np.pi, N)
    U = np.stack([u0 + 1.5 * np.sin(t), u0 + 3.0 * np.cos(t)])
    imap, misfit = fit_input_map(G, y0, u0, U, plant(U))
    assert np.all(misfit < 1e-3)
    new = (u0 + 2.0 * np.sin(2 * t + 1))[None]
    fitted = InputMapPlant(G, y0, u0, imap).noise_free_outputs(new)
    linear = y0 + np.einsum("jts,bjs->bjt", G, new - u0)       # the model the identification would give at u0
    err, err_linear = (np.linalg.norm(x - plant(new)) for x in (fitted, linear))
    assert err < 0.02 * err_linear
    grid = np.linspace(-2.5, 2.5, 11)
    np.testing.assert_allclose(imap(np.broadcast_to(grid, (M, grid.size))) - imap(np.zeros((M, 1))),
                               np.broadcast_to(psi(grid), (M, grid.size)), atol=0.02)


def test_each_agent_from_its_own_class():
    rng = np.random.default_rng(9)
    G, y0, u0, D, knots, Y = random_case(rng)
    a, b = SurrogatePlant(G, y0, u0), SurrogatePlant(G, y0, u0, D, knots, Y)
    mixed = PerAgentPlant([a, b], [1, 0, 1])
    U = rng.standard_normal((2, *u0.shape))
    got, ya, yb = mixed.noise_free_outputs(U), a.noise_free_outputs(U), b.noise_free_outputs(U)
    np.testing.assert_array_equal(got[:, 1], ya[:, 1])
    np.testing.assert_array_equal(got[:, [0, 2]], yb[:, [0, 2]])
    with pytest.raises(MasilcError, match="indices"):
        PerAgentPlant([a, b], [0, 2, 1])
    with pytest.raises(MasilcError, match="knots"):
        SurrogatePlant(G, y0, u0, D, knots[::-1], Y)
