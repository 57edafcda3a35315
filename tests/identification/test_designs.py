"""Identification designs with fewer trials: comb, random, auto, against analytic cases."""

import numpy as np
import pytest

from masilc import GaussianNoise, IdentificationError, LTVAgent, MasilcError, MultiAgentSystem, identify
from masilc.identification.auto import AutoDesign
from masilc.identification.banded import BandedLeastSquares
from masilc.identification.comb import CombDesign, RandomDesign
from masilc.identification.design import NStepDesign, NoDesign, design_from_dict, run_design


def finite_lag_plant(N=12, noise=None, seed=0):
    """Two LTV agents whose Markov parameters vanish beyond lag 3: A(t) strictly upper triangular."""
    def A(t):
        return [[0.0, 1.0 + 0.1 * np.sin(t), 0.0], [0.0, 0.0, 0.5 + 0.05 * t], [0.0, 0.0, 0.0]]

    a1 = LTVAgent(A, b=[0.0, 0.0, 1.0], c=lambda t: [1.0, 2.0, 3.0 + 0.2 * np.cos(t)])
    a2 = LTVAgent(A, b=[0.0, 0.3, 1.0], c=[2.0, -1.0, 1.5])
    return MultiAgentSystem([a1, a2], horizon=N, noise=noise, rng=seed)


def first_order_plant(a, b=0.5, c=2.0, N=10):
    return MultiAgentSystem([LTVAgent([[a]], [b], [c])], horizon=N)


def test_finite_lag_system_has_vanishing_markov_parameters():
    G = finite_lag_plant().lifted()
    t, s = np.indices(G.shape[1:])
    assert np.all(G[:, t - s >= 3] == 0) and np.all(np.abs(G[:, t - s == 2]) > 0)


@pytest.mark.parametrize("design", [CombDesign(3, delta=2.0), CombDesign(5, delta=2.0),
                                    RandomDesign(6, bandwidth=3, delta=2.0, seed=4)])
def test_designs_are_exact_on_a_finite_lag_system(design):
    plant = finite_lag_plant()
    res = run_design(design, plant, 0.3)
    assert res.trials == design.n_trials(plant.horizon) < plant.horizon + 1
    np.testing.assert_allclose(res.lifted, plant.lifted(), atol=1e-12)
    np.testing.assert_allclose(res.iocp, plant.iocp(), atol=1e-12)
    np.testing.assert_allclose(res.base_estimate, plant.noise_free_outputs(np.full((1, 2, 12), 0.3))[0], atol=1e-12)


def test_comb_with_spacing_N_is_the_paper_design_without_noise():
    plant = finite_lag_plant()
    comb = run_design(CombDesign(plant.horizon, delta=1.5), plant, 0.2)
    paper = identify(plant, 0.2, delta=1.5)
    assert comb.trials == paper.trials
    np.testing.assert_allclose(comb.lifted, paper.lifted, atol=1e-12)


@pytest.mark.parametrize("a", [0.8, -0.7])
@pytest.mark.parametrize("L", [2, 3])
def test_comb_bias_is_the_aliased_tail(a, L):
    """x+ = a x + b u, y = c x: Markov parameters h_k = c b a^k; the comb's ĝ(t) − cb is
    c b a^L (1 − a^{L⌊t/L⌋}) / (1 − a^L), of the sign of a^L (module doc of comb)."""
    b, c, N = 0.5, 2.0, 10
    plant = first_order_plant(a, b, c, N)
    res = run_design(CombDesign(L, delta=1.0), plant, 0.0)
    t = np.arange(N)
    m = t // L
    expected = c * b * a ** L * (1 - a ** (L * m)) / (1 - a ** L)
    np.testing.assert_allclose(res.iocp[0] - c * b, expected, atol=1e-12)
    late = m >= 1
    assert np.all(np.sign(res.iocp[0, late] - c * b) == np.sign(a ** L))
    # entries beyond the band are zero, those inside carry the same aliased sum
    s = 1
    lag = 1
    if lag < L:
        row = s + lag
        alias = sum(c * b * a ** (row - (s - k * L)) for k in range(1, s // L + 1))
        assert res.lifted[0, row, s] == pytest.approx(c * b * a ** lag + alias, abs=1e-12)
    assert np.all(res.lifted[0][np.subtract.outer(t, t) >= L] == 0)


def test_random_design_is_unbiased_over_designs():
    """Beyond the band the random design's error has mean zero over draws (module doc of comb)."""
    a, b, c, N = 0.8, 0.5, 2.0, 8
    plant = first_order_plant(a, b, c, N)
    est = np.array([run_design(RandomDesign(6, bandwidth=2, seed=k), plant, 0.0).iocp[0] for k in range(300)])
    err = est - c * b
    sem = err.std(axis=0, ddof=1) / np.sqrt(err.shape[0])
    assert np.all(np.abs(err.mean(axis=0)) < 4.5 * sem + 1e-12)
    assert err[:, -1].std() > 1e-3          # the tail does show up, as variance
    comb = run_design(CombDesign(2), plant, 0.0).iocp[0, -1] - c * b
    assert comb > 10 * abs(err[:, -1].mean())   # the comb turns it into a bias instead


def test_least_squares_uses_future_trials_as_base_replicates():
    """Under noise the LS estimate of ĝ(0) from the comb L = N averages the base with the N − 1
    trials perturbed later: variance χ²/δ²·(1 + 1/N) instead of Theorem 3's 2χ²/δ²."""
    N, chi, delta = 6, 0.1, 1.0
    agents = [LTVAgent([[0.5]], [1.0], [1.0])] * 400
    plant = MultiAgentSystem(agents, horizon=N, noise=GaussianNoise(chi), rng=3)
    res = run_design(CombDesign(N, delta=delta), plant, 0.0)
    var0 = res.iocp[:, 0].var(ddof=1)
    expected = chi ** 2 / delta ** 2 * (1 + 1 / N)
    assert var0 == pytest.approx(expected, rel=0.2)


def test_trial_by_trial_equals_batch():
    plant = finite_lag_plant(noise=GaussianNoise(0.01), seed=7)
    for design in (CombDesign(4, delta=1.0, repeats=2), RandomDesign(5, bandwidth=3, seed=1), AutoDesign(delta=1.0)):
        batch = run_design(design, finite_lag_plant(noise=GaussianNoise(0.01), seed=7), 0.1)
        session = design.session(np.full((2, 12), 0.1))
        while not session.done:
            session.record(plant.run_trials(session.next_input()[None])[0])
        one = session.result()
        np.testing.assert_array_equal(one.lifted, batch.lifted)
        assert one.trials == batch.trials
        plant = finite_lag_plant(noise=GaussianNoise(0.01), seed=7)


def test_nstep_design_is_the_paper_method_unchanged():
    plant = finite_lag_plant(noise=GaussianNoise(0.02), seed=2)
    res = run_design(NStepDesign(delta=3.0, repeats=2), plant, 0.1)
    ref = identify(finite_lag_plant(noise=GaussianNoise(0.02), seed=2), 0.1, delta=3.0, repeats=2)
    for name in ("iocp", "lifted", "experiments", "variance", "base_outputs"):
        np.testing.assert_array_equal(getattr(res, name), getattr(ref, name))


def test_auto_picks_the_lag_of_a_finite_lag_system_and_is_exact():
    plant = finite_lag_plant(N=16)
    res = run_design(AutoDesign(delta=1.0), plant, 0.0)
    assert res.details["design"] == "comb" and res.bandwidth == 3
    assert res.trials == 2 + 3
    assert res.details["refine"] == "none"
    np.testing.assert_allclose(res.lifted, plant.lifted(), atol=1e-12)


def test_auto_falls_back_to_nstep_when_markov_parameters_grow(uav):
    plant = MultiAgentSystem([uav.agent] * 2, horizon=uav.N)
    res = run_design(AutoDesign(delta=1.0), plant, uav.u0)
    assert res.details["design"] == "n-step" and res.trials == uav.N + 1
    ref = identify(plant, uav.u0, delta=1.0)
    np.testing.assert_allclose(res.lifted, ref.lifted, rtol=0, atol=1e-12)


def test_none_design_runs_no_trial():
    res = run_design(NoDesign(), finite_lag_plant(), 0.0)
    assert res.trials == 0 and res.iocp is None and res.lifted is None and res.method == "none"


def test_designs_round_trip_through_dicts():
    for d in (NStepDesign(2.0, 3), CombDesign(4, 2.0, 2), RandomDesign(5, 3, 2.0, 1, 9), NoDesign(),
              AutoDesign(2.0, 0.05)):
        again = design_from_dict(d.to_dict(), delta=getattr(d, "delta", 1.0))
        assert again.to_dict() == d.to_dict()


def test_underdetermined_band_is_refused():
    plant = finite_lag_plant()
    with pytest.raises(IdentificationError, match="do not determine"):
        _lsq_too_few(plant)
    with pytest.raises(MasilcError, match="spacing"):
        CombDesign(13).plan(np.zeros((2, 12)))


def _lsq_too_few(plant):
    est = BandedLeastSquares(np.zeros((2, 12)), 3)
    est.add(np.zeros((2, 2, 12)), plant.run_trials(np.zeros((2, 2, 12))))
    est.solve()


def test_auto_models_a_slow_tail_from_the_probe():
    """h(k) = 0.2^k + 0.01·0.999^k: a fast mode and a slow one that has not died out.  Auto's band
    covers the fast mode and the probe's column supplies the slow tail (time-invariant agent)."""
    agent = LTVAgent([[0.2, 0.0], [0.0, 0.999]], [1.0, 0.01], [1.0, 1.0])
    plant = MultiAgentSystem([agent], horizon=30)
    res = run_design(AutoDesign(delta=1.0), plant, 0.0)
    G = plant.lifted()[0]
    assert res.details["design"] == "comb" and res.details["tail_modelled"] and res.trials == 2 + res.bandwidth
    rel = np.linalg.norm(res.lifted[0] - G, 2) / np.linalg.norm(G, 2)
    band_only = np.where(np.subtract.outer(np.arange(30), np.arange(30)) < res.bandwidth, G, 0.0)
    assert rel < 2e-3 < np.linalg.norm(band_only - G, 2) / np.linalg.norm(G, 2)
