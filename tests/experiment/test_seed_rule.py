"""``--seed S`` is the seed of every random draw of the plant: the noise and the ``[faults]``
(network and plant faults); without it each follows its own table."""

from __future__ import annotations

import dataclasses

import numpy as np

from masilc import History
from masilc.cli import main
from masilc.experiment import experiment
from masilc.scenario import builtin_scenario_path, load_scenario
from masilc.system.plant import run_trials


def _run(args, out):
    assert main(["run", *args, "--iterations", "4", "--out", str(out)]) == 0
    return History.load(out / "history.npz")


def test_seed_on_the_command_line_sets_the_network_faults(tmp_path, capsys):
    shipped = load_scenario(builtin_scenario_path("example1_packet_loss"))
    assert shipped.faults.seed == 5 and shipped.noise.params()["kind"] == "none"
    text = open(shipped.source, encoding="utf-8").read()
    assert text.count("seed = 5") == 1 and "horizon = 80" in text
    text = text.replace("horizon = 80", "horizon = 20")      # a short task: the same draws, faster
    base, own = tmp_path / "loss5.toml", tmp_path / "loss9.toml"
    base.write_text(text, encoding="utf-8")
    own.write_text(text.replace("seed = 5", "seed = 9"), encoding="utf-8")
    by_flag = _run([str(base), "--seed", "9"], tmp_path / "flag")
    by_file = experiment(load_scenario(own), iterations=4).run()       # faults seed 9 in the file
    as_shipped = experiment(load_scenario(base), iterations=4).run()   # faults seed 5, as the file says
    np.testing.assert_array_equal(by_flag.inputs, by_file.inputs)
    np.testing.assert_array_equal(by_flag.errors, by_file.errors)
    assert not np.array_equal(by_flag.inputs, as_shipped.inputs)    # the losses were drawn anew


def test_seed_of_an_experiment_sets_noise_and_plant_faults():
    sc = load_scenario(builtin_scenario_path("example2_initial_shift"))
    assert sc.seed != sc.faults.seed                       # the file seeds them apart
    u = np.random.default_rng(1).normal(size=(3, sc.n_agents, sc.horizon))
    by_seed = run_trials(experiment(sc, seed=11).plant(), u)
    both = dataclasses.replace(sc, seed=11, faults=dataclasses.replace(sc.faults, seed=11))
    np.testing.assert_array_equal(by_seed, run_trials(experiment(both).plant(), u))
    # without a seed, the file's two seeds
    np.testing.assert_array_equal(run_trials(experiment(sc).plant(), u), run_trials(sc.plant(), u))
    assert not np.array_equal(run_trials(experiment(sc).plant(), u), by_seed)
