"""Plant faults: initial-state shifts, saturation and disturbances around a plant.

Shifted trials are checked against the plain loop of eq. 2.1 started from
x0 + Δ (tests/conftest.py), not against masilc's superposition.
"""

import textwrap

import numpy as np
import pytest

from masilc import GaussianNoise, MasilcError, MultiAgentSystem, TrialFunctionPlant
from masilc.cli import main
from masilc.scenario import load_scenario
from masilc.system.faults import Disturbance, FaultyPlant, InitialShift, Saturation, applied_inputs

from conftest import FAULTY_SCENARIO as BASE


def inputs(B, M=4, N=80, seed=0):
    return np.random.default_rng(seed).normal(0.0, 0.5, (B, M, N))


def test_initial_shift_is_the_loop_from_the_shifted_state(ex1, ex1_plant, helpers):
    plant = FaultyPlant(ex1_plant, initial_shift=InitialShift(std=0.05), seed=3)
    U = inputs(3)
    Y = plant.run_trials(U)
    for i in range(3):
        shifts, _ = plant.trial_faults(i)
        for j in range(4):
            A, b, c = ex1.mats[j]
            expected = helpers.loop_simulate(A, b, c, ex1.x0s[j] + shifts[j], U[i, j])
            np.testing.assert_allclose(Y[i, j], expected, rtol=1e-10, atol=1e-12)
        assert np.all(np.abs(np.concatenate(shifts)) > 0)


def test_bounded_shift_stays_in_its_bound(ex1_plant):
    plant = FaultyPlant(ex1_plant, initial_shift=InitialShift(bound=0.02), seed=1)
    draws = np.concatenate([np.concatenate(plant.trial_faults(i)[0]) for i in range(200)])
    assert np.abs(draws).max() <= 0.02 and np.abs(draws).max() > 0.019
    assert abs(draws.var() - InitialShift(bound=0.02).variance) < 0.1 * 0.02 ** 2 / 3


def test_saturation_clips_and_reports_the_applied_input(ex1_plant):
    sat = Saturation(-0.2, 0.3)
    plant = FaultyPlant(ex1_plant, saturation=sat)
    U = inputs(2)
    clipped = np.minimum(np.maximum(U, -0.2), 0.3)
    np.testing.assert_array_equal(plant.applied_inputs(U), clipped)
    np.testing.assert_array_equal(applied_inputs(plant, U), clipped)
    assert applied_inputs(ex1_plant, U) is None
    np.testing.assert_array_equal(plant.run_trials(U), ex1_plant.run_trials(clipped))


def test_disturbance_repeating_and_random_parts(ex1_plant):
    rep = np.linspace(0.0, 0.1, 80)
    out = FaultyPlant(ex1_plant, disturbance=Disturbance(rep, std=0.01), seed=2)
    U = np.zeros((400, 4, 80))
    d = out.run_trials(U) - ex1_plant.run_trials(U)
    assert np.abs(d.mean(axis=0) - rep).max() < 5 * 0.01 / np.sqrt(400)
    assert abs(d.std(axis=0).mean() - 0.01) < 0.0005
    inp = FaultyPlant(ex1_plant, disturbance=Disturbance(0.05, std=0.0, where="input"))
    U = inputs(2)
    np.testing.assert_allclose(inp.run_trials(U), ex1_plant.run_trials(U + 0.05), rtol=1e-12)


def test_reproducible_from_the_seed_and_true_outputs_of_trials_run(ex1):
    def make(seed):
        inner = MultiAgentSystem(ex1.agents, ex1.N, noise=GaussianNoise(0.01), rng=5)
        return FaultyPlant(inner, initial_shift=InitialShift(std=0.01), saturation=Saturation.symmetric(0.4),
                           disturbance=Disturbance(0.0, std=0.01), seed=seed)

    U = inputs(4)
    a, b, c = make(1), make(1), make(2)
    Ya = np.concatenate([a.run_trials(U[:2]), a.run_trials(U[2:])])  # trial numbering spans calls
    np.testing.assert_array_equal(Ya, b.run_trials(U))
    assert not np.allclose(Ya, c.run_trials(U))
    true = a.noise_free_outputs(a.applied_inputs(U[[2, 0]]))
    clean = MultiAgentSystem(ex1.agents, ex1.N)
    for row, i in zip(true, (2, 0)):
        shifts, d = a.trial_faults(i)
        expected = clean.noise_free_outputs(a.applied_inputs(U[i])) + d + a.shift_response(shifts)
        np.testing.assert_allclose(row, expected, rtol=1e-12, atol=1e-14)
    assert np.abs(Ya[[2, 0]] - true).max() < 0.06        # only the measurement noise differs
    with pytest.raises(MasilcError, match="input 0 was never run on this plant"):
        a.noise_free_outputs(np.zeros((1, 4, 80)))


def test_repeated_inputs_are_matched_in_order(ex1_plant):
    plant = FaultyPlant(ex1_plant, disturbance=Disturbance(0.0, std=1.0), seed=4)
    U = np.zeros((3, 4, 80))
    Y = plant.run_trials(U)
    np.testing.assert_array_equal(plant.noise_free_outputs(U), Y)


def test_bad_plant_faults(ex1_plant):
    with pytest.raises(MasilcError, match="give exactly one of std or bound"):
        InitialShift()
    with pytest.raises(MasilcError, match="initial_shift.std: must be >= 0"):
        InitialShift(std=-1.0)
    with pytest.raises(MasilcError, match=r"lower must be < upper, got \[1.0, 1.0\]"):
        Saturation(1.0, 1.0)
    with pytest.raises(MasilcError, match="disturbance.where: expected 'output' or 'input'"):
        Disturbance(where="state")
    with pytest.raises(MasilcError, match="initial_shift: needs a plant that exposes its LTV agents"):
        FaultyPlant(TrialFunctionPlant(lambda u: u, 4, 80), initial_shift=InitialShift(std=0.1))
    with pytest.raises(MasilcError, match="saturation: expected a Saturation, got float"):
        FaultyPlant(ex1_plant, saturation=1.0)
    with pytest.raises(MasilcError, match=r"repeating: shape \(3,\) does not fit"):
        FaultyPlant(ex1_plant, disturbance=Disturbance([1.0, 2.0, 3.0]), seed=0).run_trials(np.zeros((1, 4, 80)))


def test_plant_faults_from_the_table(tmp_path):
    text = """
    [faults]
    seed = 8
    initial_shift = { std = 0.01 }
    saturation = { limit = 2.0 }
    disturbance = { repeating = "0.1*t", std = 0.001, where = "input" }
    """
    path = tmp_path / "p.toml"
    path.write_text(textwrap.dedent(BASE) + textwrap.dedent(text))
    sc = load_scenario(path)
    plant = sc.plant()
    assert isinstance(plant, FaultyPlant) and plant.seed == 8
    assert plant.saturation == Saturation(-2.0, 2.0)
    np.testing.assert_allclose(plant.disturbance.repeating, 0.1 * np.arange(1, 6))
    assert plant.initial_shift.std == 0.01 and sc.network() is None


@pytest.mark.parametrize("faults, message", [
    ("initial_shift = { std = 0.1, bound = 0.1 }", "faults.initial_shift: give exactly one of std or bound"),
    ("initial_shift = { std = -0.1 }", "faults.initial_shift.std: must be >= 0"),
    ("initial_shift = 0.1", "faults.initial_shift: expected a table"),
    ("saturation = { limit = 0 }", "faults.saturation.limit: must be > 0"),
    ("saturation = { lower = 1 }", "faults.saturation: give either limit or lower and upper"),
    ("saturation = { lower = 1, upper = -1 }", "faults.saturation: lower must be < upper"),
    ("disturbance = { where = \"state\" }", "faults.disturbance.where: expected 'output' or 'input'"),
    ("disturbance = { repeating = [1, 2] }", "faults.disturbance.repeating: expected 5 numbers, got 2"),
    ("disturbance = { repeating = \"import(t)\" }", "faults.disturbance.repeating"),
])
def test_bad_plant_fault_tables_exit_2(tmp_path, capsys, faults, message):
    path = tmp_path / "bad.toml"
    path.write_text(textwrap.dedent(BASE) + "\n[faults]\n" + faults + "\n")
    assert main(["check", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err, err
