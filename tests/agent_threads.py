"""Deployed agents as threads of the test process, each with its own Zenoh session on loopback (the runtime of
``masilc agent`` without a process start per agent), and the comparisons of a deployed run with masilc run's.

Imported by the tests of ``tests/deploy/`` (after their ``pytest.importorskip("zenoh")``).
"""

from __future__ import annotations

import json
import threading

import numpy as np

from masilc.cli import main
from masilc.deploy.agent import DEFAULT_SHARING, DeployedAgent
from masilc.deploy.endpoints import session_config
from masilc.deploy.launch import agent_peers, free_ports
from masilc.deploy.local import SimulatedAgentPlant, agent_view
from masilc.deploy.merge import merge_history, read_agent

#: Example 1's four agents (eqs. 5.1-5.4) as the [[agents]] tables of a scenario.
EXAMPLE1_AGENTS = """
[[agents]]
A = [[1, 0.009, 0], [0, 1, 0.009], [-0.0540, -0.2711, "0.237 - 0.27*exp(-2*t)"]]
b = [0, 0, 0.009]
c = [6, 30, "84 + 30*exp(-2*t)"]
u0 = 0.1
[[agents]]
A = [[1, 0.009, 0], [0, 1, 0.009], [-0.0540, -0.2711, "0.237 - 0.27*exp(-2*t)"]]
b = [0, 0, 0.009]
c = [6, 30, "55 + 30*exp(-2*t)"]
u0 = 0.1
[[agents]]
A = [[1, 0.009, 0], [0, 1, 0.009], [-0.0540, -0.2711, "0.237 - 0.27*exp(-2*t)"]]
b = [0, 0, 0.009]
c = [6, 30, "75 + 20*exp(-2*t)"]
u0 = 0.1
[[agents]]
A = [[1, 0.009, 0], [0, 1, 0.009], [-0.0540, -0.2711, "0.237 - 0.27*exp(-2*t)"]]
b = [0, 0, 0.009]
c = [6, 25, "60 + 30*exp(-2*t)"]
u0 = 0.1
"""

#: Example 1's graph (Figure 1): its Laplacian and pinning gains as a [topology] table.
EXAMPLE1_TOPOLOGY = """
[topology]
laplacian = [[0.4, -0.4, 0, 0], [-0.2, 0.7, -0.5, 0], [0, -0.2, 0.7, -0.5], [0, 0, -0.2, 0.2]]
pinning = [0.2, 0, 0, 0.2]
"""


def run_threads(agents, join: float = 120.0) -> None:
    """Every agent's ``run()`` on a thread of its own, all started before any is joined; what any raised is
    raised here (as an AssertionError listing them)."""
    errors = []

    def run(agent):
        try:
            agent.run()
        except BaseException as exc:   # reported below
            errors.append(exc)

    threads = [threading.Thread(target=run, args=(a,)) for a in agents]
    for t in threads:
        t.start()
    for t in threads:
        t.join(join)
    assert not errors, errors


def deployed_agents(exp, folder, run_id: str, plants=None, also_connect=(), sharing=DEFAULT_SHARING,
                    timeout: float = 60.0):
    """Every agent of ``exp`` with its own Zenoh session (its simulator, or ``plants[j]``), each connected to its
    in- and out-neighbours, and to every agent when the max-consensus is shared run-wide (``sharing``), and to
    ``also_connect``; not started."""
    sc = exp.scenario
    M, N = sc.n_agents, sc.horizon
    ends = [f"tcp/127.0.0.1:{p}" for p in free_ports(M)]
    runners = []
    for j in range(M):
        view = agent_view(exp, j)
        peers = [ends[i] for i in agent_peers(view, j, sharing)] + list(also_connect)
        plant = SimulatedAgentPlant(sc.agents[j], j, M, N, sc.noise, exp.seed) if plants is None else plants[j]
        runners.append(DeployedAgent(view, plant, iterations=exp.iterations, run_id=run_id, fingerprint="t",
                                     out=folder / f"agent_{j + 1}", link_config=session_config([ends[j]], peers),
                                     timeout=timeout, sync=False, sharing=sharing))
    return runners


def deployed(exp, folder, run_id: str, plants=None, also_connect=(), sharing=DEFAULT_SHARING):
    """:func:`deployed_agents` run as threads; (history, check, facts) as merged."""
    M = exp.scenario.n_agents
    run_threads(deployed_agents(exp, folder, run_id, plants, also_connect, sharing))
    agents = [read_agent(folder / f"agent_{j + 1}") for j in range(M)]
    history, check = merge_history(exp, agents)
    return history, check, [f for f, _ in agents]


def assert_same_signals(central, history, check, names=("inputs", "outputs", "consensus", "true_outputs")):
    """The merged deployed ``history`` holds ``central``'s signals bit for bit, and the merge found no mismatch."""
    for name in names:
        a, b = getattr(central, name), getattr(history, name)
        assert a.shape == b.shape and np.array_equal(a, b), name
    assert check["input_mismatch"] == 0.0 and check["consensus_mismatch"] == 0.0


def run_and_deploy(tmp_path, path):
    """``masilc run`` and ``masilc deploy`` of the scenario file ``path``: both summaries, every entry but the
    metadata already compared equal."""
    assert main(["run", str(path), "--out", str(tmp_path / "run")]) == 0
    assert main(["deploy", str(path), "--out", str(tmp_path / "dep"), "--timeout", "120"]) == 0
    a, b = (json.loads((tmp_path / d / "summary.json").read_text()) for d in ("run", "dep"))
    for key in a:
        if key != "metadata":
            assert a[key] == b[key], key
    return a, b
