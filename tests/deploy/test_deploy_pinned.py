"""Only the pinned agents receive y_d: an agent with s_j = 0 that reads a wrong y_d still computes, bit for bit,
the inputs of the centralised run (so it never used y_d), and its checkpoint holds no reference."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from conftest import SMALL_SCENARIO
from masilc.deploy.local import agent_view
from masilc.experiment import experiment
from masilc.running.checkpoint import CheckpointFolder
from masilc.scenario import load_scenario

pytest.importorskip("zenoh")

SCENARIO = SMALL_SCENARIO.replace("iterations = 4", "iterations = 10") + """
[noise]
kind = "gaussian"
std = 0.01
seed = 3
[supervision]
enabled = false
"""


def test_an_unpinned_agent_that_reads_another_y_d_computes_the_same_inputs(tmp_path):
    from masilc.deploy.launch import free_ports

    path = tmp_path / "s.toml"
    path.write_text(SCENARIO)
    wrong = tmp_path / "wrong.toml"         # what agent 2 (s_2 = 0) reads: y_d replaced
    wrong.write_text(SCENARIO.replace("values = [1, 1, 1, 1, 1, 1]", "values = [40, -7, 3, 0, 9, 1e5]"))
    exp = experiment(load_scenario(path))
    assert agent_view(exp, 0).reference is not None and agent_view(exp, 1).reference is None
    ends = [f"tcp/127.0.0.1:{q}" for q in free_ports(2)]
    procs = []
    try:
        for j, scenario in ((0, path), (1, wrong)):
            procs.append(subprocess.Popen(
                [sys.executable, "-m", "masilc", "agent", str(scenario), "--agent", str(j + 1),
                 "--out", str(tmp_path / f"a{j + 1}"), "--listen", ends[j], "--connect", ends[1 - j],
                 "--run-id", "pinned-only", "--timeout", "60"], stdout=subprocess.PIPE, stderr=subprocess.PIPE))
        for p in procs:
            _, err = p.communicate(timeout=150)
            assert p.returncode == 0, err.decode()[-2000:]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
    central = exp.run()
    for j in (0, 1):
        with np.load(tmp_path / f"a{j + 1}" / "agent.npz") as got:
            assert np.array_equal(got["inputs"], central.inputs[:, j]), f"agent {j + 1}"
            assert np.array_equal(got["consensus"], central.consensus[:, j]), f"agent {j + 1}"
    assert not np.array_equal(central.inputs[-1], central.inputs[0])      # it learned
    for j, holds in ((0, True), (1, False)):      # the unpinned agent's checkpoint stores no reference
        ckpt = CheckpointFolder.open(tmp_path / f"a{j + 1}" / "checkpoint")
        try:
            assert ("reference" in ckpt.arrays) is holds
        finally:
            ckpt.close()
