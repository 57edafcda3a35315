"""``masilc check`` measures the first Markov parameters of nonlinear agents (noise-free N-step
design around u0) and refuses a relative degree of 2 before any run."""

from __future__ import annotations

import math
import re

from masilc.cli import main

from conftest import NONLINEAR_SCENARIO as SCENARIO


def _check(tmp_path, text, capsys):
    path = tmp_path / "s.toml"
    path.write_text(text)
    code = main(["check", str(path)])
    out = capsys.readouterr()
    return code, out.out, out.err


def test_check_prints_the_first_markov_parameters_of_nonlinear_agents(tmp_path, capsys):
    code, out, _ = _check(tmp_path, SCENARIO, capsys)
    assert code == 0
    line = next(line for line in out.splitlines() if line.startswith("first Markov parameters"))
    # u0 = 0, delta = 1: y(t+1) changes by k * 2 tanh(1/2) at every t (the state before t is the base trial's)
    want = 0.5 * 2 * math.tanh(0.5)
    lo, hi = (float(v) for v in re.findall(r"\|g\| = ([0-9.e+-]+)", line))
    assert math.isclose(lo, want, rel_tol=1e-3) and math.isclose(hi, want, rel_tol=1e-3), line


def test_check_refuses_a_relative_degree_of_two_in_one_line(tmp_path, capsys):
    text = SCENARIO.replace('y = "x1 + k*x2"', 'y = "x1 + 0*k"')      # u reaches y only through x2 -> x1
    code, _, err = _check(tmp_path, text, capsys)
    assert code == 2
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert "agent 1, t = 0" in err and "relative degree of 2" in err, err


def test_run_refuses_a_relative_degree_of_two_with_the_same_words(tmp_path, capsys):
    path = tmp_path / "s.toml"
    path.write_text(SCENARIO.replace('y = "x1 + k*x2"', 'y = "x1 + 0*k"'))
    assert main(["run", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "relative degree of 2" in err, err
    assert not (tmp_path / "out").exists()
