"""A plant that drifts from trial to trial: the identification shows it, and auto does not average.

The drifting plant is Example 1's (a linear plant seen only through trials) whose outputs are scaled by
1 + rate·⌊trial/10⌋ from its trial ``start`` on, with measurement noise.
"""

import numpy as np
import pytest

import masilc
from masilc.identification.diagnostics import DRIFT_RATIO, drifting
from masilc.laws import AveragedLaw
from masilc.scenario import builtin_scenario_path, load_scenario
from masilc.tuning.noise_choice import tracking

NOISE = 0.002


class DriftingPlant:
    """Example 1's agents, outputs scaled by 1 + rate·⌊(trial − start)/10⌋ after trial ``start``; noise std NOISE."""

    def __init__(self, rate, start=0, seed=0):
        sc = load_scenario(builtin_scenario_path("example1"))
        self.inner = sc.plant()
        self.rate, self.start = rate, start
        self.rng = np.random.default_rng(seed)
        self.trials = 0

    @property
    def n_agents(self):
        return self.inner.n_agents

    @property
    def horizon(self):
        return self.inner.horizon

    def run_trials(self, U):
        Y = np.asarray(self.inner.run_trials(U), dtype=float)
        k = self.trials + np.arange(Y.shape[0]) - self.start
        Y = Y * (1.0 + self.rate * (np.maximum(k, 0) // 10))[:, None, None]
        self.trials += Y.shape[0]
        return Y + NOISE * self.rng.standard_normal(Y.shape)


def _problem():
    return load_scenario(builtin_scenario_path("example1")).problem()


@pytest.mark.parametrize("rate", [0.0, 0.01])
def test_identification_tells_drift_from_noise(rate):
    problem = _problem()
    model = masilc.identify(DriftingPlant(rate), problem.u0, 1.0, 1)
    chi = np.asarray(model.diagnostics["noise_std"])
    # the noise std is the plant's, drift or not (the differences from the base trial alone would count the drift)
    np.testing.assert_allclose(chi, NOISE, rtol=0.15)
    if rate == 0:
        assert drifting(model) is None
    else:
        d = drifting(model)
        assert d is not None and max(d["ratio"]) > DRIFT_RATIO
        assert max(d["noise_std_from_base"]) > 2 * NOISE          # what the base differences alone would say


def test_tracking_removes_averaging_and_decreasing_gains():
    from masilc.laws import GatedLaw, NormOptimalLaw
    from masilc.laws.base import Schedule

    law = AveragedLaw(base=GatedLaw(base=NormOptimalLaw(weight=1e-3, schedule=Schedule("decreasing", k0=5.0)),
                                    noise_std=0.01), start=3, final=20)
    out = tracking(law)
    assert isinstance(out, GatedLaw) and out.base.schedule.constant and out.base.weight == 1e-3
    plain = NormOptimalLaw(weight=1e-3)
    assert tracking(plain) is plain


def test_recommend_does_not_average_on_a_drifting_identification():
    problem = _problem()
    still = masilc.identify(DriftingPlant(0.0, seed=1), problem.u0, 1.0, 1)
    moving = masilc.identify(DriftingPlant(0.01, seed=1), problem.u0, 1.0, 1)
    from masilc.tuning import recommend

    def averages(law):
        while law is not None:
            if isinstance(law, AveragedLaw):
                return True
            law = getattr(law, "base", None)
        return False

    rec_still = recommend(problem, still, iterations=120)
    rec_moving = recommend(problem, moving, iterations=120)
    assert averages(rec_still.choice), "the stationary noisy plant is the case averaging is for"
    assert not averages(rec_moving.choice)
    assert any("drifts from trial to trial" in n for n in rec_moving.notes)
