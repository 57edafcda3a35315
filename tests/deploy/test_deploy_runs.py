"""Deployed runs: agent processes on loopback, over Zenoh, against the centralised run.

Every process is started with a time limit and killed when a test ends,
passed or failed.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from conftest import SMALL_SCENARIO, write_scenario
from masilc.cli import main
from masilc.running.history import History

zenoh = pytest.importorskip("zenoh")

SIGNALS = ("inputs", "outputs", "consensus", "true_outputs")


@pytest.fixture
def processes():
    """Processes started by a test; all are killed at its end."""
    started: list[subprocess.Popen] = []
    yield started
    for p in started:
        if p.poll() is None:
            p.kill()
        p.wait(timeout=30)


def start(processes, args, **kwargs):
    p = subprocess.Popen([sys.executable, "-m", "masilc", *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         **kwargs)
    processes.append(p)
    return p


def finish(p, limit=150):
    out, err = p.communicate(timeout=limit)
    assert p.returncode == 0, err.decode()[-2000:]
    return out.decode(), err.decode()


def assert_same_run(run_dir, deploy_dir):
    """The two result sets hold the same numbers, bit for bit."""
    a, b = History.load(run_dir / "history.npz"), History.load(deploy_dir / "history.npz")
    for name in SIGNALS:
        x, y = getattr(a, name), getattr(b, name)
        assert x is not None and y is not None and x.shape == y.shape, name
        assert np.array_equal(x, y), f"{name}: max difference {np.max(np.abs(x - y))}"
    assert np.array_equal(a.identification.iocp, b.identification.iocp)
    sa, sb = (json.loads((d / "summary.json").read_text()) for d in (run_dir, deploy_dir))
    for key in sa:
        if key != "metadata":
            assert sa[key] == sb[key], key
    deployed = sb["metadata"]["deploy"]
    assert deployed["input_mismatch"] == 0.0 and deployed["consensus_mismatch"] == 0.0
    return sb


def centralised(path, out: Path) -> Path:
    """The scenario's centralised run (what ``masilc run`` computes), as summary.json and history.npz."""
    from masilc.experiment import experiment
    from masilc.results import summarize, write_json
    from masilc.scenario import load_scenario

    s = load_scenario(path)
    history = experiment(s).run()
    out.mkdir()
    history.save(out / "history.npz")
    summary = summarize(history, name=s.name)
    summary["files"] = ["summary.json", "history.npz", "tracking_error.png", "outputs.png", "iocp.png"]
    write_json(summary, out / "summary.json")
    return out


def wait_for(predicate, limit, what):
    end = time.monotonic() + limit
    while time.monotonic() < end:
        value = predicate()
        if value:
            return value
        time.sleep(0.01)
    raise AssertionError(f"timed out waiting for {what}")


def test_example1_deployed_as_four_processes_equals_masilc_run(tmp_path):
    assert main(["run", "example1", "--out", str(tmp_path / "run"), "--iterations", "3"]) == 0
    assert main(["deploy", "example1", "--out", str(tmp_path / "dep"), "--iterations", "3", "--timeout", "120"]) == 0
    summary = assert_same_run(tmp_path / "run", tmp_path / "dep")
    d = summary["metadata"]["deploy"]
    assert len(d["agents"]) == 4 and summary["identification_trials"] == 81 and summary["learning_trials"] == 3
    # every agent sends one output per iteration; each of the 6 links of Figure 1 delivers it
    assert d["messages_sent"] == 4 * 4 and d["messages_received"] == 6 * 4
    assert all(a["plant_trials"] == 81 + 3 for a in d["agents"])
    assert (tmp_path / "dep" / "report.html").exists()


NOISY = SMALL_SCENARIO.replace("iterations = 4", "iterations = 80") + """
[noise]
kind = "gaussian"
std = 0.01
seed = 3
[law]
kind = "norm-optimal"
weight = 0.1
"""


def staging(out: Path) -> Path:
    return out.parent / f".{out.name}.masilc-partial" / "agents"


@pytest.mark.slow
def test_an_agent_killed_and_restarted_resumes_with_the_same_numbers(tmp_path, processes):
    path = write_scenario(tmp_path, NOISY)
    out = tmp_path / "dep"
    p = start(processes, ["deploy", path, "--out", str(out), "--timeout", "60"])
    work = staging(out)
    pids = wait_for(lambda: (work / "agents.json").exists() and json.loads((work / "agents.json").read_text()),
                    60, "the agents' process ids")
    ckpt = work / "agent_2" / "checkpoint"
    wait_for(lambda: ckpt.is_dir() and len(list(ckpt.glob("trial_*"))) >= 7 + 2 * 20, 90, "20 iterations of agent 2")
    os.kill(pids["pids"][1], signal.SIGKILL)
    finish(p)
    summary = assert_same_run(centralised(path, tmp_path / "run"), out)
    d = summary["metadata"]["deploy"]
    second = d["agents"][1]
    assert d["restarts"] == 1 and second["resumed_from_record"] >= 7 + 2 * 20
    assert second["plant_trials"] == 7 + 80 == summary["identification_trials"] + summary["learning_trials"]


def test_stale_foreign_and_unparseable_messages_are_counted_and_ignored(tmp_path, processes):
    from masilc.deploy import wire
    from masilc.deploy.endpoints import session_config

    path = write_scenario(tmp_path, NOISY.replace("iterations = 80", "iterations = 150"))
    out = tmp_path / "dep"
    p = start(processes, ["deploy", path, "--out", str(out), "--timeout", "60"])
    work = staging(out)
    info = wait_for(lambda: (work / "agents.json").exists() and json.loads((work / "agents.json").read_text()),
                    60, "the agents' endpoints")
    run = info["run_id"]
    ckpt = work / "agent_2" / "checkpoint"
    wait_for(lambda: ckpt.is_dir() and len(list(ckpt.glob("trial_*"))) >= 7 + 2 * 10, 90, "10 iterations of agent 2")
    values = np.ones(6)
    hostile = [(f"masilc/{run}/0/0", wire.encode(wire.Message(run, 0, 0, "output", values))),   # iteration 0 again
               (f"masilc/{run}/1/0", wire.encode(wire.Message(run, 1, 1, "output", values))),   # header: agent 1
               (f"masilc/{run}/2/0", b"not a masilc message"),
               ("masilc/another-run/500/0", wire.encode(wire.Message("another-run", 500, 0, "output", values)))]
    intruder = zenoh.open(session_config([], [info["endpoints"][1]]))
    try:
        end = time.monotonic() + 60
        while p.poll() is None and time.monotonic() < end:   # until the run is over
            for key, data in hostile:
                intruder.put(key, data)
            time.sleep(0.1)
    finally:
        intruder.close()
    finish(p)
    summary = assert_same_run(centralised(path, tmp_path / "run"), out)   # nothing of it was used
    ignored = summary["metadata"]["deploy"]["agents"][1]["messages"]["ignored"]
    assert ignored["duplicate"] + ignored["stale"] >= 1
    assert ignored["foreign"] >= 1 and ignored["unparseable"] >= 1 and ignored["other_run"] >= 1


PLANT = """
import time
import numpy as np

calls = 0


def trial(u):
    # agent 1 of the small scenario: x(t+1) = 0.3 x(t) + u(t), y = x; trial {late} comes {pause} s late
    global calls
    calls += 1
    if calls == {late}:
        time.sleep({pause})
    x, y = 0.0, np.empty(len(u))
    for t, v in enumerate(u):
        x = 0.3 * x + v
        y[t] = x
    return y
"""


@pytest.mark.parametrize("policy", ["hold", "drop"])
def test_a_message_past_its_deadline_is_handled_by_the_fault_policy(tmp_path, processes, policy):
    """Agent 1's 3rd learning trial comes 2 s late; agent 2 (deadline 1.2 s) handles its output as lost.

    The two agents receive each other's outputs, so they go in step: agent 2's wait for
    iteration 3 starts when agent 1's slow trial does.
    """
    text = SMALL_SCENARIO.replace("iterations = 4", "iterations = 6").replace(
        "laplacian = [[0, 0], [-0.5, 0.5]]", "laplacian = [[0.5, -0.5], [-0.5, 0.5]]") + f'[faults]\npacket_loss = 0.0\npolicy = "{policy}"\nseed = 1\n'
    path = write_scenario(tmp_path, text)
    (tmp_path / "slow_plant.py").write_text(PLANT.replace("{late}", str(7 + 3)).replace("{pause}", "2.0"))
    env = {**os.environ, "PYTHONPATH": str(tmp_path) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    from masilc.deploy.launch import free_ports

    ports = free_ports(2)
    ends = [f"tcp/127.0.0.1:{q}" for q in ports]
    common = ["--run-id", f"late-{policy}", "--timeout", "60"]
    a1 = start(processes, ["agent", path, "--agent", "1", "--out", str(tmp_path / "a1"), "--listen", ends[0],
                           "--connect", ends[1], "--plant", "slow_plant:trial", *common], env=env)
    a2 = start(processes, ["agent", path, "--agent", "2", "--out", str(tmp_path / "a2"), "--listen", ends[1],
                           "--connect", ends[0], "--deadline", "1.2", *common], env=env)
    finish(a1), finish(a2)
    facts = json.loads((tmp_path / "a2" / "agent.json").read_text())
    with np.load(tmp_path / "a2" / "agent.npz") as a:
        u, y, xi = a["inputs"], a["outputs"], a["consensus"]
    with np.load(tmp_path / "a1" / "agent.npz") as a:
        y1 = a["outputs"]
    late = [r["k"] for r in facts["network_records"] if r["late"]]
    assert 3 in late, facts["network_records"]
    ref = np.ones(6)
    got = -1
    for k in range(len(xi)):
        if k in late:
            if policy == "drop":    # nothing present: ξ_2 = 0, and agent 2 keeps its input
                assert np.array_equal(xi[k], np.zeros(6)) and np.array_equal(u[k + 1], u[k])
                continue
            source = y1[got]        # hold: the last output that came in time
        else:
            source, got = y1[k], k
        np.testing.assert_allclose(xi[k], 0.5 * ((ref - y[k]) - (ref - source)), rtol=1e-12, atol=1e-14)
    assert facts["messages"]["ignored"]["stale"] >= 1      # the late output, when it finally came


LOSSY = SMALL_SCENARIO.replace("iterations = 4", "iterations = 25").replace(
    "laplacian = [[0, 0], [-0.5, 0.5]]", "laplacian = [[0.5, -0.5], [-0.5, 0.5]]") + """
[faults]
packet_loss = 0.3
policy = "hold"
seed = 2
[supervision]
enabled = false
"""


def test_a_loss_pattern_injected_at_reception_gives_the_simulated_packet_loss(tmp_path):
    """30 % of the messages (and of y_d to the pinned agent) dropped where they are received, from
    the [faults] seed: the numbers of the centralised run with the same [faults] table."""
    path = write_scenario(tmp_path, LOSSY)
    assert main(["deploy", path, "--out", str(tmp_path / "dep"), "--timeout", "60"]) == 0
    central = centralised(path, tmp_path / "run")
    summary = assert_same_run(central, tmp_path / "dep")
    faults = summary["metadata"]["network_faults"]
    lost = sum(len(r["lost"]) for r in faults)
    assert lost >= 3 and sum(len(r["leader_lost"]) for r in faults) >= 1     # the pattern did drop some
    assert faults == json.loads((central / "summary.json").read_text())["metadata"]["network_faults"]
    ignored = summary["metadata"]["deploy"]["ignored"]
    assert ignored["pattern"] <= lost      # a dropped output is counted when it comes


STOPPING = SMALL_SCENARIO.replace("iterations = 4", "iterations = 8") + """
[identification]
delta = 0.5
[safety]
input_limit = 0.9
"""


def test_an_input_limit_is_kept_by_every_agent_as_masilc_run_keeps_it(tmp_path):
    """Agent 1's updates head past the limit (y(1) = 1 needs u(0) = 1 > 0.9): its supervisor scales its own
    step to the limit and holds the sample that sits there, agent 2's goes on; every agent takes the same
    decisions from one shared flag per step, and the merged run is the centralised one, supervised as
    masilc run supervises it, without an input beyond the limit."""
    path = write_scenario(tmp_path, STOPPING)
    assert main(["deploy", path, "--out", str(tmp_path / "dep"), "--timeout", "60"]) == 0
    from masilc.experiment import experiment
    from masilc.scenario import load_scenario

    central = experiment(load_scenario(path)).run()
    deployed = History.load(tmp_path / "dep" / "history.npz")
    assert central.metadata["stop_reason"] == deployed.metadata["stop_reason"] == "completed"
    for name in SIGNALS:
        assert np.array_equal(getattr(central, name), getattr(deployed, name)), name
    assert np.abs(deployed.inputs).max() <= 0.9 and np.abs(deployed.inputs[:, 0, 0]).max() == 0.9
    decisions = [(d["k"], d["action"]) for d in central.metadata["supervision"]["decisions"]]
    assert ("input" in {a for _, a in decisions})
    one, two = (json.loads((tmp_path / "dep" / "agents" / f"agent_{j}" / "agent.json").read_text()) for j in (1, 2))
    assert one["stop_reason"] == two["stop_reason"] == "completed"
    for facts in (one, two):
        assert [(d["k"], d["action"]) for d in facts["supervision"]["decisions"]] == decisions
    assert one["plant_trials"] == two["plant_trials"] == 7 + deployed.inputs.shape[0] - 1


def test_agents_started_by_hand_and_gathered_equal_the_centralised_run(tmp_path, processes, capsys):
    """``masilc agent`` per agent (as on two machines: explicit endpoints, the default run id), then
    ``masilc deploy --gather`` merges their folders into the usual result set."""
    from masilc.deploy.launch import free_ports

    path = write_scenario(tmp_path, NOISY.replace("iterations = 80", "iterations = 12"))
    ends = [f"tcp/127.0.0.1:{q}" for q in free_ports(2)]
    agents = [start(processes, ["agent", path, "--agent", str(j + 1), "--out", str(tmp_path / f"a{j + 1}"),
                                "--listen", ends[j], "--connect", ends[1 - j], "--timeout", "60"]) for j in range(2)]
    for p in agents:
        finish(p)
    folders = [str(tmp_path / "a2"), str(tmp_path / "a1")]          # any order
    assert main(["deploy", path, "--out", str(tmp_path / "dep"), "--gather", *folders]) == 0
    assert_same_run(centralised(path, tmp_path / "run"), tmp_path / "dep")
    capsys.readouterr()
    assert main(["deploy", path, "--out", str(tmp_path / "dep2"), "--gather", folders[0]]) == 2
    assert "--gather: no folder of agent(s) 1" in capsys.readouterr().err
    assert main(["deploy", path, "--out", str(tmp_path / "dep3"), "--seed", "9", "--gather", *folders]) == 2
    assert "ran another scenario, seed or K" in capsys.readouterr().err
