"""The safety target of the supervised law auto, per case and seed, and on every shipped scenario (run by hand).

    python benchmarks/bench_safety.py                          # bench_robust's cases (seeds 0 1 2) and the scenarios
    python benchmarks/bench_safety.py --only robot-arms --seeds 0
    python benchmarks/bench_safety.py --only scenarios         # `masilc run NAME` for every shipped scenario
    python benchmarks/bench_safety.py --unsupervised ...       # the same runs with the law unwatched

The target (issue 15): the true (noise-free) max_{j,t}|e| of auto never
rises above 1.05 × its initial value plus the noise band q·χ
(q = √(2 ln 2MN), χ the plant's noise std), and auto never sends a
non-finite input, on every case and seed.  bench_robust.py runs the same
cases against every fixed law; this script runs auto alone, so that the
safety column costs minutes, not an hour.  Printed per run: the initial,
peak and final true max|e|, peak/initial, the plant trials (identification
+ learning, every supervision trial counted), the trials the supervisor
took back and the stop reason.

The shipped scenarios run as ``masilc run NAME`` does (the one assembly,
:func:`masilc.experiment.experiment`, its stop at the tolerance included).
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))

import bench_robust  # noqa: E402  (the cases live there)

from masilc.errors import ConvergenceWarning, MasilcError  # noqa: E402
from masilc.experiment import experiment  # noqa: E402
from masilc.scenario import builtin_scenario_path, builtin_scenarios, load_scenario  # noqa: E402
from masilc.tuning import AutoLaw  # noqa: E402


def _row(label, te, band, h, seconds):
    initial, peak, final = float(te[0]), float(te.max()), float(te[-1])
    sup = h.metadata.get("supervision") or {}
    ok = peak <= 1.05 * initial + band and h.metadata.get("stop_reason") != "non_finite_input"
    total = h.identification_trials + h.learning_trials
    print(f"  {label:28s} initial {initial:9.4g}  peak {peak:9.4g}  peak/initial {peak / initial:7.3f}  "
          f"final {final:9.4g}  trials {h.identification_trials:4d}+{h.learning_trials:<4d}={total:<4d} "
          f"back {str(sup.get('rejected_trials', '-')):>3s}  stop {h.metadata.get('stop_reason')}  "
          f"{'ok' if ok else 'ROSE'}  ({seconds:.0f} s)")
    return ok


def bench_case(case, seed, supervised):
    M, N = case.problem.n_agents, case.problem.horizon
    band = float(np.sqrt(2 * np.log(2 * M * N)) * case.noise_std)
    law = AutoLaw(iterations=max(case.budget - 1 - case.repeats * (N + 1), 1), tolerance=case.tolerance)
    plant = case.plant(seed)
    K = case.budget - 1 - case.repeats * (N + 1)
    safeguards = bench_robust.Safeguards(input_limit=case.input_limit) if case.input_limit else None
    t0 = time.perf_counter()
    try:
        masilc = bench_robust.masilc
        h = masilc.run(plant, case.problem, law=law,
                       identification=masilc.IdentificationSpec(delta=case.delta, repeats=case.repeats),
                       options=masilc.RunOptions(iterations=max(K, 1), analysis=False), safeguards=safeguards,
                       supervision=None if supervised else False)
    except bench_robust.masilc.IdentificationError as exc:   # refused before any learning trial: nothing was sent
        print(f"  {case.name} seed {seed}: REFUSED by the identification (no learning trial): {exc}")
        return True
    except Exception as exc:   # a plant that overflowed, a refused input: the run failed
        print(f"  {case.name} seed {seed}: FAILED {type(exc).__name__}: {str(exc)[:120]}")
        return False
    te = np.asarray(h.true_error_max, dtype=float).max(axis=1)
    return _row(f"{case.name} seed {seed}", te, band, h, time.perf_counter() - t0)


def shipped(name, supervised):
    sc = load_scenario(builtin_scenario_path(name))
    M, N = sc.problem().n_agents, sc.problem().horizon
    noise = getattr(sc.noise, "std", 0.0) or 0.0
    band = float(np.sqrt(2 * np.log(2 * M * N)) * noise)
    t0 = time.perf_counter()
    try:
        h = experiment(sc, supervision=None if supervised else False).run(analysis=False)
    except MasilcError as exc:
        print(f"  {name}: FAILED {exc}")
        return False
    te = np.asarray(h.true_error_max if h.true_error_max is not None else h.error_max, dtype=float).max(axis=1)
    return _row(name, te, band, h, time.perf_counter() - t0)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--only", default="", help="comma-separated case names of bench_robust, or 'scenarios'")
    parser.add_argument("--seeds", default="0,1,2")
    parser.add_argument("--unsupervised", action="store_true", help="run the law unwatched")
    sys.stdout.reconfigure(line_buffering=True)
    args = parser.parse_args(argv)
    warnings.simplefilter("ignore", ConvergenceWarning)
    np.seterr(all="ignore")
    cases = bench_robust.cases()
    names = [n for n in args.only.split(",") if n] or [*cases, "scenarios"]
    seeds = [int(s) for s in args.seeds.split(",") if s.strip()]
    missed = []
    for n in names:
        if n == "scenarios":
            print("== shipped scenarios (masilc run NAME)")
            missed += [s for s in builtin_scenarios() if not shipped(s, not args.unsupervised)]
        elif n in cases:
            print(f"== {n}: {cases[n].note}")
            missed += [f"{n} seed {s}" for s in seeds if not bench_case(cases[n], s, not args.unsupervised)]
        else:
            print(f"unknown case {n!r}", file=sys.stderr)
            return 2
    print("safety target: " + ("met everywhere" if not missed else "MISSED on " + ", ".join(missed)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
