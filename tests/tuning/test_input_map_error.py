"""Validation trials read as data on a static input map (masilc.tuning.input_map_error), and forecasts behind it.

The plants are written here in closed form, y = y0 + G (psi(u) - psi(u0)), so the map the fit should find (and what
a forecast through it should give) is known independently of the code under test.
"""

from types import SimpleNamespace

import numpy as np

from masilc import ILCProblem, Topology
from masilc.analysis.input_map import InputMap, fit_input_map
from masilc.analysis.noise_forecast import noisy_forecast
from masilc.identification.model_error import ModelError
from masilc.laws import GradientLaw
from masilc.tuning.input_map_error import with_input_map

M, N, U_MAX, U0, DELTA = 2, 30, 0.5, 0.2, 0.01
TOPO = Topology([[0.0, 0.0], [-0.5, 0.5]], [0.8, 0.0])


def saturating(u):
    return U_MAX * np.tanh(u / U_MAX)


def setting(seed=4):
    rng = np.random.default_rng(seed)
    G0 = np.tril(rng.uniform(0.2, 1.0, (M, N, N)))
    u0 = np.full((M, N), U0)
    y0 = np.zeros((M, N))
    secant = (saturating(U0 + DELTA) - saturating(U0)) / DELTA     # what an N-step identification with δ measures
    model = SimpleNamespace(lifted=G0 * secant, base_estimate=y0, base_outputs=None, delta=np.full((M, N), DELTA))
    return G0, u0, y0, secant, model


def trials(G0, y0, u0, U, state_gain=None):
    """Outputs of the plant: behind the saturation, or (state_gain) with a gain that varies along t instead."""
    if state_gain is None:
        return y0 + np.einsum("jts,bjs->bjt", G0, saturating(U) - saturating(u0))
    return y0 + np.einsum("jts,bjs->bjt", G0, state_gain * (U - u0))


def validated(n):
    return ModelError(noise_std=0.0, standard_error=np.zeros((M, N)), validation=np.full(M, n))


def test_a_saturating_actuator_is_found_and_held_at_the_edge_of_what_the_trials_reached():
    G0, u0, y0, secant, model = setting()
    t = np.arange(N)
    U = np.stack([u0 + 1.2 * np.sin(2 * np.pi * t / N), u0 - 0.9 * np.cos(3 * np.pi * t / N)])
    Y = trials(G0, y0, u0, U)
    error = with_input_map(validated(2.0), model, u0, list(U), list(Y))
    assert error.input_map is not None and np.all(error.map_misfit < 0.1)
    # within the inputs the trials reached: the actuator itself (in the model's units, ψ = saturation / secant)
    reached = np.linspace(U.min() + 0.05, U.max() - 0.05, 41)
    grid = np.broadcast_to(reached, (M, reached.size))
    got = error.input_map(grid) - error.input_map(np.full((M, 1), U0))
    want = (saturating(grid) - saturating(U0)) / secant
    assert np.max(np.abs(got - want)) < 0.05 * np.max(np.abs(want))
    # beyond them nothing was measured: held at the edge, no response credited
    far = error.input_map(np.full((M, 2), [U.max() + 5.0, U.max() + 10.0]))
    assert np.allclose(far[:, 0], far[:, 1])


def test_a_gain_that_varies_along_the_trial_is_not_taken_for_an_input_map():
    """The same inputs reach every amplitude at many times: a gain that depends on t, not on u, is no static map."""
    G0, u0, y0, secant, model = setting()
    t = np.arange(N)
    U = np.stack([u0 + 0.05 * np.sin(2 * np.pi * 3 * t / N), u0 + 0.05 * np.cos(2 * np.pi * 5 * t / N)])
    gain = secant * (1.0 + 1.5 * (t / N))[None, None, :]           # small inputs: the saturation does not act
    Y = trials(G0, y0, u0, U, state_gain=gain)
    assert with_input_map(validated(2.0), model, u0, list(U), list(Y)).input_map is None


def test_a_forecast_behind_an_input_map_is_the_law_run_on_that_plant():
    """noisy_forecast with input_map against a plain loop of the law on y = y0 + G (psi(u) - psi(u0))."""
    G0, u0, y0, secant, model = setting()
    grid = np.tile(np.linspace(-3.0, 3.0, 61), (M, 1))
    psi = InputMap(grid, saturating(grid) / secant)
    ref = 0.6 * np.sin(np.pi * np.arange(1, N + 1) / N)
    problem = ILCProblem(ref, TOPO, U0)
    law, K = GradientLaw(gain=0.5), 12
    f = noisy_forecast(law, problem, model, K, 0.0, sequences=1, input_map=psi)
    state, u, P = law.init(problem, model), u0.copy(), TOPO.P
    for k in range(K + 1):
        y = y0 + np.einsum("jts,js->jt", model.lifted, psi(u) - psi(u0))
        assert np.isclose(f.error_max[0, k], np.abs(ref - y).max(), rtol=1e-12, atol=0)
        u, state = law.step(state, k, u, y, P @ (ref - y))


def test_data_spaced_monotone_knots_keep_the_uniform_fit_as_it_was():
    """The options of the validation fit leave the default (check --predict's) fit bit for bit as it is."""
    G0, u0, y0, secant, model = setting()
    U = u0[None] + 0.3 * np.random.default_rng(2).standard_normal((2, M, N))
    Y = trials(G0, y0, u0, U)
    a, ma = fit_input_map(model.lifted, y0, u0, U, Y, delta=model.delta)
    b, mb = fit_input_map(model.lifted, y0, u0, U, Y, delta=model.delta, spacing="uniform", monotone=False)
    assert np.array_equal(a.values, b.values) and np.array_equal(ma, mb)
    c, _ = fit_input_map(model.lifted, y0, u0, U, Y, delta=model.delta, spacing="data", monotone=True, knots=12)
    assert np.all(np.diff(c.values, axis=1) >= -1e-12) and np.all(np.diff(c.grids, axis=1) > 0)
