"""``--laws`` parameters (class 12): held to the scenario file's rules, typed, never a traceback."""

import json

import pytest

from conftest import SMALL_SCENARIO, write_scenario
from harden_cli import judge
from harden_counts import record
from masilc.cli import main
from masilc.compare import parse_law_list
from masilc.errors import MasilcError
from masilc.laws.base import make_law

REFUSED = [
    ("paper:gain=nan", "finite"),
    ("paper:gain=inf", "finite"),
    ("paper:gain=-inf", "finite"),
    ("auto:iterations=nan", "finite"),
    ("auto:iterations=inf", "finite"),
    ("auto:iterations=1" + "0" * 400, "magnitude"),
    ("auto:families=1", "wrong type"),
    ("paper:gain=1e150", "magnitude limit 1e+100"),
    ("paper:gain=-1e101", "magnitude"),
    ("paper:gain=1:gain=2", "gain is given twice"),
    ("averaged:start=1:start=2", "start is given twice"),
    ("averaged:start=1.5", "averaged"),
    ("averaged:start=9", "start = 9 is after final = 4"),
    ("paper:gain=x", "expects a number"),
    ("paper:gain=", "no value"),
    ("paper:nosuch=1", "unknown parameter"),
    ("averaged:base=nosuch", "base"),
]


@pytest.fixture
def small(tmp_path):
    return write_scenario(tmp_path, SMALL_SCENARIO)


def test_bad_law_parameters_are_refused_with_one_line(tmp_path, small, capsys):
    outcomes = []
    for laws, needle in REFUSED:
        clean, info = judge(["compare", small, "--laws", laws, "--out", tmp_path / "o"], capsys,
                            watch=tmp_path, expect=needle)
        outcomes.append((laws, clean, info))
    record("12 law parameters", len(outcomes), sum(o[1] for o in outcomes))
    assert [o for o in outcomes if not o[1]] == []


def test_integer_string_and_list_parameters_can_be_set(tmp_path, small, capsys):
    laws = dict(parse_law_list("averaged:start=1,auto:families=paper+norm-optimal,averaged:base=p-type:start=2",
                               iterations=4, tolerance=None))
    a = laws["averaged:start=1"]
    assert (a.start, a.final, a.base.name) == (1, 4, "paper")     # final: the run's last iteration
    assert tuple(laws["auto:families=paper+norm-optimal"].families) == ("paper", "norm-optimal")
    assert laws["averaged:base=p-type:start=2"].base == make_law("p-type")
    assert main(["compare", small, "--laws", "averaged:start=1,paper", "--out", str(tmp_path / "c")]) == 0
    rows = json.loads((tmp_path / "c" / "comparison.json").read_text())["laws"]
    assert rows[0]["law_params"]["start"] == 1 and rows[0]["law_params"]["final"] == 4
    record("12 law parameters", 2, 2)


def test_the_api_refuses_a_parameter_of_the_wrong_type():
    with pytest.raises(MasilcError, match="law 'auto': a parameter has the wrong type"):
        make_law("auto", iterations=3, families=1)
    record("12 law parameters", 1, 1)
