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
    """Example 1's agents, outputs scaled by 1 + rate·⌊(trial − start)/10⌋ after trial ``start``; noise std ``noise``."""

    def __init__(self, rate, start=0, seed=0, noise=NOISE):
        sc = load_scenario(builtin_scenario_path("example1"))
        self.inner = sc.plant()
        self.rate, self.start, self.noise = rate, start, noise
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
        return Y + self.noise * self.rng.standard_normal(Y.shape)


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
        # the plant's gain grows by rate/10 per trial (in steps of rate every 10 trials): the fitted trend finds it
        np.testing.assert_allclose(d["rate"], rate / 10, rtol=0.2)
        assert max(d["rate_se"]) < 0.05 * rate / 10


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
    # scored on the drifting model: every candidate's tracking floor is in the notes, the chosen one the lowest
    floors = [float(n.split("predicted tracking floor ")[1].split()[0]) for n in rec_moving.notes
              if n.startswith("drift: ") and "predicted tracking floor" in n and "not safe" not in n]
    chosen = [n for n in rec_moving.notes if n.startswith("drift of the output gain")]
    assert floors and len(chosen) == 1
    assert float(chosen[0].split("predicted tracking floor ")[1].rstrip(")")) == pytest.approx(min(floors), rel=1e-3)


def test_auto_watches_the_learning_trials_and_chooses_again_once_for_a_drift_that_begins_later():
    """The plant stays through the identification and the first learning trials, then its output gain drifts by
    1 % per 10 trials: auto's drift watch sees it, chooses again for the drifting plant once, records why, and
    stops watching; on the same plant without drift it never does."""
    from masilc.tuning.auto_law import AutoLaw

    problem = _problem()
    N, K = problem.horizon, 60

    def decisions(rate, noise=NOISE, seed=2, supervision=False):
        plant = DriftingPlant(rate, start=N + 1 + 10, seed=seed, noise=noise)   # N-step, Q = 1: N + 1 trials
        h = masilc.run(plant, problem, law=AutoLaw(iterations=K), identification=masilc.IdentificationSpec(delta=1.0),
                       supervision=supervision, options=masilc.RunOptions(iterations=K, analysis=False))
        choice = h.metadata["law_choice"] or {}
        return [d for d in choice.get("decisions", []) if "drift" in d], choice

    still, _ = decisions(0.0)
    assert still == []
    # a noisy identification (noise 0.05, Q = 1), supervised steps: while the input converges in short steps,
    # (G − Ĝ) u moves steadily too, by more than the first validation's error says
    noisy, _ = decisions(0.0, noise=0.05, seed=0, supervision=True)
    assert noisy == []
    found, choice = decisions(0.01)
    assert len(found) == 1, found
    assert "drifts from trial to trial" in found[0] and "law chosen again" in found[0]
    k = int(found[0].split("k = ")[1].split(":")[0])
    assert 10 < k < K                                  # after the drift began, within the run
    assert any("predicted tracking floor" in n for n in choice["notes"])


def test_the_first_validation_takes_out_the_drift_since_the_identification(ex1):
    """Iteration 0 reuses the identification's base trial, k0 trials before learning trial 1: on a plant whose output
    gain grew by r per trial meanwhile, y_1 − y_0 = r k0 y_0 + (1 + r k0) G Δu; the validation compares
    y_1 − (1 + r k0) y_0 with the prediction: the model's gain is off by r k0, its level is not off by the drift."""
    import dataclasses

    from masilc import MultiAgentSystem, identify
    from masilc.identification.model_error import validation_error
    from masilc.tuning.auto_law import _drift_corrected

    exact = identify(MultiAgentSystem(ex1.agents, ex1.N), ex1.u0)
    r, k0 = 0.001, exact.trials
    model = dataclasses.replace(exact, diagnostics={**(exact.diagnostics or {}), "drift": {"rate": [r] * 4}})
    G, y0 = np.asarray(exact.lifted), np.asarray(exact.base_outputs)[0]
    u0 = np.full((4, ex1.N), ex1.u0)
    du = 0.02 * np.random.default_rng(4).normal(size=u0.shape)   # a late learning step: small against y_0
    y1 = (1 + r * k0) * (y0 + np.einsum("jts,js->jt", G, du))
    ctx = {"y_prev": y0}
    plain = validation_error(exact, u0, y0, u0 + du, y1).validation
    corrected = validation_error(model, u0, _drift_corrected(model, ctx, 1), u0 + du, y1).validation
    assert np.min(plain) > 5 * r * k0                 # the drift of k0 trials' level, taken for a model error
    np.testing.assert_allclose(corrected, r * k0, rtol=1e-6)   # what is left: the gain 1 + r k0 on the change
    assert _drift_corrected(exact, ctx, 1) is y0      # no drift measured: as it is
    np.testing.assert_array_equal(_drift_corrected(model, {"y_prev": y1}, 2), y1 * (1 + r))   # consecutive trials
