#!/usr/bin/env python
"""BLAS thread cap benchmark of masilc (a script to run by hand, not a test).

Times BLAS-heavy phases with the cap of :mod:`masilc._threads` off
(``MASILC_BLAS_THREADS=0``: the pools at their default, one thread per core)
and on (one thread), optionally while a busy loop occupies one core (what
another job, a Dask worker or the numba kernel does to a shared machine):

1. norm-optimal ILC's construction, M = 200 agents, N = 200 (a product,
   Cholesky factorisation and solve per agent);
2. gradient ILC's construction, the same size (one SVD per agent);
3. the convergence analysis of norm-optimal ILC, M = 6, N = 200 (a dense
   1200 x 1200 eigenvalue problem, Gelfand squarings and one SVD);
4. the per-iteration error norms of the history, M·N = 10^6, 40 iterations;
5. the cost of entering the cap: the outermost block (threadpoolctl's pools
   set and restored), an inner block, and a first block after an import
   (the loaded libraries scanned again);
6. a run's learning phase with norm-optimal ILC, M = 100, N = 200, K = 10
   (law construction, analysis and 10 trials; the identification is done
   before the timing).

Each case runs in one child process per setting, medians of ``--repeat``.
The machine is shared: the load average is printed at the start and the end.

Run:  .venv/bin/python benchmarks/bench_threads.py [--busy] [--repeat 3] [--cases 1,2,3,4,5,6]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

import numpy as np


def load() -> str:
    try:
        return "load average " + " ".join(f"{x:.2f}" for x in os.getloadavg()) + f" on {os.cpu_count()} cores"
    except OSError:  # pragma: no cover
        return "load average unknown"


def identified_model(M: int, N: int, seed: int = 0) -> np.ndarray:
    """A lower-triangular Ĝ_j per agent: unit-order Markov parameters decaying along the lag."""
    rng = np.random.default_rng(seed)
    lags = np.arange(N)[:, None] - np.arange(N)[None, :]
    decay = np.where(lags >= 0, 0.7 ** np.clip(lags, 0, None), 0.0)
    return decay[None] * (1.0 + 0.2 * rng.standard_normal((M, N, N)))


def median_time(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def child(case: int, repeat: int) -> dict:
    from masilc.laws import GradientLaw, NormOptimalLaw

    if case == 1:
        G = identified_model(200, 200)
        law = NormOptimalLaw(weight=0.01)
        law.build(None, G)   # scipy.linalg imported and warm
        return {"seconds": median_time(lambda: law.build(None, G), repeat)}
    if case == 2:
        G = identified_model(200, 200)
        return {"seconds": median_time(lambda: GradientLaw().build(None, G), repeat)}
    if case == 3:
        from masilc import Topology, analyze

        M, N = 6, 200
        L = 0.5 * (np.eye(M) - np.eye(M, k=-1))
        L[0, 0] = 0.0
        topo = Topology(L, np.eye(M)[0] * 0.5)
        G = identified_model(M, N)
        K = NormOptimalLaw(weight=0.01).build(None, G)
        return {"seconds": median_time(lambda: analyze(topo, G, K, warn=False), repeat)}
    if case == 4:
        from masilc.running.store import _norm

        e = np.random.default_rng(0).standard_normal((1000, 1000))
        return {"seconds": median_time(lambda: [_norm(e) for _ in range(40)], repeat)}
    if case == 5:
        from masilc._threads import blas_threads

        n = 2000

        def outer():
            for _ in range(n):
                with blas_threads():
                    pass

        def inner():
            with blas_threads():
                for _ in range(n):
                    with blas_threads():
                        pass

        def after_import():
            sys.modules[f"_bench_threads_marker_{time.perf_counter_ns()}"] = None   # as an import would
            with blas_threads():
                pass

        outer()
        return {"outer_us": median_time(outer, repeat) / n * 1e6, "inner_us": median_time(inner, repeat) / n * 1e6,
                "after_import_us": median_time(lambda: [after_import() for _ in range(50)], repeat) / 50 * 1e6}
    if case == 6:
        import masilc

        M, N = 100, 200
        rng = np.random.default_rng(1)
        agents = [masilc.LTVAgent(np.array([[0.9, 0.1], [0.0, 0.8 + 0.1 * rng.random()]]), np.array([0.0, 1.0]),
                                  np.array([1.0 + rng.random(), 0.5])) for _ in range(M)]
        plant = masilc.MultiAgentSystem(agents, horizon=N, backend="numpy")
        L = 0.5 * (np.eye(M) - np.roll(np.eye(M), 1, axis=1))
        problem = masilc.ILCProblem(np.sin(np.arange(1, N + 1) * np.pi / 50), masilc.Topology(L, np.eye(M)[0] * 0.5),
                                    np.zeros((M, N)))
        ident = masilc.identify(plant, problem.u0)
        return {"seconds": median_time(lambda: masilc.run(plant, problem, law=NormOptimalLaw(weight=0.01),
                                                          identification=ident,
                                                          options=masilc.RunOptions(iterations=10)), repeat)}
    raise SystemExit(f"unknown case {case}")


NAMES = {1: "norm-optimal build, M = 200, N = 200", 2: "gradient build (SVDs), M = 200, N = 200",
         3: "analyze norm-optimal, M = 6, N = 200 (dense 1200 x 1200)", 4: "history norms, M·N = 1e6, 40 iterations",
         5: "entering the cap", 6: "learning phase of a run, norm-optimal, M = 100, N = 200, K = 10"}


def run_child(case: int, cap: str, repeat: int) -> dict:
    env = dict(os.environ, MASILC_BLAS_THREADS=cap)
    out = subprocess.run([sys.executable, __file__, "--child", str(case), "--repeat", str(repeat)], env=env,
                         capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--busy", action="store_true", help="keep one core busy with a Python loop meanwhile")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--cases", default="1,2,3,4,5,6")
    ap.add_argument("--child", type=int, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child is not None:
        print(json.dumps(child(args.child, args.repeat)))
        return
    busy = subprocess.Popen([sys.executable, "-c", "while True: pass"]) if args.busy else None
    try:
        time.sleep(1.0 if busy else 0.0)
        print(f"bench_threads  ({load()}; busy loop on one core: {'yes' if busy else 'no'})", flush=True)
        for case in (int(c) for c in args.cases.split(",")):
            if case == 5:
                r = run_child(case, "1", args.repeat)
                print(f"{case}. {NAMES[case]}: outermost block {r['outer_us']:.1f} us, inner block "
                      f"{r['inner_us']:.2f} us, first block after an import {r['after_import_us']:.0f} us",
                      flush=True)
                continue
            off = run_child(case, "0", args.repeat)["seconds"]
            on = run_child(case, "1", args.repeat)["seconds"]
            print(f"{case}. {NAMES[case]}: uncapped {off:.3f} s, capped at 1 thread {on:.3f} s "
                  f"({off / on:.1f}x)", flush=True)
        print(f"end  ({load()})")
    finally:
        if busy is not None:
            busy.kill()
            busy.wait()


if __name__ == "__main__":
    main()
