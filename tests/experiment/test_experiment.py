"""masilc.experiment: one scenario gives one run, whichever command assembles it."""

import json
import tomllib

import numpy as np
import pytest

from conftest import SMALL_SCENARIO, write_scenario
from masilc.cli import main
from masilc.compare import compare
from masilc.experiment import design_for, experiment, paper_experiment
from masilc.identification.design import NoDesign, NStepDesign
from masilc.laws.base import make_law
from masilc.scenario import load_scenario
from masilc.study.point import run_point

PTYPE = SMALL_SCENARIO + '[law]\nkind = "p-type"\ngain = 0.8\n'


def test_a_model_free_law_runs_no_identification_in_every_command(tmp_path, capsys):
    """The one rule: needs = "none" -> no identification trial, in run, a sweep's point and compare alike."""
    path = write_scenario(tmp_path, PTYPE)
    sc = load_scenario(path)
    assert isinstance(design_for(sc.law, sc.identification), NoDesign)
    assert isinstance(design_for(make_law("paper"), sc.identification), NStepDesign)

    assert main(["run", path, "--out", str(tmp_path / "run")]) == 0
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["identification_trials"] == 0
    # K = 4 updates, each measured after one trial, and iteration 0 costs a trial of its own
    assert summary["learning_trials"] == sc.iterations + 1

    row = run_point(tomllib.loads(PTYPE), path, {"seed": 0})
    assert row["status"] == "ok" and row["identification_trials"] == 0
    assert row["final_error_max"] == pytest.approx(max(summary["final_error_max"]), rel=1e-12)
    # the graph's figures are known without identified data
    assert row["rho"] == pytest.approx(np.linalg.norm(np.eye(2) - sc.topology.P, 2), rel=1e-12)

    result = compare(sc, [("p", sc.law)], tmp_path / "cmp", seed=0)
    assert result["laws"][0]["identification_trials"] == 0
    assert result["laws"][0]["error_max_final_measured"] == pytest.approx(max(summary["final_error_max"]), rel=1e-12)
    capsys.readouterr()
    assert main(["check", path]) == 0
    assert "identification: method none, 0 plant trials (law p-type reads no model)" in capsys.readouterr().out


def test_run_and_sweep_point_assemble_the_same_run(tmp_path):
    """masilc run and a sweep's point give the same numbers (the paper's law, identification included)."""
    text = SMALL_SCENARIO + "[noise]\nkind = \"gaussian\"\nstd = 0.01\nseed = 5\n"
    path = write_scenario(tmp_path, text)
    assert main(["run", path, "--out", str(tmp_path / "run"), "--seed", "9"]) == 0
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    row = run_point(tomllib.loads(text), path, {"seed": 9})
    assert row["identification_trials"] == summary["identification_trials"] == 7   # N + 1
    assert row["final_error_max"] == max(summary["final_error_max"])
    assert row["spectral_radius"] == summary["spectral_radius"]


def test_a_scenario_auto_law_plans_for_the_iterations_run_a_given_law_is_kept(tmp_path):
    path = write_scenario(tmp_path, SMALL_SCENARIO + '[law]\nkind = "auto"\n')
    sc = load_scenario(path)
    assert experiment(sc, iterations=17).law.iterations == 17
    assert experiment(sc, iterations=0).law.iterations == 1
    given = make_law("auto", iterations=50)
    assert experiment(sc, given, iterations=3).law.iterations == 50


def test_paper_experiment_ignores_the_files_additions(tmp_path):
    """reproduce runs eq. 3.14 with N-step identification, whatever [law], [safety] and refine say."""
    path = write_scenario(tmp_path, SMALL_SCENARIO + '[law]\nkind = "p-type"\n[safety]\ninput_limit = 0.5\n'
                          '[identification]\ndelta = 2.0\nrefine = "rls"\n')
    sc = load_scenario(path)
    exp = paper_experiment(sc)
    assert exp.law.name == "paper" and exp.design is None and exp.safeguards.input_limit is None
    hist = exp.run()
    assert hist.identification_trials == sc.horizon + 1 and hist.iterations == sc.iterations
    # the file's own run differs: p-type, no identification, and the input limit stops it
    own = experiment(sc).run()
    assert own.identification_trials == 0


def test_experiment_refuses_what_is_not_a_law(tmp_path):
    from masilc.errors import MasilcError

    sc = load_scenario(write_scenario(tmp_path, SMALL_SCENARIO))
    with pytest.raises(MasilcError, match="not a learning law"):
        experiment(sc, "paper")
    with pytest.raises(MasilcError, match="iterations K"):
        experiment(sc, iterations=-1)
