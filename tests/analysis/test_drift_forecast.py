"""The drifting forecast: a law run on the identified model whose output gain drifts from trial to trial."""

import numpy as np
import pytest

from masilc import GaussianNoise, ILCProblem, MultiAgentSystem, RunOptions, TrialFunctionPlant, identify, run
from masilc.analysis.drift_forecast import drifting_forecast, tracking_floor
from masilc.analysis.noise_forecast import noisy_forecast
from masilc.errors import MasilcError
from masilc.laws import GradientLaw, NormOptimalLaw, ReciprocalIOCPLaw


@pytest.fixture
def small(ex1):
    from conftest import ex1_reference

    N = 20
    plant = MultiAgentSystem(ex1.agents, N, noise=GaussianNoise(0.01), rng=3)
    problem = ILCProblem(ex1_reference(N, period=5.0), ex1.topology, ex1.u0)
    return problem, identify(plant, problem.u0, 1.0, 1, lifted="full")


@pytest.mark.parametrize("law", [ReciprocalIOCPLaw(), NormOptimalLaw(weight=1e-3)])
def test_no_drift_is_the_noisy_forecast(small, law):
    problem, model = small
    a = drifting_forecast(law, problem, model, 15, 0.01, 0.0, offset=21, sequences=2, seed=4)
    b = noisy_forecast(law, problem, model, 15, 0.01, sequences=2, seed=4)
    np.testing.assert_allclose(a.error_max, b.error_max, rtol=1e-12, atol=1e-15)


def test_drift_equals_the_law_run_on_a_drifting_plant(small):
    """A second path: the run loop on a plant y_k = (1 + r_j (k0 + k)) (ŷ_0 + Ĝ(u − u0)), noise-free."""
    problem, model = small
    rate, k0, K = np.array([0.002, -0.001, 0.003, 0.0]), 21, 12
    G, y0 = np.asarray(model.lifted), np.asarray(model.base_outputs).mean(axis=0)
    law = GradientLaw(gain=0.8)
    trials = []

    def one_trial(u):
        k = len(trials)
        trials.append(k)
        gain = 1.0 if k == 0 else 1.0 + rate * (k0 + k)
        return gain[:, None] * (y0 + np.einsum("jts,js->jt", G, u - problem.u0)) if k else y0.copy()

    plant = TrialFunctionPlant(one_trial, n_agents=4, horizon=20)
    hist = run(plant, problem, law=law, identification=model, supervision=False,
               options=RunOptions(iterations=K, analysis=False))
    f = drifting_forecast(law, problem, model, K, 0.0, rate, offset=k0, sequences=1)
    np.testing.assert_allclose(f.error_max[0], hist.error_max.max(axis=1), rtol=1e-10)
    assert tracking_floor(f, 3) == pytest.approx(float(np.mean(f.error_max[0, -3:])))


def test_drift_leaves_an_error_the_still_plant_learns_away(small):
    """The paper's law (eq. 4.3) on the still model converges geometrically (Theorem 1); on the drifting one each
    trial's plant differs from the last, so the error stays near the drift of a few trials."""
    problem, model = small
    law, K = ReciprocalIOCPLaw(), 120
    drifting = drifting_forecast(law, problem, model, K, 0.0, [0.002, -0.001, 0.003, 0.0], offset=21, sequences=1)
    still = drifting_forecast(law, problem, model, K, 0.0, 0.0, offset=21, sequences=1)
    assert still.error_max[0, -1] < 1e-4 * still.error_max[0, 0]
    assert drifting.error_max[0, -1] > 100 * still.error_max[0, -1]


def test_bad_rate_is_refused(small):
    problem, model = small
    with pytest.raises(MasilcError, match="rate"):
        drifting_forecast(ReciprocalIOCPLaw(), problem, model, 3, 0.0, [np.nan, 0, 0, 0])
