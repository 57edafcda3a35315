"""Targets of the distributed runtime (masilc agent / masilc deploy over Zenoh), run by hand.

    python benchmarks/bench_deploy.py laws            # Example 1 as 4 processes, every distributed law
    python benchmarks/bench_deploy.py ring [--agents 50 --horizon 200 --iterations 20]
    python benchmarks/bench_deploy.py kill [--runs 20]  # Example 2, one agent killed -9 and restarted per run
    python benchmarks/bench_deploy.py loss            # 20 % of messages dropped at reception = [faults],
                                                      # supervised and unwatched

Every deployed run is ``python -m masilc deploy`` in a child process; the
centralised runs are :meth:`masilc.experiment.Experiment.run` on the same
file (watched by the supervisor as ``masilc run`` is, which the deployed
agents do on their own rows with shared numbers, and unwatched).  The ring
runs unsupervised unless ``--supervised`` (each max-consensus then takes D
rounds, D = M/2 on a ring taken both ways).  The load average is printed before and
after each case: the machine's cores are shared, and every figure of time
depends on it.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from masilc.experiment import experiment
from masilc.running.history import History
from masilc.scenario import builtin_scenario_path, load_scenario

LAWS = {"paper": "", "p-type": "gain = 0.5", "pd-type": "gain = 0.5", "gradient": "",
        "norm-optimal": "weight = 0.01", "constrained": "limit = 20.0", "momentum": "momentum = 0.3",
        "averaged": "start = 3\nfinal = 8", "polynomial": ""}
SIGNALS = ("inputs", "outputs", "consensus", "true_outputs")


def load() -> str:
    return "load average %.2f %.2f %.2f" % os.getloadavg()


def deploy(path, out: Path, *extra, timeout=900) -> tuple[History, dict, float]:
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "masilc", "deploy", str(path), "--out", str(out), *extra],
                          capture_output=True, text=True, timeout=timeout)
    wall = time.perf_counter() - t0
    if proc.returncode:
        raise SystemExit(f"deploy {path} failed: {proc.stderr.strip()}")
    return History.load(out / "history.npz"), json.loads((out / "summary.json").read_text()), wall


def same(a: History, b: History) -> bool:
    return all(getattr(a, n) is not None and getattr(b, n) is not None and getattr(a, n).shape == getattr(b, n).shape
               and np.array_equal(getattr(a, n), getattr(b, n)) for n in SIGNALS)


def gap(a: History, b: History) -> float:
    if a.inputs.shape != b.inputs.shape:
        return float("inf")
    return float(max(np.max(np.abs(getattr(a, n) - getattr(b, n))) for n in SIGNALS))


def case_laws(work: Path, iterations: int) -> None:
    print(f"Example 1 as 4 processes, K = {iterations}, every distributed law ({load()})")
    print(f"{'law':14s} {'= run (watched)':>16s} {'= run (unwatched)':>18s} {'decisions':>10s} {'deploy s':>9s}")
    base = builtin_scenario_path("example1").read_text()
    for kind, params in LAWS.items():
        path = work / f"ex1_{kind}.toml"
        path.write_text(base + f'\n[law]\nkind = "{kind}"\n{params}\n')
        s = load_scenario(path)
        watched = experiment(s, iterations=iterations).run()
        unwatched = experiment(s, iterations=iterations, supervision=False).run()
        dep, summary, wall = deploy(path, work / f"dep_{kind}", "--iterations", str(iterations))
        decisions = len((watched.metadata.get("supervision") or {}).get("decisions", []))
        print(f"{kind:14s} {str(same(watched, dep)):>16s} {str(same(unwatched, dep)):>18s} "
              f"{decisions:10d} {wall:9.1f}")
    print(load())


def ring_scenario(M: int, N: int, K: int, supervised: bool = False) -> str:
    rows = []
    for j in range(M):
        row = [0.0] * M
        row[j], row[(j - 1) % M] = 1.0, -1.0
        rows.append("[" + ", ".join(f"{v:g}" for v in row) + "]")
    return (f'name = "ring{M}"\nhorizon = {N}\niterations = {K}\n[reference]\nexpr = "sin(pi*t/50)"\n'
            f"[topology]\nlaplacian = [{', '.join(rows)}]\npinning = [1.0{', 0' * (M - 1)}]\n"
            "[law]\nkind = \"paper\"\ngain = 0.5\n"
            "[[agents]]\nA = [[0.5]]\nb = [1.0]\nc = [1.0]\nu0 = 0.0\n"
            f"count = {M}\n" + ("" if supervised else "[supervision]\nenabled = false\n"))


def case_ring(work: Path, M: int, N: int, K: int, sync: bool, supervised: bool = False, share=None) -> None:
    path = work / f"ring{M}.toml"
    path.write_text(ring_scenario(M, N, K, supervised))
    print(f"directed ring of {M} agents, N = {N}, K = {K}, {M} processes on {os.cpu_count()} cores, checkpoint "
          f"files {'synced' if sync else 'not synced'}, supervision {'on' if supervised else 'off'}"
          f"{'' if not supervised else ', max-consensus ' + (share or 'by default')} ({load()})")
    dep, summary, wall = deploy(path, work / f"dep_ring{M}", *([] if sync else ["--no-sync"]),
                                *([] if share is None else ["--share", share]))
    s = load_scenario(path)
    ref = experiment(s).run()
    d = summary["metadata"]["deploy"]
    agents = d["agents"]
    per_iter = np.array([a["iteration_seconds_mean"] for a in agents])
    overhead = np.array([a["overhead_seconds_mean"] for a in agents])
    saving = np.array([a["checkpoint_seconds_mean"] for a in agents])
    shared_s = np.array([a.get("shared_seconds_mean") or 0.0 for a in agents])
    compute = np.array([a["compute_seconds_total"] for a in agents]) / (K + 1) - shared_s
    facts = [json.loads((work / f"dep_ring{M}" / "agents" / f"agent_{j + 1}" / "agent.json").read_text())
             for j in range(M)]
    trial = np.array([np.mean(f["trial_seconds"]) for f in facts])
    waits = np.array([np.mean(f["wait_seconds"]) for f in facts])
    edges = int(np.count_nonzero(s.topology.laplacian - np.diag(np.diag(s.topology.laplacian))))
    sent = d["messages_sent"] / (K + 1)
    received = d["messages_received"] / (K + 1)
    print(f"  equal to the centralised run: {same(ref, dep)}; deploy wall time {wall:.1f} s")
    print(f"  per agent and iteration (mean over agents; min..max):")
    print(f"    whole iteration       {per_iter.mean() * 1e3:8.2f} ms  ({per_iter.min() * 1e3:.2f}..{per_iter.max() * 1e3:.2f})")
    print(f"    plant trial           {trial.mean() * 1e3:8.2f} ms")
    print(f"    law step and xi       {compute.mean() * 1e3:8.2f} ms")
    print(f"    beyond the compute    {overhead.mean() * 1e3:8.2f} ms  ({overhead.min() * 1e3:.2f}..{overhead.max() * 1e3:.2f})"
          f"  goal <= 20 ms")
    print(f"      of it: waiting      {waits.mean() * 1e3:8.2f} ms, checkpoint files {saving.mean() * 1e3:.2f} ms, "
          f"shared numbers {shared_s.mean() * 1e3:.2f} ms")
    cpu = np.array([a["iteration_cpu_seconds_mean"] for a in agents])
    print(f"    CPU of the process    {cpu.mean() * 1e3:8.2f} ms  (all its threads, plant trial and law step "
          f"included: its own work per iteration, whatever the load; x {M} processes / {os.cpu_count()} cores = "
          f"{cpu.mean() * M / os.cpu_count() * 1e3:.1f} ms of the machine per iteration)")
    print(f"  messages per iteration: sent {sent:.1f}, delivered {received:.1f}, edges {edges}; "
          f"queries {sum(a['messages']['asked'] for a in agents)} in all, ignored {d['ignored']}")
    shared = d.get("shared_messages_sent", 0) / (K + 1)
    if shared:
        calls = agents[0]["shared"]
        got = d.get("shared_messages_received", 0) / (K + 1)
        print(f"  supervision ({calls.get('sharing', 'flood')}): {shared:.1f} shared messages published per iteration, "
              f"{got:.1f} delivered ({calls['max_consensus_calls']} max-consensus calls of {calls['rounds']} "
              f"round(s), {calls['exchanges']} exchanges per agent in the run)")
    print(load())


def kill_scenario(work: Path, repeats: int, K: int) -> Path:
    text = builtin_scenario_path("example2").read_text().replace("repeats = 100", f"repeats = {repeats}")
    text = text.replace("iterations = 40", f"iterations = {K}")
    path = work / "ex2_kill.toml"
    path.write_text(text)
    return path


def case_kill(work: Path, runs: int, repeats: int, K: int, seed: int) -> None:
    path = kill_scenario(work, repeats, K)
    s = load_scenario(path)
    print(f"Example 2 with Q = {repeats} ({repeats * (s.horizon + 1)} identification trials instead of 8,100), "
          f"K = {K}: {runs} runs, one agent killed -9 at a random moment ({load()})")
    clean, _, wall = deploy(path, work / "clean")
    central = experiment(s).run()
    print(f"  uninterrupted deployed run: {wall:.1f} s, equal to the centralised one: {same(central, clean)}")
    rng = random.Random(seed)
    ok = 0
    records = repeats * (s.horizon + 1) + 2 * (K + 1)     # an agent's checkpoint files over its run
    for r in range(runs):
        out = work / f"kill{r}"
        j = rng.randrange(s.n_agents)
        at = rng.randrange(1, records)                    # a random moment of agent j's run: its record `at`
        proc = subprocess.Popen([sys.executable, "-m", "masilc", "deploy", str(path), "--out", str(out)],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        agents = out.parent / f".{out.name}.masilc-partial" / "agents"
        ckpt = agents / f"agent_{j + 1}" / "checkpoint"
        killed = None
        while proc.poll() is None:
            if killed is None and ckpt.is_dir() and len(list(ckpt.glob("trial_*.masilc"))) >= at:
                try:
                    pid = json.loads((agents / "agents.json").read_text())["pids"][j]
                    os.kill(pid, signal.SIGKILL)
                    killed = len(list(ckpt.glob("trial_*.masilc")))
                except (OSError, ValueError, KeyError):
                    pass
            time.sleep(0.005)
        err = proc.stderr.read()
        if proc.returncode:
            print(f"  run {r + 1}: deploy failed: {err.strip()}")
            continue
        dep = History.load(out / "history.npz")
        summary = json.loads((out / "summary.json").read_text())
        d = summary["metadata"]["deploy"]
        a = d["agents"][j]
        good = same(clean, dep) and a["plant_trials"] == summary["identification_trials"] + summary["learning_trials"]
        ok += good
        when = "not killed (finished first)" if killed is None else f"killed after record {killed} of {records}"
        print(f"  run {r + 1:2d}: agent {j + 1} {when}; restarts {d['restarts']}, resumed from record "
              f"{a['resumed_from_record']}, its plant trials {a['plant_trials']}; same numbers: {good}")
    print(f"  {ok} of {runs} runs end with the numbers of the uninterrupted run ({load()})")


def case_loss(work: Path, iterations: int) -> None:
    print(f"Example 1, 20 % packet loss (seed 5) injected at reception, K = {iterations} ({load()})")
    base = builtin_scenario_path("example1_packet_loss").read_text()
    for policy in ("hold", "drop"):
        for watched in (True, False):
            path = work / f"loss_{policy}_{watched}.toml"
            text = base.replace('policy = "hold"', f'policy = "{policy}"')
            path.write_text(text if watched else text + "\n[supervision]\nenabled = false\n")
            s = load_scenario(path)
            central = experiment(s, iterations=iterations).run()
            dep, summary, wall = deploy(path, work / f"loss_{policy}_{watched}", "--iterations", str(iterations))
            lost = sum(len(r["lost"]) for r in central.metadata["network_faults"])
            d = summary["metadata"]["deploy"]
            what = "unwatched"
            if watched:
                decisions = len(central.metadata["supervision"]["decisions"])
                fetched = sum(a["messages"].get("fetched", 0) for a in d["agents"])
                what = (f"supervised, {decisions} decisions ({d['decision_mismatch']} agents differ), "
                        f"{fetched} lost outputs fetched again")
            print(f"  {policy}, {what}: {lost} links lost over the run; deployed = [faults] packet_loss: "
                  f"{same(central, dep)} (largest difference {gap(central, dep):.3g}); "
                  f"dropped at reception {d['ignored']['pattern']}; {wall:.1f} s")
    print(load())


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("cases", nargs="*", default=["laws", "ring", "kill", "loss"])
    p.add_argument("--agents", type=int, default=50)
    p.add_argument("--horizon", type=int, default=200)
    p.add_argument("--iterations", type=int, default=20)
    p.add_argument("--runs", type=int, default=20)
    p.add_argument("--repeats", type=int, default=5, help="Q of Example 2 in the kill case")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--out", help="keep the result folders here")
    p.add_argument("--no-sync", action="store_true", help="ring: checkpoint files not forced to the disk")
    p.add_argument("--supervised", action="store_true", help="ring: with the supervisor (shared numbers per trial)")
    p.add_argument("--share", choices=("broadcast", "flood"), help="ring: how the supervisor's max-consensus "
                   "travels (masilc deploy --share; default: deploy's)")
    args = p.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(args.out) if args.out else Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        for case in args.cases:
            if case == "laws":
                case_laws(work, min(args.iterations, 10))
            elif case == "ring":
                case_ring(work, args.agents, args.horizon, args.iterations, not args.no_sync, args.supervised,
                          args.share)
            elif case == "kill":
                case_kill(work, args.runs, args.repeats, 40, args.seed)
            elif case == "loss":
                case_loss(work, 30)
            else:
                raise SystemExit(f"unknown case {case!r}")


if __name__ == "__main__":
    main()
