#!/usr/bin/env python
"""Speed of the consensus-error step, eq. 3.12 (a script to run by hand, not a test).

ξ of every agent (:func:`masilc.system.consensus.topology_consensus`) on
both paths, which give the same bits (checked here too):

* dense: every agent hears every other one (M = 200, N = 200 by default:
  39 800 links);
* ring: agent j hears j − 1 (M = 10⁴, N = 10³ by default), agent 0 pinned.

Timed as the minimum and median of ``--repeat`` calls after one warm-up
call (the compiled path's first call, numba's on-disk cache or a
compilation, is timed apart).  The load average is printed at the start and
the end: the machine may be shared.

Run:  .venv/bin/python benchmarks/bench_consensus.py [--dense 200x200] [--ring 10000x1000] [--repeat 7]
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import numpy as np
import scipy.sparse as sp

from masilc.system.consensus import topology_consensus
from masilc.system.topology import Topology


def size(text: str) -> tuple[int, int]:
    m, _, n = text.partition("x")
    return int(m), int(n)


def timed(fn, repeat: int) -> tuple[float, float]:
    fn()
    out = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return min(out), statistics.median(out)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dense", type=size, default=(200, 200), metavar="MxN")
    ap.add_argument("--ring", type=size, default=(10_000, 1000), metavar="MxN")
    ap.add_argument("--repeat", type=int, default=7)
    args = ap.parse_args()
    print(f"load average at start: {os.getloadavg()}")
    rng = np.random.default_rng(0)
    t0 = time.perf_counter()
    topology_consensus(np.ones((2, 4)), np.ones(4), Topology.from_adjacency([[0, 1], [1, 0]], [1, 0]),
                       backend="numba")
    print(f"compiled path: first call (numba's cache or a compilation) {time.perf_counter() - t0:.2f} s")
    cases = []
    M, N = args.dense
    adj = rng.uniform(0.1, 1.0, (M, M))
    np.fill_diagonal(adj, 0.0)
    cases.append((f"dense, M = {M}, N = {N}", adj, M, N))
    M, N = args.ring
    cases.append((f"ring, M = {M}, N = {N}", None, M, N))
    print(f"{'case':<32}{'backend':>8}{'min ms':>10}{'median ms':>11}")
    for name, adj, M, N in cases:
        pin = np.zeros(M)
        pin[0] = 0.5
        if adj is None:   # agent j hears j - 1 (a directed ring, as bench_scale.py's)
            j = np.arange(M)
            adj = sp.csr_array((np.full(M, 0.5), (j, (j - 1) % M)), shape=(M, M))
        topo = Topology.from_adjacency(adj, pin, check_reachable=False)
        y, yd = rng.normal(size=(M, N)), rng.normal(size=N)
        results = {}
        for backend in ("numpy", "numba"):
            results[backend] = topology_consensus(y, yd, topo, backend=backend)
            best, med = timed(lambda: topology_consensus(y, yd, topo, backend=backend), args.repeat)
            print(f"{name:<32}{backend:>8}{best * 1e3:>10.2f}{med * 1e3:>11.2f}")
        assert results["numpy"].tobytes() == results["numba"].tobytes(), "the two paths differ"
    print("(both paths gave the same bits)")
    print(f"load average at end: {os.getloadavg()}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
