"""Messages (class 9): warnings as masilc lines, help text, one line per problem."""

import tomllib

from conftest import SMALL_SCENARIO, write_scenario
from harden_counts import record
from masilc.cli import main
from masilc.study.point import run_point

def test_python_warnings_reach_stderr_as_masilc_lines(tmp_path, capsys, monkeypatch):
    """numpy's RuntimeWarning, matplotlib's UserWarning, a DeprecationWarning, raised while a command runs."""
    import warnings

    import masilc.results as results
    import masilc.study.point as point

    real = results.summarize

    def noisy(*args, **kwargs):
        warnings.warn("overflow encountered in exp", RuntimeWarning)
        warnings.warn("Tight layout not applied", UserWarning)
        warnings.warn("overflow encountered in exp", RuntimeWarning)   # the same text: one line
        return real(*args, **kwargs)

    monkeypatch.setattr(results, "summarize", noisy)
    path = write_scenario(tmp_path, SMALL_SCENARIO)
    assert main(["run", path, "--out", str(tmp_path / "o")]) == 0
    err = capsys.readouterr().err.splitlines()
    outcomes = [err == ["masilc: warning: overflow encountered in exp", "masilc: warning: Tight layout not applied"]]
    # a sweep's point: its warnings are in its row, not on a worker's stderr
    real_run = point.run_scenario

    def noisy_run(*args, **kwargs):
        warnings.warn("overflow encountered in multiply", RuntimeWarning)
        return real_run(*args, **kwargs)

    monkeypatch.setattr(point, "run_scenario", noisy_run)
    row = run_point(tomllib.loads(SMALL_SCENARIO), path, {"seed": 0})
    outcomes.append(row["status"] == "ok" and row["warnings"] == "overflow encountered in multiply")
    outcomes.append(capsys.readouterr().err == "")
    record("9 messages", len(outcomes), sum(outcomes))
    assert all(outcomes), (outcomes, err)


def test_robustness_help_prints_a_single_percent(capsys):
    assert main(["robustness", "--help"]) == 0
    out = capsys.readouterr().out
    ok = "30 %)" in " ".join(out.split()) and "%%" not in out
    record("9 messages", 1, ok)
    assert ok
