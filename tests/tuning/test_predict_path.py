"""check --predict on stand-in plants fitted on probe trials along the run's path."""

import re

import numpy as np
import pytest

from masilc.analysis.forecast import forecast, model_base_output
from masilc.analysis.probe import make_stand_in, probe_path
from masilc.analysis.surrogate import SurrogatePlant
from masilc.cli import main
from masilc.experiment import experiment
from masilc.identification import identify
from masilc.identification.model_error import identification_error
from masilc.scenario import builtin_scenario_path, load_scenario
from masilc.tuning.path_band import law_run
from masilc.tuning.prediction import forecast_band, prediction_lines

BAND = re.compile(r"forecast of the true max \|e\| at k = (\d+): median (\S+), 10-90 % band \[(\S+), (\S+)\]")
SPENT = re.compile(r"plant trials the forecast spent beyond the identification: (\d+) \(1 validation, (\d+) along")

#: Two first-order agents behind saturating actuators, a reference that drives them well into saturation.
SATURATING = """
name = "saturating pair"
horizon = 20
iterations = 30
[reference]
expr = "2.5*sin(pi*t/10)"
[topology]
laplacian = [[0, 0], [-0.5, 0.5]]
pinning = [0.8, 0]
[identification]
delta = 0.5
[[agents]]
x0 = [0]
u0 = 0.0
nonlinear = { x = ["0.3*x1 + 2*tanh(u/2)"], y = "x1" }
[[agents]]
x0 = [0]
u0 = 0.0
nonlinear = { x = ["0.5*x1 + 1.5*tanh(u/1.5)"], y = "x1" }
"""


class Counted:
    """A plant that counts the trials run on it."""

    def __init__(self, plant):
        self.plant, self.trials = plant, 0

    n_agents = property(lambda self: self.plant.n_agents)
    horizon = property(lambda self: self.plant.horizon)

    def run_trials(self, U):
        self.trials += len(U)
        return self.plant.run_trials(U)

    def noise_free_outputs(self, U):
        return self.plant.noise_free_outputs(U)


def test_on_a_linear_noise_free_plant_the_band_is_the_point_forecast():
    """Example 1 without noise, its model exact: every stand-in is the plant, and the band collapses to the
    forecast on the model (the recursion of analysis/forecast.py), with every trial spent counted."""
    sc = load_scenario(builtin_scenario_path("example1"))
    problem = sc.problem()
    model = identify(sc.plant(), sc.u0, sc.delta, 1)
    plant = Counted(sc.plant())
    out = "\n".join(prediction_lines(sc.law, problem, model, sc.iterations, plant=plant))
    k, median, low, high = (float(x) for x in BAND.search(out).groups())
    point = forecast(sc.law, problem, model, sc.iterations).final
    assert k == sc.iterations
    assert low == median == high == pytest.approx(point, rel=5e-4)      # as printed, to 4 digits
    spent, probes = (int(x) for x in SPENT.search(out).groups())
    assert spent == plant.trials == probes + 1 and probes >= 2
    assert "not to be trusted" not in out
    # the same, unrounded: probe trials towards where the forecast ends, the stand-in and its band
    f = forecast(sc.law, problem, model, sc.iterations)
    alone = law_run(sc.law, problem, model, SurrogatePlant(model.lifted, model_base_output(model), problem.u0),
                    sc.iterations)
    probe = probe_path(sc.plant(), problem, alone.inputs[-1])
    stand_in = make_stand_in(model, probe, None)
    error = identification_error(model)
    band = forecast_band(sc.law, problem, model, sc.iterations, error, stand_in=stand_in, plants=5)
    np.testing.assert_allclose(np.max(alone.true_error_max, axis=1), f.error_max, rtol=1e-9)
    np.testing.assert_allclose(band.finals, point, rtol=1e-9)
    assert np.all(stand_in.spread < 1e-9)


def check_predict(capsys, path, *extra):
    assert main(["check", str(path), "--predict", *extra]) == 0
    return capsys.readouterr().out


def test_the_band_holds_the_run_on_a_saturating_plant(tmp_path, capsys):
    path = tmp_path / "sat.toml"
    path.write_text(SATURATING)
    out = check_predict(capsys, path)
    _, median, low, high = (float(x) for x in BAND.search(out).groups())
    alone = float(re.search(r"on the model alone \(no noise, no model error\): .* (\S+) at k = 30;", out).group(1))
    sc = load_scenario(path)
    h = experiment(sc).run(stop_at_tolerance=False, analysis=False)
    final = float(np.asarray(h.true_error_max).max(axis=1)[-1])
    assert low <= final <= high
    assert not low <= alone <= high and final > 100 * alone     # the model alone is far off: the test can fail
    assert "input map" in out and int(SPENT.search(out).group(2)) <= 4
    # without probe trials the forecast says it cannot be trusted instead of giving a band
    out = check_predict(capsys, path, "--probes", "0")
    assert BAND.search(out) is None and "not to be trusted: the agents are nonlinear" in out
    assert SPENT.search(out).groups() == ("1", "0")


@pytest.mark.parametrize("argv, message", [
    (["--predict", "--probes", "-1"], "--probes: expected an integer >= 0"),
    (["--probes", "2"], "without --predict"),
    (["--predict", "--probes", "two"], "invalid int value"),
])
def test_bad_probes_get_one_line_and_exit_2(tmp_path, capsys, argv, message):
    path = tmp_path / "sat.toml"
    path.write_text(SATURATING)
    assert main(["check", str(path), *argv]) == 2
    captured = capsys.readouterr()
    assert message in captured.err and len(captured.err.strip().splitlines()) == 1 and not captured.out
