"""check --predict's band is centred on the gain the validation trial measured."""

import numpy as np

import masilc
from masilc.analysis.forecast import forecast, model_base_output
from masilc.identification.model_error import identification_error, validation_error
from masilc.laws import ReciprocalIOCPLaw
from masilc.scenario import builtin_scenario_path, load_scenario
from masilc.tuning.prediction import forecast_band

GAIN = 0.6


class Scaled:
    """Example 1's agents with every output scaled by GAIN (a plant whose gains the model has wrong), noise-free."""

    def __init__(self):
        self.inner = load_scenario(builtin_scenario_path("example1")).plant()

    n_agents = property(lambda self: self.inner.n_agents)
    horizon = property(lambda self: self.inner.horizon)

    def run_trials(self, U):
        return GAIN * np.asarray(self.inner.run_trials(U), dtype=float)

    def noise_free_outputs(self, U):
        return GAIN * np.asarray(self.inner.noise_free_outputs(U), dtype=float)


def test_band_centre_is_the_run_on_a_plant_with_the_validated_gain():
    sc = load_scenario(builtin_scenario_path("example1"))
    p = sc.problem()
    problem = masilc.ILCProblem(p.reference, p.topology, 0.0)   # a base output of 0 on both plants: only the gain differs
    model = masilc.identify(sc.plant(), problem.u0, 1.0, 1)
    law, K = ReciprocalIOCPLaw(gain=0.8), 15
    plant = Scaled()
    # the validation trial: the law's first step, measured on the plant
    state = law.init(problem, model)
    y0 = model_base_output(model)
    u1, _ = law.step(state, 0, problem.u0, y0, problem.topology.P @ (problem.reference[None, :] - y0))
    y_base, y1 = plant.run_trials(np.stack([problem.u0, u1]))
    error = validation_error(model, problem.u0, y_base, u1, y1, base=identification_error(model), trial=1)
    np.testing.assert_allclose(error.gain, GAIN, rtol=1e-9)
    assert np.all(error.gain_spread < 1e-6) and np.all(error.validation > 0.3)
    band = forecast_band(law, problem, model, K, error, plants=5)
    # the law run on the plant itself, unsupervised: what the band's centre must say
    h = masilc.run(Scaled(), problem, law=law, identification=model, supervision=False,
                   options=masilc.RunOptions(iterations=K, analysis=False))
    truth = float(np.asarray(h.true_error_max).max(axis=1)[-1])
    np.testing.assert_allclose(band.median, truth, rtol=1e-6)
    assert band.low <= truth <= band.high
    # the model alone says otherwise (the test can fail)
    alone = forecast(law, problem, model, K).final
    assert abs(alone - truth) > 0.5 * truth
