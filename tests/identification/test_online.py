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


def test_forgetting_with_broyden_is_refused_not_ignored():
    """The Broyden update fits the last trial only: a forgetting factor below 1 would change nothing, so it is refused."""
    from masilc.errors import MasilcError
    from masilc.laws import AdaptiveLaw

    ident = identify(small_plant(), np.zeros((2, 8)), delta=1.0)
    with pytest.raises(MasilcError, match="applies to refine = 'rls'"):
        OnlineRefiner.start(ident, np.zeros((2, 8)), "broyden", forgetting=0.9)
    with pytest.raises(MasilcError, match="applies to refine = 'rls'"):
        AdaptiveLaw(refine="broyden", forgetting=0.9)
    assert OnlineRefiner.start(ident, np.zeros((2, 8)), "broyden").forgetting == 1.0
