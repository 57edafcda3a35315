"""The [law] tables of the noise-aware wrappers: built as written, bad ones refused in one line (exit 2)."""

import pytest

from conftest import SMALL_SCENARIO, assert_check_and_run_refuse, write_scenario
from masilc.laws import AveragedLaw, GatedLaw, NormOptimalLaw, ReciprocalIOCPLaw
from masilc.scenario import load_scenario


def test_wrapper_tables_build_the_laws(tmp_path):
    s = load_scenario(write_scenario(tmp_path, SMALL_SCENARIO + '[law]\nkind = "averaged"\nbase = "paper"\nstart = 1\n'))
    assert s.law == AveragedLaw(base=ReciprocalIOCPLaw(), start=1, final=4)   # final: the scenario's iterations
    s = load_scenario(write_scenario(tmp_path, SMALL_SCENARIO + '[law]\nkind = "gated"\nweight = 0.1\nlevel = 0.01\n'
                                               'noise_std = 0.02\n'))
    assert s.law == GatedLaw(base=NormOptimalLaw(weight=0.1), level=0.01, noise_std=0.02)


@pytest.mark.parametrize("table, message", [
    ('[law]\nkind = "averaged"\nstart = -1', "law.start: expected an integer >= 0, got -1"),
    ('[law]\nkind = "averaged"\nstart = 5\nfinal = 3', "law.start: start = 5 is after final = 3"),
    ('[law]\nkind = "averaged"\nfinal = 2.5', "law.final: expected an integer >= 1, got 2.5"),
    ('[law]\nkind = "averaged"\nlevel = 0.1', "law.level: unknown key"),
    ('[law]\nkind = "gated"\nlevel = 1.0', "law.level: must be in (0, 1), got 1.0"),
    ('[law]\nkind = "gated"\nnoise_std = -0.1', "law.noise_std: must be >= 0"),
    ('[law]\nkind = "gated"\nbase = "averaged"', "law.base: expected an unconstrained linear law kind"),
])
def test_bad_wrapper_tables_give_one_line_and_exit_2(tmp_path, capsys, table, message):
    assert_check_and_run_refuse(tmp_path, capsys, SMALL_SCENARIO + table, message)
