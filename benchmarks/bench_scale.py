#!/usr/bin/env python
"""Scale benchmark of masilc (a script to run by hand, not a test).

Prints, in one run:

1. simulator throughput at M = 10^4, N = 10^3, n = 3 (random LTV agents):
   the compiled kernel against the numpy path and a per-agent Python loop
   (the loop runs ``--loop-agents`` agents and is extrapolated linearly),
   and batch scaling (B = 1, 4, 16 trials per call) on both paths;
2. time and peak RSS of each size of issue 8's table, every case in a fresh
   child process so that its peak RSS (``ru_maxrss``) is its own:
   full runs (identification + K = 40, sparse ring graph), identification
   alone, analysis alone;
3. ``masilc sweep`` wall time on 1 and 2 workers for a 16-point study of
   Example 2 (2 noise levels x 2 Q x 4 seeds).

``--study450`` also runs the 50-seed x 3-noise x 3-Q study of Example 2
(450 runs) on 2 workers and prints its wall time.  ``--only`` picks cases.

The machine is shared: timings depend on its load (printed at the start
and the end); run it on an idle machine for figures to quote.

Run:  .venv/bin/python benchmarks/bench_scale.py [--only sim,runs,sweep] [--study450]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from bench_core import loop_trial, random_ltv  # noqa: E402

GB = 2**30


def say(msg: str = "") -> None:
    print(msg, flush=True)


def peak_rss() -> int:
    """Peak RSS of this process in bytes.

    Linux: VmHWM of /proc/self/status, the peak of this address space (ru_maxrss
    survives exec, so a child started from a large parent would report the
    parent's peak); elsewhere ru_maxrss.
    """
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return rss if sys.platform == "darwin" else rss * 1024


def load() -> str:
    try:
        return "load average " + " ".join(f"{x:.2f}" for x in os.getloadavg()) + f" on {os.cpu_count()} cores"
    except OSError:  # pragma: no cover
        return "load average unknown"


# ------------------------------------------------------------------ building blocks
def ring_problem(M: int, N: int):
    """Agent j receives from j-1 with weight 0.5; agent 0 is pinned with s = 0.5 (as bench_core case 4)."""
    import scipy.sparse as sp

    import masilc

    j = np.arange(M)
    adj = sp.csr_array((np.full(M, 0.5), (j, (j - 1) % M)), shape=(M, M))
    pin = np.zeros(M)
    pin[0] = 0.5
    topo = masilc.Topology.from_adjacency(adj, pin)
    t = np.arange(1, N + 1)
    return masilc.ILCProblem(reference=np.sin(2 * np.pi * t / N), topology=topo, u0=0.1)


def random_plant(M: int, N: int, seed: int = 0, a0: float = 0.2, backend: str = "auto", **kw):
    """Random LTV agents and their simulator; the kernel is compiled (or loaded from numba's cache) here."""
    import masilc

    A, b, c = random_ltv(np.random.default_rng(seed), M, N, a0=a0)
    agents = [masilc.LTVAgent(A[j], b[j], c[j]) for j in range(M)]
    plant = masilc.MultiAgentSystem(agents, horizon=N, backend=backend, **kw)
    plant.noise_free_outputs(np.zeros((1, M, N)))   # warm-up outside the timings
    return plant, (A, b, c)


# ------------------------------------------------------------------ child cases
def child_run(M, N, K, keep, analysis=True, Q=1):
    import masilc

    plant, _ = random_plant(M, N)
    problem = ring_problem(M, N)
    marks = {}
    t0 = time.perf_counter()

    def cb(k, emax):
        if k == 0:
            marks["identification+analysis"] = time.perf_counter() - t0

    h = masilc.run(plant, problem, callback=cb, identification=masilc.IdentificationSpec(repeats=Q),
                   options=masilc.RunOptions(iterations=K, keep=keep, analysis=analysis))
    total = time.perf_counter() - t0
    lifted = h.identification.lifted
    kept = "none" if lifted is None else ("full" if isinstance(lifted, np.ndarray) else f"band of lag {lifted.lag}")
    out = {"seconds": total, "to_iteration_0": marks.get("identification+analysis"), "lifted": kept,
           "final_error_max": float(h.error_max[-1].max()), "trials": h.identification.trials + h.learning_trials}
    if h.analysis is not None:
        out.update(rate=h.analysis.asymptotic_rate, norm=h.analysis.monotonic_norm)
    return out


def child_identify(M, N, Q):
    import masilc

    plant, _ = random_plant(M, N, noise=masilc.GaussianNoise(0.01), rng=1)
    t0 = time.perf_counter()
    res = masilc.identify(plant, u0=0.1, delta=10.0, repeats=Q)
    err = float(np.abs(res.iocp - plant.iocp()).max())
    lifted = res.lifted
    kept = "none" if lifted is None else ("full" if isinstance(lifted, np.ndarray) else f"band of lag {lifted.lag}")
    return {"seconds": time.perf_counter() - t0, "trials": res.trials, "max_iocp_error": err, "lifted": kept,
            "experiments_kept": res.experiments is not None}


def child_analysis(M, N):
    """Noise-free identification, then analyze() alone (the issue's M = 200, N = 20 case)."""
    import masilc

    plant, _ = random_plant(M, N)
    problem = ring_problem(M, N)
    res = masilc.identify(plant, u0=0.1)
    t0 = time.perf_counter()
    a = masilc.analyze(problem.topology, res.lifted, 1.0 / res.iocp, warn=False)
    return {"seconds": time.perf_counter() - t0, "rate": a.asymptotic_rate, "norm": a.monotonic_norm}


def child_run_vs_analysis(M, N, K):
    """The same run without analysis and the analysis of its identification alone."""
    import masilc

    plant, _ = random_plant(M, N)
    problem = ring_problem(M, N)
    t0 = time.perf_counter()
    masilc.run(plant, problem, options=masilc.RunOptions(iterations=K, analysis=False))
    t_run = time.perf_counter() - t0
    res = masilc.identify(plant, u0=0.1, lifted="full")
    t0 = time.perf_counter()
    a = masilc.analyze(problem.topology, res.lifted, 1.0 / res.iocp, warn=False)
    t_an = time.perf_counter() - t0
    return {"seconds": t_run, "run_seconds": t_run, "analysis_seconds": t_an, "rate": a.asymptotic_rate,
            "norm": a.monotonic_norm}


CASES = {
    # name: (description, goal, function, kwargs, RSS goal in bytes or None)
    "run_1e3_1e3": ("full run M=1e3, N=1e3, K=40 (keep all)", "runs, peak RSS <= 4 GB",
                    child_run, dict(M=1000, N=1000, K=40, keep="all"), 4 * GB),
    "run_1e4_200": ("full run M=1e4, N=200, K=40 (keep last)", "runs, peak RSS <= 4 GB",
                    child_run, dict(M=10_000, N=200, K=40, keep="last"), 4 * GB),
    "run_1e4_200_noan": ("same, analysis=False", "runs, peak RSS <= 4 GB",
                         child_run, dict(M=10_000, N=200, K=40, keep="last", analysis=False), 4 * GB),
    "run_1e4_1e3": ("full run M=1e4, N=1e3, K=40 (keep last)", "runs, peak RSS <= 8 GB, time reported",
                    child_run, dict(M=10_000, N=1000, K=40, keep="last"), 8 * GB),
    "run_1e4_1e3_noan": ("same, analysis=False", "runs, peak RSS <= 8 GB, time reported",
                         child_run, dict(M=10_000, N=1000, K=40, keep="last", analysis=False), 8 * GB),
    "ident_1e3_80_Q100": ("identification M=1e3, N=80, Q=100, noise 0.01", "runs in bounded memory",
                          child_identify, dict(M=1000, N=80, Q=100), None),
    "run_100_1e3": ("full run M=100, N=1e3, K=40 (keep all)", "peak RSS <= 1 GB",
                    child_run, dict(M=100, N=1000, K=40, keep="all"), 1 * GB),
    "analysis_200_20": ("analysis M=200, N=20 (analyze() alone)", "seconds",
                        child_analysis, dict(M=200, N=20), None),
    "run_1e3_200": ("run M=1e3, N=200, K=40: analysis vs the run", "analysis <= the run",
                    child_run_vs_analysis, dict(M=1000, N=200, K=40), None),
}


def run_child(name: str) -> dict:
    cmd = [sys.executable, str(Path(__file__).resolve()), "--child", name]
    t0 = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if p.returncode != 0:
        return {"error": (p.stderr.strip().splitlines() or ["?"])[-1], "wall": wall}
    out = json.loads(p.stdout.strip().splitlines()[-1])
    out["wall"] = wall
    return out


# ------------------------------------------------------------------ part 1: throughput
#: Calls of each simulator case timed apart before the median (see :func:`throughput`).
WARM = 3


def throughput(args) -> None:
    import masilc
    from masilc.system import _kernel

    M, N = 10_000, 1000
    say(f"[1] simulator, M = {M}, N = {N}, n = 3, random LTV agents (building the agents is not timed) ...")
    fast, (A, b, c) = random_plant(M, N, a0=0.9, backend="numba" if _kernel.available() else "numpy")
    slow = masilc.MultiAgentSystem(fast.agents, horizon=N, backend="numpy")
    rng = np.random.default_rng(1)
    rows = []
    for B in (1, 4, 16):
        U = rng.standard_normal((B, M, N))
        for plant in ((fast, slow) if B == 1 or not args.quick else (fast,)):
            plant.noise_free_outputs(U[:1])  # warm-up: compile, time-major copy
            times = []
            # The first WARM calls of a new output size are timed apart: they pay the first
            # touches of fresh pages (page faults, huge-page compaction), which the trials of a
            # run pay once; the median is taken over the calls after them.
            for _ in range(WARM + args.repeat):
                t0 = time.perf_counter()
                Y = np.ascontiguousarray(plant.noise_free_outputs(U))   # a (B, M, N) array, as used
                times.append(time.perf_counter() - t0)
            med = statistics.median(times[WARM:])
            rows.append((plant.backend, B, med, B * M * N / med, max(times[:WARM])))
            del Y
        del U
    sub = list(range(args.loop_agents))
    U1 = np.random.default_rng(1).standard_normal((1, M, N))
    t0 = time.perf_counter()
    Yl = np.stack([loop_trial(A[j], b[j], c[j], np.zeros(3), U1[0, j]) for j in sub])
    t_loop = (time.perf_counter() - t0) * M / len(sub)
    diff = float(np.abs(Yl - fast.noise_free_outputs(U1)[0, sub]).max())
    loop_rate = M * N / t_loop
    say(f"    per-agent Python loop: {loop_rate / 1e6:.3f} M agent-steps/s ({len(sub)} agents, extrapolated to M;"
        f" max |y_loop - y_kernel| = {diff:.1e})")
    say(f"    {'backend':<8} {'B':>3} {'median s':>10} {'M agent-steps/s':>16} {'x loop':>8} "
        f"{'first calls, slowest s':>23}")
    for backend, B, med, rate, cold in rows:
        say(f"    {backend:<8} {B:>3} {med:>10.3f} {rate / 1e6:>16.1f} {rate / loop_rate:>8.0f} {cold:>23.3f}")
    one = {bk: r for bk, B, _, r, _ in rows if B == 1}
    if "numba" in one and "numpy" in one:
        say(f"    kernel / numpy path at B = 1: {one['numba'] / one['numpy']:.1f}x")
    say("    goal: >= 100 M agent-steps/s and >= 200x the loop at B = 1; B > 1 never slower per agent-step")


# ------------------------------------------------------------------ part 3: sweep
STUDY16 = '''base = "example2"
[grid]
"noise.std" = [0.005, 0.02]
"identification.repeats" = [1, 10]
seed = { range = [1, 4] }
'''
STUDY450 = '''base = "example2"
[grid]
"noise.std" = [0.005, 0.01, 0.02]
"identification.repeats" = [1, 10, 100]
seed = { range = [1, 50] }
'''


def sweep_time(text: str, workers: int) -> tuple[float, int]:
    with tempfile.TemporaryDirectory() as d:
        study = Path(d) / "study.toml"
        study.write_text(text)
        cmd = [sys.executable, "-m", "masilc", "sweep", str(study), "--out", str(Path(d) / "out"),
               "--workers", str(workers)]
        t0 = time.perf_counter()
        p = subprocess.run(cmd, capture_output=True, text=True)
        wall = time.perf_counter() - t0
        if p.returncode != 0:
            raise SystemExit(f"sweep failed: {p.stderr.strip()}")
        from masilc.study.sweep import read_table

        rows = read_table(Path(d) / "out" / "results.parquet")
        return wall, sum(r["status"] != "ok" for r in rows)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--only", default="sim,runs,sweep", help="parts: sim, runs, sweep (comma-separated)")
    p.add_argument("--cases", default=",".join(CASES), help="cases of part 2")
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--loop-agents", type=int, default=100)
    p.add_argument("--quick", action="store_true", help="B > 1 on the kernel only")
    p.add_argument("--study450", action="store_true", help="also the 450-run study on 2 workers")
    p.add_argument("--child", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.child:
        desc, goal, fn, kw, _ = CASES[args.child]
        out = fn(**kw)
        out["peak_rss"] = peak_rss()
        print(json.dumps(out))
        return 0
    import masilc
    from masilc.system import _kernel

    parts = set(args.only.split(","))
    say("=" * 96)
    say(f"masilc scale benchmark; masilc {masilc.__version__}, numpy {np.__version__}, "
        f"numba {'yes' if _kernel.available() else 'no'}; {load()}")
    say("=" * 96)
    if "sim" in parts:
        throughput(args)
    if "runs" in parts:
        say("")
        say("[2] sizes of the issue's table (each in a fresh process; peak RSS = its VmHWM)")
        head = f"    {'case':<46} {'seconds':>9} {'peak RSS':>10}  goal / details"
        say(head)
        for name in args.cases.split(","):
            desc, goal, fn, kw, rss_goal = CASES[name]
            r = run_child(name)
            if "error" in r:
                say(f"    {desc:<46} {'-':>9} {'-':>10}  FAILED: {r['error']}")
                continue
            rss = r["peak_rss"] / GB
            verdict = "" if rss_goal is None else (" [met]" if r["peak_rss"] <= rss_goal else " [NOT met]")
            details = {k: (f"{v:.4g}" if isinstance(v, float) else v) for k, v in r.items()
                       if k not in ("seconds", "peak_rss", "wall")}
            say(f"    {desc:<46} {r['seconds']:>9.2f} {rss:>8.2f} GB  {goal}{verdict}; {details}")
    if "sweep" in parts:
        say("")
        say("[3] masilc sweep, 16-point study of Example 2 (2 noise x 2 Q x 4 seeds), embedded LocalCluster")
        for w in (1, 2):
            wall, failed = sweep_time(STUDY16, w)
            say(f"    {w} worker(s): {wall:.1f} s wall (cluster start included), {failed} failed points")
    if args.study450:
        say("")
        say("[4] the 450-run study of Example 2 (50 seeds x 3 noise levels x 3 Q) on 2 workers")
        wall, failed = sweep_time(STUDY450, 2)
        say(f"    {wall:.1f} s wall, {failed} failed points")
    say("")
    say(f"end: {load()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
