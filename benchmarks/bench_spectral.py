#!/usr/bin/env python
"""Analysis-at-scale benchmark of masilc (a script to run by hand, not a test).

Prints, each case in a fresh child process (peak RSS = its VmHWM):

1. the ring of M = 10^4 and 10^5 agents (agent j receives from j-1 with
   weight 0.5, agent 0 pinned with 0.5; one strongly connected component
   whose eigenvalues have nearly equal modulus): time and interval of
   ``Topology.spectral_radius`` and ``rho``, and of the causal rate
   max_t ρ(I − diag(d(t)) P) for N = 200 times, with d = 1 (exact
   identification) and d = 1 + 1e-3·noise (every time different), beside
   the root of the ring's characteristic equation;
2. the full run M = 10^3, N = 200, K = 40: the run without analysis, and
   analyze() alone on its identification (goal: the analysis costs no more
   than the run);
3. ``--large``: the full run M = 10^4, N = 200, K = 40 with analysis and
   without, time and peak RSS (goal: <= 4 GB).

The machine is shared: timings depend on its load (printed at the start
and the end).

Run:  .venv/bin/python benchmarks/bench_spectral.py [--large] [--cases a,b]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from bench_scale import GB, load, peak_rss, random_plant, ring_problem, say  # noqa: E402


def ring_root(M: int) -> float:
    """Perron root of I − P of the ring: 0.5 q^(M−1) = λ with q = 0.5/(λ − 0.5), by bisection."""
    lo, hi = 0.5 + 1e-15, 1.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        f = (M - 1) * np.log(0.5 / (mid - 0.5)) - np.log(2 * mid)
        lo, hi = (mid, hi) if f > 0 else (lo, mid)
    return 0.5 * (lo + hi)


def child_ring(M, N=200):
    from masilc.analysis import spectral

    topo = ring_problem(M, 2).topology
    out = {"root": ring_root(M)}
    for name, fn in (("spectral_radius", topo.spectral_radius_bounds), ("rho", topo.rho_bounds)):
        t0 = time.perf_counter()
        b = fn()
        out[name] = {"seconds": time.perf_counter() - t0, "interval": b.to_list(), "method": b.method}
    P = topo.P_sparse
    for name, d in (("rate_exact", np.ones((M, N))),
                    ("rate_noisy", 1 + 1e-3 * np.random.default_rng(0).standard_normal((M, N)))):
        t0 = time.perf_counter()
        b = spectral.causal_rate_bounds(d, P)
        out[name] = {"seconds": time.perf_counter() - t0, "interval": b.to_list(), "method": b.method}
    out["seconds"] = sum(v["seconds"] for v in out.values() if isinstance(v, dict))
    return out


def child_run_and_analysis(M, N, K, keep="last"):
    """run() with RunOptions(analysis=False), then analyze() alone on an identification of the same plant."""
    import masilc

    plant, _ = random_plant(M, N)
    problem = ring_problem(M, N)
    t0 = time.perf_counter()
    masilc.run(plant, problem, options=masilc.RunOptions(iterations=K, analysis=False, keep=keep))
    t_run = time.perf_counter() - t0
    res = masilc.identify(plant, u0=0.1)
    t0 = time.perf_counter()
    a = masilc.analyze(problem.topology, res.lifted, 1.0 / res.iocp, warn=False)
    t_an = time.perf_counter() - t0
    kept = "full" if isinstance(res.lifted, np.ndarray) else f"band of lag {res.lifted.lag}"
    return {"seconds": t_run + t_an, "run_seconds": t_run, "analysis_seconds": t_an, "lifted": kept,
            "bounds": {k: list(v) for k, v in a.bounds.items()}}


def child_full_run(M, N, K, analysis, keep="last"):
    import masilc

    plant, _ = random_plant(M, N)
    problem = ring_problem(M, N)
    t0 = time.perf_counter()
    h = masilc.run(plant, problem, options=masilc.RunOptions(iterations=K, analysis=analysis, keep=keep))
    out = {"seconds": time.perf_counter() - t0, "final_error_max": float(h.error_max[-1].max())}
    if h.analysis is not None:
        out["bounds"] = {k: list(v) for k, v in h.analysis.bounds.items()}
    return out


CASES = {
    "ring_1e4": ("ring M=1e4: rho, spectral radius, rate (N=200)", child_ring, dict(M=10_000)),
    "ring_1e5": ("ring M=1e5: rho, spectral radius, rate (N=200)", child_ring, dict(M=100_000)),
    "run_1e3_200": ("run M=1e3, N=200, K=40 vs its analysis", child_run_and_analysis, dict(M=1000, N=200, K=40)),
    "run_1e4_200": ("full run M=1e4, N=200, K=40 with analysis", child_full_run,
                    dict(M=10_000, N=200, K=40, analysis=True)),
    "run_1e4_200_noan": ("same, analysis=False", child_full_run, dict(M=10_000, N=200, K=40, analysis=False)),
}
DEFAULT = "ring_1e4,ring_1e5,run_1e3_200"
LARGE = "run_1e4_200,run_1e4_200_noan"


def run_child(name: str) -> dict:
    cmd = [sys.executable, str(Path(__file__).resolve()), "--child", name]
    p = subprocess.run(cmd, capture_output=True, text=True)
    if p.returncode != 0:
        return {"error": (p.stderr.strip().splitlines() or ["?"])[-1]}
    return json.loads(p.stdout.strip().splitlines()[-1])


def _fmt(v):
    if isinstance(v, float):
        return f"{v:.15g}"
    if isinstance(v, list):
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k}: {_fmt(x)}" for k, x in v.items()) + "}"
    return str(v)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--cases", default=None, help="comma-separated: " + ", ".join(CASES))
    p.add_argument("--large", action="store_true", help="also the M = 1e4, N = 200 full runs")
    p.add_argument("--child", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.child:
        _, fn, kw = CASES[args.child]
        out = fn(**kw)
        out["peak_rss"] = peak_rss()
        print(json.dumps(out))
        return 0
    import masilc

    names = args.cases or (DEFAULT + ("," + LARGE if args.large else ""))
    say(f"masilc analysis-at-scale benchmark; masilc {masilc.__version__}; {load()}")
    for name in names.split(","):
        desc = CASES[name][0]
        r = run_child(name)
        if "error" in r:
            say(f"  {desc}: FAILED: {r['error']}")
            continue
        say(f"  {desc}: {r.pop('seconds'):.2f} s, peak RSS {r.pop('peak_rss') / GB:.2f} GB")
        for k, v in r.items():
            say(f"      {k}: {_fmt(v)}")
        say(f"      ({load()})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
