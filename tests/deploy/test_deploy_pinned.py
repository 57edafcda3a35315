"""Only the pinned agents receive y_d (unsupervised): an agent with s_j = 0 that reads a wrong y_d still computes,
bit for bit, the inputs of the centralised run (so it never used y_d), and its checkpoint holds no reference.

The agents run as threads of this process, each with its own Zenoh session (as in test_deploy_supervised.py).
"""

from __future__ import annotations

import numpy as np
import pytest

from conftest import SMALL_SCENARIO

pytest.importorskip("zenoh")

from agent_threads import run_threads  # noqa: E402
from masilc.deploy.agent import DeployedAgent  # noqa: E402
from masilc.deploy.endpoints import session_config  # noqa: E402
from masilc.deploy.launch import free_ports  # noqa: E402
from masilc.deploy.local import SimulatedAgentPlant, agent_view  # noqa: E402
from masilc.experiment import experiment  # noqa: E402
from masilc.running.checkpoint import CheckpointFolder  # noqa: E402
from masilc.scenario import load_scenario  # noqa: E402

SCENARIO = SMALL_SCENARIO.replace("iterations = 4", "iterations = 10") + """
[noise]
kind = "gaussian"
std = 0.01
seed = 3
[supervision]
enabled = false
"""


def test_an_unpinned_agent_that_reads_another_y_d_computes_the_same_inputs(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text(SCENARIO)
    wrong = tmp_path / "wrong.toml"         # what agent 2 (s_2 = 0) reads: y_d replaced
    wrong.write_text(SCENARIO.replace("values = [1, 1, 1, 1, 1, 1]", "values = [40, -7, 3, 0, 9, 1e5]"))
    exps = [experiment(load_scenario(path)), experiment(load_scenario(wrong))]
    assert agent_view(exps[0], 0).reference is not None and agent_view(exps[0], 1).reference is None
    ends = [f"tcp/127.0.0.1:{q}" for q in free_ports(2)]
    agents = []
    for j in (0, 1):
        exp = exps[j]                       # agent 1 reads the true file, agent 2 the wrong one
        sc = exp.scenario
        agents.append(DeployedAgent(agent_view(exp, j),
                                    SimulatedAgentPlant(sc.agents[j], j, 2, sc.horizon, sc.noise, exp.seed),
                                    iterations=exp.iterations, run_id="pinned-only", fingerprint=str(j),
                                    out=tmp_path / f"a{j + 1}", link_config=session_config([ends[j]], [ends[1 - j]]),
                                    timeout=60.0, sync=False))
    run_threads(agents)
    central = exps[0].run()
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
