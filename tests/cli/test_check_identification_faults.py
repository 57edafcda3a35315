"""``masilc check`` names the [faults] that corrupt the identified IOCPs: the plant faults act on the
identification trials, the network faults only on the learning's consensus error."""

from __future__ import annotations

import dataclasses
import textwrap

import numpy as np
import pytest

from masilc.cli import main
from masilc.errors import MasilcError
from masilc.experiment import experiment
from masilc.scenario import load_scenario

from conftest import FAULTY_SCENARIO as BASE


def write(tmp_path, text):
    p = tmp_path / "f.toml"
    p.write_text(textwrap.dedent(BASE) + textwrap.dedent(text))
    return p


def check_lines(path, capsys):
    assert main(["check", str(path)]) == 0
    return capsys.readouterr().out.splitlines()


def identified(scenario):
    return experiment(scenario, iterations=0).run(analysis=False).identification.iocp


@pytest.mark.parametrize("faults, name", [
    ("initial_shift = { std = 0.05 }", "faults.initial_shift (std 0.05)"),
    ("disturbance = { std = 0.05 }", "faults.disturbance (on the output)"),
])
def test_a_plant_fault_is_named_and_does_change_the_identified_iocps(tmp_path, capsys, faults, name):
    path = write(tmp_path, "[identification]\ndelta = 1.0\n[faults]\n" + faults + "\n")
    warned = [line for line in check_lines(path, capsys) if line.startswith("warning:") and "identification" in line]
    assert len(warned) == 1 and name in warned[0], warned
    sc = load_scenario(path)
    assert not np.allclose(identified(sc), identified(dataclasses.replace(sc, faults=None)), rtol=1e-9, atol=0)


def test_a_saturation_that_clips_the_identification_inputs_is_named_and_the_run_refuses_them(tmp_path, capsys):
    path = write(tmp_path, "[identification]\ndelta = 1.0\n[faults]\nsaturation = { limit = 0.5 }\n")
    warned = [line for line in check_lines(path, capsys) if line.startswith("warning:") and "identification" in line]
    assert len(warned) == 1 and "faults.saturation [-0.5, 0.5] clips" in warned[0], warned
    with pytest.raises(MasilcError, match="not applied as planned"):
        identified(load_scenario(path))


def test_a_saturation_the_identification_does_not_reach_and_network_faults_give_no_warning(tmp_path, capsys):
    path = write(tmp_path, "[identification]\ndelta = 1.0\n[faults]\nsaturation = { limit = 5.0 }\n"
                           "packet_loss = 0.3\n")
    lines = check_lines(path, capsys)
    assert not [line for line in lines if line.startswith("warning:") and "identification" in line], lines
    assert any("network faults act on the learning's consensus error only" in line for line in lines)
    sc = load_scenario(path)
    np.testing.assert_array_equal(identified(sc), identified(dataclasses.replace(sc, faults=None)))
