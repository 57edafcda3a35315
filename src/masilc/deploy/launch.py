"""``masilc agent`` (one agent's process) and ``masilc deploy`` (all of them on this machine).

:func:`run_agent` builds agent J's view of the scenario, its plant and its
Zenoh session and runs it (:class:`~masilc.deploy.agent.DeployedAgent`).

:func:`deploy` is the coordinator of a run on one machine: it checks the
scenario for every agent, picks free loopback ports, starts the M agent
processes (Zenoh peers on ``tcp/127.0.0.1:PORT``, each connected to its
neighbours), restarts an agent that was killed (it resumes from its own
checkpoint), and once all have finished merges their results into the
usual result set.  It never computes an agent's update: it starts and
stops processes and gathers what they wrote.
"""

from __future__ import annotations

import hashlib
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

from masilc.deploy.agent import DEFAULT_SHARING, DeployedAgent
from masilc.deploy.auto import COMMISSIONED, AutoChoice
from masilc.deploy.commission import Coordinator
from masilc.deploy.endpoints import default_endpoint, parse_endpoint, session_config
from masilc.deploy.faulted import simulated_agent_plant
from masilc.deploy.local import FunctionAgentPlant, agent_view, load_entry_point
from masilc.deploy.shared import SHARING
from masilc.deploy.wire import check_run_id
from masilc.errors import MasilcError
from masilc.experiment import experiment
from masilc.scenario import load_scenario

__all__ = ["run_agent", "run_coordinator", "deploy", "gather", "fingerprint", "default_run_id", "free_ports", "agent_peers",
           "PIDS", "COORDINATOR"]

#: The coordinator's list of agent processes, in its working folder (for tests and operators).
PIDS = "agents.json"
#: What the coordinator's commissioning sent and decided (law auto), in the same folder.
COORDINATOR = "coordinator.json"
#: ``masilc coordinate``'s default endpoint (loopback, below the agents' default ports).
COORDINATOR_ENDPOINT = "tcp/127.0.0.1:7446"


def fingerprint(path: Path, *, seed, iterations: int) -> str:
    """sha256 of the scenario file's bytes, the seed and K: what a checkpoint must match."""
    h = hashlib.sha256(Path(path).read_bytes())
    h.update(json.dumps([seed, int(iterations)]).encode())
    return h.hexdigest()


def default_run_id(scenario, fp: str) -> str:
    """``<scenario name>-<12 hex digits of the fingerprint>``: the same for every agent of a run."""
    name = "".join(c if c.isalnum() or c in "_.-" else "-" for c in scenario.name)[:40] or "run"
    return f"{name}-{fp[:12]}"


def _settings(scenario_path, *, iterations, seed):
    """The run of the scenario file (:func:`masilc.experiment.experiment`), --iterations and --seed checked."""
    if iterations is not None and iterations < 0:
        raise MasilcError(f"--iterations: must be >= 0, got {iterations}")
    if seed is not None and not 0 <= seed <= 2**63 - 1:
        raise MasilcError(f"--seed: must be >= 0, got {seed}")
    return experiment(load_scenario(scenario_path), iterations=iterations, seed=seed)


def run_agent(scenario_path, agent: int, out, *, listen=None, connect=None, plant=None, run_id=None,
              config=None, deadline=None, timeout: float = 600.0, iterations=None, seed=None,
              sync: bool = True, share: str = DEFAULT_SHARING) -> dict:
    """Run agent ``agent`` (1-based) of the scenario; the facts it wrote to ``out/agent.json``.

    Without ``connect`` (and without a configuration file) it connects to its neighbours'
    default endpoints, and, when a supervisor's max-consensus is shared run-wide
    (``share="broadcast"``), to every agent's: each must reach every other."""
    exp = _settings(scenario_path, iterations=iterations, seed=seed)
    scenario, K, seed = exp.scenario, exp.iterations, exp.seed
    M = scenario.n_agents
    if isinstance(agent, bool) or not isinstance(agent, int) or not 1 <= agent <= M:
        raise MasilcError(f"--agent: {scenario.name} has agents 1..{M}, got {agent}")
    j = agent - 1
    view = agent_view(exp, j)
    if deadline is not None and not (deadline > 0 and deadline < 1e6):
        raise MasilcError(f"--deadline: expected seconds > 0, got {deadline}")
    if not (timeout > 0 and timeout < 1e7):
        raise MasilcError(f"--timeout: expected seconds > 0, got {timeout}")
    if share not in SHARING:
        raise MasilcError(f"--share: expected one of {', '.join(SHARING)}, got {share!r}")
    listen = [parse_endpoint(e, "--listen") for e in (listen or ([] if config else [default_endpoint(j)]))]
    if connect is None:
        connect = [] if config else [default_endpoint(i) for i in agent_peers(view, j, share)]
    connect = [parse_endpoint(e, "--connect") for e in connect]
    fp = fingerprint(scenario_path, seed=seed, iterations=K)
    run_id = default_run_id(scenario, fp) if run_id is None else check_run_id(run_id)
    if plant is not None:
        the_plant = FunctionAgentPlant(load_entry_point(plant), j, scenario.horizon, name=plant)
    else:
        the_plant = simulated_agent_plant(exp, j)
    cfg = session_config(listen, connect, config)
    out = Path(out)
    _check_out(out)
    runner = DeployedAgent(view, the_plant, iterations=K, run_id=run_id, fingerprint=fp, out=out,
                           link_config=cfg, deadline=deadline, timeout=timeout, sync=sync, sharing=share)
    return runner.run()


def agent_peers(view, j: int, share: str) -> list[int]:
    """The agents agent j connects to: its neighbours, and every other agent when its supervisor's
    max-consensus is shared run-wide."""
    if share == "broadcast" and view.rounds is not None:
        return [i for i in range(view.n_agents) if i != j]
    return sorted(set(view.senders) | set(view.receivers))


def run_coordinator(scenario_path, out, *, listen=None, connect=None, run_id=None, config=None,
                    timeout: float = 600.0, iterations=None, seed=None) -> dict:
    """Serve the commissioning of the scenario's law (``auto``) to its agents started elsewhere
    (``masilc agent ... --connect`` this endpoint) until each has said it is done; the facts it wrote to
    ``out/coordinator.json``."""
    exp = _settings(scenario_path, iterations=iterations, seed=seed)
    scenario, K, seed = exp.scenario, exp.iterations, exp.seed
    if exp.law.name not in COMMISSIONED:
        raise MasilcError(f"coordinate: law {exp.law.name!r} has no design-time choice to commission; its agents "
                          "run without a coordinator")
    for j in range(scenario.n_agents):
        agent_view(exp, j)                        # what the agents would refuse, refused here first
    if not (timeout > 0 and timeout < 1e7):
        raise MasilcError(f"--timeout: expected seconds > 0, got {timeout}")
    listen = [parse_endpoint(e, "--listen") for e in (listen or ([] if config else [COORDINATOR_ENDPOINT]))]
    connect = [parse_endpoint(e, "--connect") for e in (connect or [])]
    fp = fingerprint(scenario_path, seed=seed, iterations=K)
    run_id = default_run_id(scenario, fp) if run_id is None else check_run_id(run_id)
    out = Path(out)
    _check_out(out)
    coordinator = Coordinator.open(session_config(listen, connect, config), run_id, scenario.n_agents,
                                   AutoChoice(exp.law, exp.problem, exp.safeguards))
    try:
        finished = coordinator.wait_done(timeout)
    finally:
        coordinator.close()
    facts = {"run_id": run_id, "fingerprint": fp, **coordinator.facts(), "choices": coordinator.handler.choices,
             "final": coordinator.handler.final(), "all_done": finished}
    _write_json(out / COORDINATOR, facts)
    if not finished:
        raise MasilcError(f"coordinate: not every agent finished within {timeout:g} s (the record so far is in "
                          f"{out / COORDINATOR})")
    return facts


def _check_out(out: Path) -> None:
    if out.exists() and not out.is_dir():
        raise MasilcError(f"--out: {out} exists and is not a folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise MasilcError(f"--out: cannot create {out} ({exc.strerror})") from None


def free_ports(count: int) -> list[int]:
    """``count`` distinct free TCP ports on 127.0.0.1 (held open together while chosen)."""
    socks = []
    try:
        for _ in range(count):
            s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            s.bind(("127.0.0.1", 0))
            socks.append(s)
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


def deploy(scenario_path, work: Path, *, iterations=None, seed=None, deadline=None, timeout: float = 600.0,
           restarts: int = 3, run_id=None, sync: bool = True, share: str = DEFAULT_SHARING):
    """Run every agent of the scenario as its own process on this machine; return
    ``(experiment, agent folders, restarts made)`` once all have finished.

    ``work`` holds one folder per agent (``agent_J``, with its checkpoint,
    its ``agent.json``/``agent.npz`` and its ``stderr.txt``) and ``agents.json``
    (the processes' ids).  An agent killed by a signal is started again (at
    most ``restarts`` times in all) and resumes from its checkpoint; an agent
    that fails stops the run with its own one-line error.
    """
    exp = _settings(scenario_path, iterations=iterations, seed=seed)
    given, (scenario, K, seed) = seed, (exp.scenario, exp.iterations, exp.seed)
    M = scenario.n_agents
    views = [agent_view(exp, j) for j in range(M)]     # refuse before starting anything
    if share not in SHARING:
        raise MasilcError(f"--share: expected one of {', '.join(SHARING)}, got {share!r}")
    fp = fingerprint(scenario_path, seed=seed, iterations=K)
    run_id = default_run_id(scenario, fp) if run_id is None else check_run_id(run_id)
    commissioned = exp.law.name in COMMISSIONED
    ports = free_ports(M + commissioned)
    endpoints = [f"tcp/127.0.0.1:{p}" for p in ports[:M]]
    work = Path(work)
    work.mkdir(parents=True, exist_ok=True)
    coordinator = None
    if commissioned:   # law auto's choice: the coordinator answers the agents' commissioning requests
        hub = f"tcp/127.0.0.1:{ports[M]}"
        coordinator = Coordinator.open(session_config([hub], [], None), run_id, M,
                                       AutoChoice(exp.law, exp.problem, exp.safeguards))
    commands = []
    for j, view in enumerate(views):
        cmd = [sys.executable, "-m", "masilc", "agent", str(scenario_path), "--agent", str(j + 1),
               "--out", str(work / f"agent_{j + 1}"), "--listen", endpoints[j], "--run-id", run_id,
               "--iterations", str(K), "--timeout", repr(float(timeout)), "--share", share]
        for i in agent_peers(view, j, share):
            cmd += ["--connect", endpoints[i]]
        if given is not None:   # --seed, as given: it also sets the [faults] seed, which is not the noise seed
            cmd += ["--seed", str(given)]
        if deadline is not None:
            cmd += ["--deadline", repr(float(deadline))]
        if not sync:
            cmd += ["--no-sync"]
        if coordinator is not None:
            cmd += ["--connect", hub]
        commands.append(cmd)
    procs: list[subprocess.Popen | None] = [None] * M
    logs = []
    made = 0

    def start(j):
        folder = work / f"agent_{j + 1}"
        folder.mkdir(exist_ok=True)
        err = open(folder / "stderr.txt", "ab")
        logs.append(err)
        procs[j] = subprocess.Popen(commands[j], stdout=subprocess.DEVNULL, stderr=err,
                                    env={**os.environ, "MASILC_BLAS_THREADS": os.environ.get("MASILC_BLAS_THREADS", "1")})

    def write_pids():
        text = json.dumps({"run_id": run_id, "endpoints": endpoints,
                           "pids": [None if p is None else p.pid for p in procs]})
        tmp = work / (PIDS + ".tmp")
        tmp.write_text(text)
        tmp.replace(work / PIDS)

    try:
        for j in range(M):
            start(j)
        write_pids()
        end = time.monotonic() + timeout * 2 + 60
        running = set(range(M))
        while running:
            if time.monotonic() > end:
                raise MasilcError(f"deploy: the agents did not finish within {timeout * 2 + 60:g} s")
            for j in sorted(running):
                code = procs[j].poll()
                if code is None:
                    continue
                if code == 0:
                    running.discard(j)
                elif code < 0 and made < restarts:      # killed by a signal: resume from its checkpoint
                    made += 1
                    start(j)
                    write_pids()
                else:
                    raise MasilcError(f"agent {j + 1}: " + _last_line(work / f"agent_{j + 1}" / "stderr.txt", code))
            time.sleep(0.02)
    finally:
        if coordinator is not None:
            coordinator.close()
            _write_json(work / COORDINATOR, {"run_id": run_id, **coordinator.facts(),
                                             "choices": coordinator.handler.choices,
                                             "final": coordinator.handler.final()})
        for p in procs:
            if p is not None and p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in procs:
            if p is not None:
                try:
                    p.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()
        for fh in logs:
            fh.close()
    return exp, [work / f"agent_{j + 1}" for j in range(M)], made


def _write_json(path: Path, data: dict) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=1, allow_nan=False))
    tmp.replace(path)


def gather(scenario_path, folders, *, iterations=None, seed=None):
    """The run and its agents' folders in agent order, from agents that ran elsewhere
    (``masilc agent`` on several machines, their ``--out`` folders copied here).

    Every folder must hold a finished agent of this scenario, seed and K, all
    of one run id, each agent once.
    """
    exp = _settings(scenario_path, iterations=iterations, seed=seed)
    M = exp.scenario.n_agents
    fp = fingerprint(scenario_path, seed=exp.seed, iterations=exp.iterations)
    found: dict[int, Path] = {}
    runs = set()
    for folder in map(Path, folders):
        try:
            facts = json.loads((folder / "agent.json").read_text())
            agent, run, theirs = int(facts["agent"]), facts["run_id"], facts["fingerprint"]
        except FileNotFoundError:
            raise MasilcError(f"--gather: {folder}: no agent.json (not a finished agent's folder)") from None
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise MasilcError(f"--gather: {folder}: unreadable agent.json ({exc})") from None
        if theirs != fp:
            raise MasilcError(f"--gather: {folder}: agent {agent + 1} ran another scenario, seed or K")
        if agent in found:
            raise MasilcError(f"--gather: agent {agent + 1} is in both {found[agent]} and {folder}")
        found[agent] = folder
        runs.add(run)
    missing = [j + 1 for j in range(M) if j not in found]
    if missing:
        raise MasilcError("--gather: no folder of agent(s) " + ", ".join(map(str, missing)))
    if len(runs) > 1:
        raise MasilcError(f"--gather: the folders hold different runs ({', '.join(sorted(runs))})")
    return exp, [found[j] for j in range(M)]


def _last_line(path: Path, code: int) -> str:
    try:
        lines = [l for l in path.read_text(errors="replace").splitlines() if l.strip()]
    except OSError:
        lines = []
    if lines:
        return lines[-1].removeprefix("masilc: error: ")
    return f"exited with status {code}"
