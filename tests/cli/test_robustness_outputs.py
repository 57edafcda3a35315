"""masilc robustness: defaults that show something, a floor that is a floor, failed points shown as failed."""

from __future__ import annotations

import json

import numpy as np
import pytest

from masilc.cli import main
from masilc.robustness import RELATIVE_TOLERANCE, default_tolerance
from masilc.scenario import builtin_scenario_path, load_scenario


def test_default_tolerance_is_reached_by_the_paper_law_on_example1_without_a_fault(tmp_path):
    """At the scenario's K = 40 the paper's law ends at 3.9e-3; the default tolerance must be reachable."""
    out = tmp_path / "rob"
    assert main(["robustness", "example1", "--faults", "packet_loss=0", "--out", str(out)]) == 0
    result = json.loads((out / "robustness.json").read_text())
    sc = load_scenario(builtin_scenario_path("example1"))
    assert result["tolerance"] == pytest.approx(RELATIVE_TOLERANCE * np.abs(sc.reference).max())
    assert "max |y_d|" in result["tolerance_reason"]
    (row,) = result["rows"]
    assert row["iterations"] == 40 and row["trials_to_tolerance"] is not None
    assert row["error_max_final_true"] <= result["tolerance"]
    # The floor is the lowest true max|e| of the last ten iterations, so never above the final value
    # (the median of the last ten, as before, was 0.0067 against a final 0.0039 here).
    assert row["error_floor_true"] <= row["error_max_final_true"]


def test_given_and_scenario_tolerances_win():
    sc = load_scenario(builtin_scenario_path("example1"))
    assert default_tolerance(sc, 1e-4) == (1e-4, "given with --tolerance")


def test_a_failed_point_is_shown_with_its_reason_everywhere(tmp_path):
    """initial_shift = 0.05 on example1 makes the identification refuse its data: the point fails."""
    out = tmp_path / "rob"
    assert main(["robustness", "example1", "--faults", "initial_shift=0:0.05", "--iterations", "2",
                 "--out", str(out)]) == 0
    result = json.loads((out / "robustness.json").read_text())
    failed = [r for r in result["rows"] if r.get("error")]
    assert [r["level"] for r in failed] == [0.05]
    reason = failed[0]["error"]
    assert reason in (out / "robustness.md").read_text()
    page = (out / "report.html").read_text()
    import html

    assert html.escape(reason, quote=True) in page                   # in the verdict and the table
    assert '<tr class="failed">' in page
    assert "Red crosses: runs that failed" in page
