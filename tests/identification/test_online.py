"""Online refinement from the learning trials, and the adaptive law that uses it."""

import numpy as np
import pytest

from masilc import Campaign, GaussianNoise, ILCProblem, LTVAgent, MultiAgentSystem, identify, run
from masilc import IdentificationSpec, RunOptions
from masilc.identification.auto import AutoDesign
from masilc.identification.banded import BandedLeastSquares
from masilc.identification.comb import CombDesign
from masilc.identification.design import NStepDesign, run_design
from masilc.identification.online import OnlineRefiner, estimator_for
from masilc.laws.adaptive import AdaptiveLaw
from masilc.laws.base import law_from_dict
from masilc.laws.reciprocal import ReciprocalIOCPLaw


def small_plant(noise=None, seed=0, N=8):
    agents = [LTVAgent([[0.6, 0.2], [0.0, 0.3]], [0.0, 1.0], lambda t: [1.0, 0.5 + 0.1 * t]),
              LTVAgent([[0.4]], [0.8], [1.5])]
    return MultiAgentSystem(agents, horizon=N, noise=noise, rng=seed)


def test_nstep_information_is_rebuilt_exactly():
    """The normal equations rebuilt from an N-step result give back its estimate."""
    plant = small_plant(GaussianNoise(0.05), seed=1)
    u0 = np.full((2, 8), 0.2)
    ident = identify(plant, u0, delta=2.0, repeats=3)
    est = estimator_for(ident, u0)
    lifted, base = est.unpack(est.solve())
    np.testing.assert_allclose(lifted, ident.lifted, atol=1e-10)
    # and equals least squares on the real N-step trials, which a second path computes
    ref = BandedLeastSquares(u0, 8)
    ref.add(np.tile(np.concatenate([u0[None], u0[None] + 2.0 * np.eye(8)[:, None, :]]), (3, 1, 1)),
            identify_outputs(small_plant(GaussianNoise(0.05), seed=1), u0, 2.0, 3))
    np.testing.assert_allclose(est.A, ref.A, atol=1e-9)


def identify_outputs(plant, u0, delta, Q):
    from masilc import plan_identification

    return plant.run_trials(plan_identification(u0, delta, Q).inputs())


def test_rls_equals_batch_least_squares_of_all_trials():
    plant = small_plant(GaussianNoise(0.02), seed=3)
    u0 = np.zeros((2, 8))
    ident = run_design(CombDesign(8, delta=1.0), plant, u0)
    ref = OnlineRefiner.start(ident, u0, "rls")
    rng = np.random.default_rng(0)
    U = rng.normal(size=(5, 2, 8))
    Y = plant.run_trials(U)
    for u, y in zip(U, Y):
        ref = ref.update(u, y)
    batch = BandedLeastSquares(u0, 8)
    batch.add(CombDesign(8, delta=1.0).plan(u0).inputs(), small_plant(GaussianNoise(0.02), seed=3).run_trials(
        CombDesign(8, delta=1.0).plan(u0).inputs()))
    batch.add(U, Y)
    np.testing.assert_allclose(ref.model.lifted, batch.unpack(batch.solve())[0], atol=1e-10)


@pytest.mark.parametrize("mode, kwargs", [("rls", {"forgetting": 0.5}), ("broyden", {})])
def test_refinement_converges_to_the_true_G_without_noise(mode, kwargs):
    """Start from a model identified under heavy noise; noise-free trials then pull it to G."""
    noisy = small_plant(GaussianNoise(0.2), seed=5)
    clean = small_plant()
    u0 = np.zeros((2, 8))
    ident = identify(noisy, u0, delta=1.0)
    G = clean.lifted()
    err0 = np.abs(ident.lifted - G).max()
    ref = OnlineRefiner.start(ident, u0, mode, **kwargs)
    rng = np.random.default_rng(1)
    for _ in range(300):   # Broyden contracts row t's error by about 1 − 1/(t+1) per random direction
        u = rng.normal(size=(2, 8))
        ref = ref.update(u, clean.run_trials(u[None])[0])
    err = np.abs(ref.model.lifted - G).max()
    assert err0 > 0.05 and err < 1e-3 * err0


def test_rls_averages_the_noise_of_the_learning_trials():
    plant = small_plant(GaussianNoise(0.05), seed=7)
    u0 = np.zeros((2, 8))
    ident = identify(plant, u0, delta=1.0)
    ref = OnlineRefiner.start(ident, u0, "rls")
    rng = np.random.default_rng(2)
    for _ in range(200):
        u = rng.normal(size=(2, 8))
        ref = ref.update(u, plant.run_trials(u[None])[0])
    G = small_plant().lifted()
    assert np.abs(ref.model.lifted - G).max() < 0.25 * np.abs(ident.lifted - G).max()


@pytest.fixture
def problem(ex1):
    return ILCProblem(ex1.reference, ex1.topology, ex1.u0)


def test_adaptive_law_without_new_information_is_the_base_law(ex1, problem):
    """Noise-free with a band covering the model: refinement keeps Ĝ, so the numbers are the base law's."""
    plant = MultiAgentSystem(ex1.agents, ex1.N)
    base = run(plant, problem, options=RunOptions(iterations=6))
    adaptive = run(plant, problem, law=AdaptiveLaw(base=ReciprocalIOCPLaw()), options=RunOptions(iterations=6))
    np.testing.assert_allclose(adaptive.inputs, base.inputs, rtol=1e-9, atol=1e-12)


def test_adaptive_per_agent_path_equals_vectorised(ex1, problem):
    plant = MultiAgentSystem(ex1.agents, ex1.N, noise=GaussianNoise(0.01), rng=2)
    ident = run_design(CombDesign(5, delta=5.0), plant, problem.u0)
    law = AdaptiveLaw(base=ReciprocalIOCPLaw(), refine="rls")
    state = law.init(problem, ident)
    agents = [law.agent_state(state, j) for j in range(4)]
    u = problem.u0
    for k in range(3):
        y = ident.base_outputs[0] if k == 0 else plant.run_trials(u[None])[0]
        xi = ex1.P @ (ex1.reference[None] - y)
        u_next, state = law.step(state, k, u, y, xi)
        for j in range(4):
            uj, agents[j] = law.agent_step(agents[j], k, u[j], y[j], xi[j])
            np.testing.assert_allclose(uj, u_next[j], rtol=1e-10, atol=1e-12)
        u = u_next


def test_adaptive_law_checkpoints_and_resumes(tmp_path, ex1, problem):
    law = AdaptiveLaw(base=ReciprocalIOCPLaw(), refine="auto")
    assert law_from_dict(law.to_dict()) == law
    design = AutoDesign(delta=5.0)
    reference = run(MultiAgentSystem(ex1.agents, ex1.N, noise=GaussianNoise(0.01), rng=9), problem, law=law,
                    identification=IdentificationSpec(design=design), options=RunOptions(iterations=5))
    p = MultiAgentSystem(ex1.agents, ex1.N, noise=GaussianNoise(0.01), rng=9)
    camp = Campaign(problem, law=law, checkpoint=tmp_path / "c", identification=IdentificationSpec(design=design),
                    options=RunOptions(iterations=5))
    for _ in range(8):
        camp.record(p.run_trials(camp.next_input()[None])[0])
    del camp
    camp = Campaign.resume(tmp_path / "c")
    while not camp.done:
        camp.record(p.run_trials(camp.next_input()[None])[0])
    np.testing.assert_array_equal(camp.history().inputs, reference.inputs)
    assert reference.identification.details["refine"] == "rls"   # noise was measured by the probe


def test_adaptive_law_on_a_noisy_plant_lowers_the_model_error(ex1, problem):
    plant = MultiAgentSystem(ex1.agents, ex1.N, noise=GaussianNoise(0.01), rng=4)
    ident = run_design(NStepDesign(delta=1.0), plant, problem.u0)
    law = AdaptiveLaw(base=ReciprocalIOCPLaw(), refine="rls")
    state = law.init(problem, ident)
    u, y = problem.u0, ident.base_outputs[0]
    for k in range(30):
        xi = ex1.P @ (ex1.reference[None] - y)
        u, state = law.step(state, k, u, y, xi)
        y = plant.run_trials(u[None])[0]
    true = MultiAgentSystem(ex1.agents, ex1.N).iocp()
    # learning inputs change little from trial to trial, so they add information slowly
    assert np.abs(state.refiner.model.iocp - true).mean() < np.abs(ident.iocp - true).mean()


def test_carry_memory_keeps_what_init_leaves_empty():
    from dataclasses import dataclass

    from masilc.laws.adaptive import carry_memory

    @dataclass(frozen=True)
    class Inner:
        operators: np.ndarray
        previous: object = None

    @dataclass(frozen=True)
    class Outer:
        base: Inner
        previous: object = None

    old = Outer(base=Inner(np.zeros(2), previous=np.ones(2)), previous=np.full(2, 3.0))
    new = Outer(base=Inner(np.full(2, 7.0)))
    out = carry_memory(old, new)
    np.testing.assert_array_equal(out.base.operators, np.full(2, 7.0))      # rebuilt from the new model
    np.testing.assert_array_equal(out.base.previous, np.ones(2))            # memory carried over
    np.testing.assert_array_equal(out.previous, np.full(2, 3.0))


class DriftingGain:
    """small_plant whose lifted G (and free response) grow by ``rate`` per trial: y_k = (1 + rate k) y(u_k) + noise."""

    def __init__(self, rate, noise=0.0, seed=0):
        self.inner, self.rate, self.trials = small_plant(), rate, 0
        self.noise, self.rng = noise, np.random.default_rng(seed)

    n_agents, horizon = 2, 8

    def gain(self, k):
        return 1.0 + self.rate * k

    def run_trials(self, U):
        k = self.trials + np.arange(len(U))
        self.trials += len(U)
        Y = self.gain(k)[:, None, None] * self.inner.run_trials(U)
        return Y + self.noise * self.rng.standard_normal(Y.shape)


@pytest.mark.parametrize("mode", ["rls", "broyden"])
def test_forgetting_tracks_a_drifting_gain_where_all_trials_lag(mode):
    """G_k = (1 + 0.01 k) G: with forgetting the refined Ĝ follows G_k; the fit of all trials stays near their mean."""
    u0 = np.zeros((2, 8))
    G = small_plant().lifted()
    rng = np.random.default_rng(3)
    errors = {}
    for lam in (1.0, 0.7):
        plant = DriftingGain(0.01, noise=0.005, seed=4)
        ref = OnlineRefiner.start(identify(plant, u0, delta=1.0), u0, "rls" if lam == 1 else mode, forgetting=lam)
        U = rng.normal(size=(80, 2, 8))
        for u in U:
            ref = ref.update(u, plant.run_trials(u[None])[0])
        now = plant.gain(plant.trials - 1) * G            # the plant of the last trial: G grew by 0.8 x 1.09
        errors[lam] = np.abs(ref.model.lifted - now).max() / np.abs(now).max()
    # weights λ^i average the plants of about λ/(1 − λ) trials back: a lag of that many trials' drift (the secant
    # pairs also carry the drift of the output at the previous input, (G_k − G_{k−1}) u_{k−1}, as noise)
    lag = 0.01 * 0.7 / 0.3 / plant.gain(plant.trials - 1)
    assert errors[0.7] < 5 * lag and errors[1.0] > 15 * lag and errors[0.7] < 0.25 * errors[1.0]


@pytest.mark.parametrize("mode", ["rls", "broyden"])
def test_forgetting_without_excitation_does_not_wind_up(mode):
    """500 trials of the same input (nothing excites Ĝ) on a noisy plant: with stabilised forgetting the information
    never falls below its floor and Ĝ stays at the identified one; plain exponential forgetting loses it."""
    plant = small_plant(GaussianNoise(0.05), seed=11)
    u0 = np.zeros((2, 8))
    ident = identify(plant, u0, delta=1.0)
    ref = OnlineRefiner.start(ident, u0, mode, forgetting=0.9)
    u = np.full((2, 8), 0.3)
    plain = estimator_for(ident, u0)
    for _ in range(500):
        y = plant.run_trials(u[None])[0]
        ref = ref.update(u, y)
        plain.forget(0.9)
        plain.add(u, y)
    A = ref.estimator.A
    valid = ref.estimator.valid
    for j in range(2):
        for t in range(8):
            idx = np.flatnonzero(valid[t])
            sub = A[j, t][np.ix_(idx, idx)] - np.diag(ref.floor[j, t, idx])
            assert np.linalg.eigvalsh(sub).min() > -1e-9 * np.abs(A[j, t]).max()   # A ⪰ F: covariance <= F⁻¹
    drift = np.abs(ref.model.lifted - ident.lifted).max()
    assert np.all(np.isfinite(ref.model.lifted)) and drift < 0.1 * np.abs(ident.lifted).max()
    from masilc.errors import IdentificationError

    with pytest.raises(IdentificationError, match="do not determine"):   # the information of Ĝ decayed to nothing
        plain.solve()


def test_forgetting_factor_is_validated_where_it_is_made():
    from masilc.errors import MasilcError

    ident = identify(small_plant(), np.zeros((2, 8)), delta=1.0)
    for bad in (0.0, -0.5, 1.5, float("nan"), "fast"):
        with pytest.raises(MasilcError, match="forgetting"):
            OnlineRefiner.start(ident, np.zeros((2, 8)), "broyden", forgetting=bad)
        with pytest.raises(MasilcError, match="law 'adaptive': forgetting"):
            AdaptiveLaw(refine="rls", forgetting=bad)
        with pytest.raises(MasilcError, match="identification.forgetting"):
            IdentificationSpec(refine="rls", forgetting=bad)
    assert OnlineRefiner.start(ident, np.zeros((2, 8)), "broyden", forgetting=0.8).forgetting == 0.8


def test_broyden_without_forgetting_is_the_rank_one_update():
    """forgetting = 1 keeps the rank-one update: Ĝ reproduces the last measured Δy exactly (noise-free, μ = 0)."""
    plant = small_plant()
    u0 = np.zeros((2, 8))
    ref = OnlineRefiner.start(identify(small_plant(GaussianNoise(0.1), seed=2), u0, delta=1.0), u0, "broyden")
    rng = np.random.default_rng(5)
    u_prev, y_prev = ref.last
    for _ in range(3):
        u = rng.normal(size=(2, 8))
        y = plant.run_trials(u[None])[0]
        ref = ref.update(u, y)
        np.testing.assert_allclose(np.einsum("jts,js->jt", ref.model.lifted, u - u_prev), y - y_prev, atol=1e-10)
        u_prev, y_prev = u, y
