"""Learning laws on the paper's examples: auto against the paper's law (run by hand).

    python benchmarks/bench_laws.py            # all cases
    python benchmarks/bench_laws.py ex3        # Example 3 only

Example 3 (UAVs, noise std 0.02, the scenario's identification delta = 10,
Q = 100) with the law auto and input_limit = 20: true max|e| at k = 60,
whether any iteration's true max|e| exceeds the initial one, the largest
input sent, for five noise seeds.  Example 1 (noise-free, the paper's
N-step identification, 81 trials): learning trials until the true
max|e| < 1e-3 with auto (tolerance 1e-3) against the paper's law.
Figures are measured, never tuned; timings on a shared machine are
pessimistic.
"""

from __future__ import annotations

import sys
import time

import numpy as np

import masilc
from masilc.laws import ReciprocalIOCPLaw
from masilc.tuning import AutoLaw
from masilc.scenario import builtin_scenario_path, load_scenario


def example3(seeds=(3, 4, 5, 6, 7), limit=20.0, K=60):
    sc = load_scenario(builtin_scenario_path("example3"))
    print(f"Example 3: noise std 0.02, identification delta = {sc.delta[0]:g}, Q = {sc.repeats}, "
          f"input_limit = {limit:g}, K = {K}")
    rows = []
    for seed in seeds:
        t0 = time.perf_counter()
        h = masilc.run(sc.plant(seed), sc.problem(), law=AutoLaw(iterations=K),
                       safeguards=masilc.Safeguards(input_limit=limit),
                       identification=masilc.IdentificationSpec(delta=sc.delta, repeats=sc.repeats),
                       options=masilc.RunOptions(iterations=K, analysis=False))
        te = h.true_error_max.max(axis=1)
        above = np.flatnonzero(te[1:] > te[0]) + 1
        rows.append((te[-1], te.max() / te[0], np.abs(h.inputs).max()))
        print(f"  seed {seed}: true max|e| {te[0]:.4f} -> {te[-1]:.4f} at k = {h.iterations} "
              f"({h.metadata['stop_reason']}); peak/initial {te.max() / te[0]:.4f}"
              + (f" (above the initial at k = {', '.join(map(str, above[:5]))})" if above.size else "")
              + f"; max|u| {np.abs(h.inputs).max():.4g}; law {h.metadata['law_params']['kind']}; "
              f"{time.perf_counter() - t0:.1f} s")
    r = np.array(rows)
    print(f"  mean true max|e| at k = {K}: {r[:, 0].mean():.4f} (max {r[:, 0].max():.4f}); "
          f"worst peak/initial {r[:, 1].max():.4f}; largest input {r[:, 2].max():.4g}")


def example1(tol=1e-3, K=150):
    sc = load_scenario(builtin_scenario_path("example1"))
    plant = masilc.MultiAgentSystem(sc.agents, sc.horizon)
    ident = masilc.identify(plant, sc.u0, sc.delta)
    print(f"Example 1 (noise-free), n-step identification: {ident.trials} trials; tolerance {tol:g}")
    for name, law in (("paper", ReciprocalIOCPLaw()), ("auto", AutoLaw(iterations=K, tolerance=tol))):
        t0 = time.perf_counter()
        h = masilc.run(plant, sc.problem(), law=law, identification=ident,
                       options=masilc.RunOptions(iterations=K, analysis=False))
        te = h.true_error_max.max(axis=1)
        hit = np.flatnonzero(te < tol)
        k = int(hit[0]) if hit.size else None
        # the first learning iteration reuses no trial here (the identification is given): k trials after u0
        # in one campaign iteration 0 reuses the identification's base trial: total = identification + k
        total = ident.trials + k if k is not None else "-"
        print(f"  {name}: learning trials to max|e| < {tol:g}: {k}; total plant trials {total}; "
              f"{time.perf_counter() - t0:.1f} s")


if __name__ == "__main__":
    which = sys.argv[1:] or ["ex1", "ex3"]
    if "ex1" in which:
        example1()
    if "ex3" in which:
        example3()
