"""masilc compare: the table's fields equal values computed independently from the same runs."""

import json

import numpy as np
import pytest

from masilc import IdentificationSpec, RunOptions, run
from masilc.cli import main
from masilc.compare import compare, parse_law_list
from masilc.laws.reciprocal import ReciprocalIOCPLaw
from masilc.scenario import load_scenario

SCENARIO = """
name = "pair"
horizon = 10
iterations = 12
[reference]
expr = "sin(pi*t/10)"
[topology]
laplacian = [[0.0, 0.0], [-0.6, 0.6]]
pinning = [0.9, 0.0]
[noise]
kind = "gaussian"
std = 0.002
seed = 11
[identification]
method = "comb"
spacing = 4
delta = 2.0
[[agents]]
A = [[0.5, 0.1], [0.0, 0.4]]
b = [0.0, 1.0]
c = [1.0, "0.8 + 0.1*sin(t)"]
u0 = 0.1
[[agents]]
A = [[0.3]]
b = [1.0]
c = [1.2]
"""


@pytest.fixture
def scenario(tmp_path):
    path = tmp_path / "pair.toml"
    path.write_text(SCENARIO)
    return load_scenario(path)


def by_hand(hist, tol):
    """The table's fields, recomputed with plain loops from a History."""
    K = hist.iterations
    true = hist.reference[None, None, :] - hist.true_outputs
    emax = [max(abs(true[k, j, t]) for j in range(true.shape[1]) for t in range(true.shape[2])) for k in range(K + 1)]
    meas = hist.reference[None, None, :] - hist.outputs
    ident_trials = hist.identification.trials
    reused = hist.learning_trials == K       # iteration 0 is the identification's base trial
    spent = [ident_trials + (k if reused else k + 1) for k in range(K + 1)]
    reach = next((spent[k] for k in range(K + 1) if emax[k] <= tol), None)
    norms = [np.sqrt((true[k] ** 2).sum()) for k in range(K + 1)]
    return {
        "identification_trials": ident_trials,
        "learning_trials": hist.learning_trials,
        "trials_to_tolerance": reach,
        "error_max_final_true": emax[-1],
        "error_max_final_measured": float(np.abs(meas[-1]).max()),
        "peak_ratio": max(emax) / emax[0],
        "input_max": float(np.abs(hist.inputs).max()),
        "monotone": all(b <= a * (1 + 1e-9) for a, b in zip(norms, norms[1:])),
        "stop_reason": hist.metadata["stop_reason"],
    }


def test_table_equals_independent_values(tmp_path, scenario):
    laws = parse_law_list("paper,paper:gain=0.4", iterations=12, tolerance=None)
    result = compare(scenario, laws, tmp_path / "out", tolerance=0.01)
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["comparison.json", "comparison.md",
                                                                   "comparison.png"]
    on_disk = json.loads((tmp_path / "out" / "comparison.json").read_text())
    assert on_disk == json.loads(json.dumps(result))
    for row, gain in zip(result["laws"], (1.0, 0.4)):
        hist = run(scenario.plant(), scenario.problem(), law=ReciprocalIOCPLaw(gain=gain),
                   identification=IdentificationSpec(design=scenario.identification.design),
                   options=RunOptions(iterations=12, analysis=False))
        expected = by_hand(hist, 0.01)
        for key, value in expected.items():
            if isinstance(value, (bool, str)) or value is None:
                assert row[key] == value, key
            else:
                assert row[key] == pytest.approx(value, rel=1e-12), key
        assert row["identification_method"] == "comb" and row["identification_trials"] == 5
    text = (tmp_path / "out" / "comparison.md").read_text()
    assert text.count("\n| paper") == 2


def test_model_free_laws_run_without_identification(tmp_path, scenario):
    result = compare(scenario, parse_law_list("p-type", iterations=5, tolerance=None), tmp_path / "o", iterations=5)
    row = result["laws"][0]
    assert row["identification_trials"] == 0 and row["identification_method"] == "none"
    assert row["curve"]["trials"][0] == 1         # iteration 0 is a trial of its own


@pytest.mark.parametrize("laws, message", [("paper,bogus", "unknown law 'bogus'"), ("paper:gain", "expected name=value"),
                                           ("paper:gain=x", "expects a number"), ("paper,paper", "listed twice"),
                                           ("", "give a comma-separated list")])
def test_bad_law_lists_exit_2(tmp_path, capsys, laws, message):
    path = tmp_path / "pair.toml"
    path.write_text(SCENARIO)
    assert main(["compare", str(path), "--laws", laws, "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err
    assert not (tmp_path / "o").exists()


def test_cli_compare_writes_the_files(tmp_path, capsys):
    path = tmp_path / "pair.toml"
    path.write_text(SCENARIO)
    assert main(["compare", str(path), "--laws", "paper,adaptive", "--out", str(tmp_path / "o"),
                 "--iterations", "4", "--tolerance", "0.05"]) == 0
    out = capsys.readouterr().out
    assert "compared 2 laws" in out
    data = json.loads((tmp_path / "o" / "comparison.json").read_text())
    assert [r["law"] for r in data["laws"]] == ["paper", "adaptive"] and data["tolerance"] == 0.05
