"""Progress on stderr: phases named, trials counted, on a terminal only."""

from __future__ import annotations

import io
import sys

import pytest

from masilc.cli import main


class Terminal(io.StringIO):
    """A stderr that says it is a terminal."""

    def isatty(self):
        return True


def test_run_names_the_identification_and_its_trials_on_a_terminal(tmp_path, monkeypatch):
    err = Terminal()
    monkeypatch.setattr(sys, "stderr", err)
    assert main(["run", "example1", "--iterations", "2", "--out", str(tmp_path / "r")]) == 0
    text = err.getvalue()
    # example1: N = 80, Q = 1, so N + 1 = 81 identification trials, then 3 measured iterations
    assert "example1: identification, 81 plant trials" in text
    assert "example1: learning" in text and "84/84" in text


def test_compare_and_robustness_count_their_runs(tmp_path, monkeypatch):
    err = Terminal()
    monkeypatch.setattr(sys, "stderr", err)
    assert main(["compare", "example1", "--laws", "paper,p-type", "--iterations", "1", "--out", str(tmp_path / "c")]) == 0
    assert main(["robustness", "example1", "--laws", "p-type", "--faults", "packet_loss=0:0.5", "--iterations", "1",
                 "--out", str(tmp_path / "b")]) == 0
    text = err.getvalue()
    assert "[1/2] paper" in text and "[2/2] p-type" in text
    assert "[1/2] packet_loss = 0, p-type" in text and "[2/2] packet_loss = 0.5, p-type" in text


@pytest.mark.parametrize("argv", [["run", "example1", "--iterations", "2"]])
def test_quiet_when_not_a_terminal(tmp_path, capsys, argv):
    assert main(argv + ["--out", str(tmp_path / "q")]) == 0
    err = capsys.readouterr().err
    assert "plant trials" not in err and "learning" not in err and "\r" not in err


def test_check_predict_says_what_it_is_doing(monkeypatch, capsys):
    err = Terminal()
    monkeypatch.setattr(sys, "stderr", err)
    assert main(["check", "example1", "--predict"]) == 0
    assert "predicting: the identification on the simulated agents (81 trials)" in err.getvalue()
