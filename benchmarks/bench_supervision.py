"""Supervision against no supervision: the same law, plant, seed and trial budget.

For each case (a shipped scenario or one of ``benchmarks/cases/``) and each
law, the run is made twice through masilc's one scenario-to-run assembly
(:func:`masilc.experiment.experiment`): unwatched (``supervision=False``)
and with the supervisor's defaults.  Printed per run: the plant trials
(identification + learning, every trial counted), the true (noise-free)
max|e| at the end and its lowest value, the peak over the initial true
max|e|, the trials the supervisor took back, its re-identifications, and
the stop reason.  The scenarios' own [safety] limits apply.

Run it by hand: ``python benchmarks/bench_supervision.py [--cases a,b] [--laws paper,auto] [--iterations K]``
(a few minutes with the defaults; the robot arms dominate).

``--overhead M,N[,K]`` measures instead what the supervisor costs per
learning iteration: on a directed ring of M random LTV agents at horizon N
(bench_scale's plant) with an input limit that binds, the time of
:meth:`Supervisor.after_trial` per iteration less the law's own step inside
it (median and mean over K iterations), beside a whole unwatched iteration
(plant trial included) of the same law.  The machine is shared: run it on an
idle one for figures to quote.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
import warnings
from pathlib import Path

import numpy as np

from masilc.errors import ConvergenceWarning, MasilcError
from masilc.experiment import experiment
from masilc.laws.base import make_law
from masilc.scenario import builtin_scenario_path, load_scenario

CASES = Path(__file__).parent / "cases"

#: case -> (scenario file, learning iterations)
DEFAULT = {
    "example1": (builtin_scenario_path("example1"), 60),
    "example2": (builtin_scenario_path("example2"), 119),
    "example3": (builtin_scenario_path("example3"), 60),
    "example1_packet_loss": (builtin_scenario_path("example1_packet_loss"), 80),
    "example1_saturating": (builtin_scenario_path("example1_saturating"), 150),
    "example1_bilinear": (CASES / "example1_bilinear.toml", 150),
    "duffing": (CASES / "duffing.toml", 150),
    "vehicles_drag": (CASES / "vehicles_drag.toml", 150),
    "uav_saturating": (CASES / "uav_saturating.toml", 150),
}


def one(sc, lawname: str, K: int, watched: bool) -> dict:
    law = make_law("auto", iterations=K, tolerance=1e-3) if lawname == "auto" else make_law(lawname)
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        try:
            h = experiment(sc, law, iterations=K, supervision=watched).run(analysis=False, stop_at_tolerance=False)
        except MasilcError as exc:
            return {"failed": str(exc)[:120]}
    e = (h.true_error_max if h.true_error_max is not None else h.error_max).max(axis=1)
    sup = h.metadata["supervision"]
    return {"trials": f"{h.identification_trials}+{h.learning_trials}", "final": e[-1], "lowest": e.min(),
            "peak": e.max() / e[0] if e[0] > 0 else float("nan"), "taken_back": sup.get("rejected_trials"),
            "reid": sup.get("reidentifications"), "stop": h.metadata["stop_reason"], "seconds": time.perf_counter() - t0}


def overhead(M: int, N: int, K: int, lawname: str) -> None:
    """The supervisor's time per learning iteration beyond the law's step (module doc, ``--overhead``)."""
    sys.path.insert(0, str(Path(__file__).parent))
    from bench_scale import random_plant, ring_problem

    import masilc
    from masilc.running.supervision import Supervisor

    problem = ring_problem(M, N)
    plant = random_plant(M, N)[0]
    law = make_law(lawname)
    spent, law_spent = [], [0.0]
    after_trial, law_step = Supervisor.after_trial, type(law).step

    def timed_law(self, *a, **kw):
        t0 = time.perf_counter()
        try:
            return law_step(self, *a, **kw)
        finally:
            law_spent[-1] += time.perf_counter() - t0

    def timed(self, *a, **kw):
        law_spent.append(0.0)
        t0 = time.perf_counter()
        try:
            return after_trial(self, *a, **kw)
        finally:
            spent.append(time.perf_counter() - t0 - law_spent[-1])

    Supervisor.after_trial, type(law).step = timed, timed_law
    try:
        options = masilc.RunOptions(iterations=K, analysis=False)
        limit = None
        for _ in range(2):   # supervised without a limit, then with one that binds (0.8 of its largest input)
            spent.clear()
            law_spent[:] = [0.0]
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", ConvergenceWarning)
                h = masilc.run(plant, problem, law=law, safeguards=masilc.Safeguards(input_limit=limit),
                               identification=masilc.IdentificationSpec(delta=0.1), options=options)
            trial = []
            for _ in range(5):
                t0 = time.perf_counter()
                plant.run_trials(h.inputs[-1][None])
                trial.append(time.perf_counter() - t0)
            sup = h.metadata["supervision"]
            actions = [d["action"] for d in sup["decisions"]]
            print(f"M = {M}, N = {N}, law {lawname}, K = {K}, input_limit {'none' if limit is None else f'{limit:.3g}'}: "
                  f"supervisor {1e3 * np.median(spent):.2f} ms per iteration (median; mean {1e3 * np.mean(spent):.2f}) "
                  f"beyond the law's step ({1e3 * np.median(law_spent[1:]):.3f} ms) and a plant trial "
                  f"({1e3 * np.median(trial):.2f} ms); {actions.count('input')} steps cut to the limit, "
                  f"{sup['rejected_trials']} trials taken back, max|u| {np.abs(h.inputs).max():.4g}, "
                  f"stop {h.metadata['stop_reason']}")
            limit = 0.8 * float(np.abs(h.inputs).max())
    finally:
        Supervisor.after_trial, type(law).step = after_trial, law_step


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", default=",".join(DEFAULT))
    ap.add_argument("--laws", default="paper,auto")
    ap.add_argument("--iterations", type=int, default=None, help="K for every case (default: per case)")
    ap.add_argument("--overhead", default=None, metavar="M,N[,K]",
                    help="the supervisor's time per iteration on a ring of M agents at horizon N (K = 30)")
    args = ap.parse_args()
    if args.overhead:
        M, N, *rest = (int(x) for x in args.overhead.split(","))
        for lawname in args.laws.split(","):
            overhead(M, N, rest[0] if rest else 30, lawname)
        return
    print(f"{'case':22s} {'law':6s} {'supervised':10s} {'trials':>8s} {'final':>10s} {'lowest':>10s} {'peak/init':>10s} "
          f"{'back':>5s} {'reid':>4s} {'stop':12s} {'s':>5s}")
    for name in args.cases.split(","):
        path, K = DEFAULT[name]
        K = args.iterations or K
        sc = dataclasses.replace(load_scenario(path), tolerance=None)
        for lawname in args.laws.split(","):
            for watched in (False, True):
                r = one(sc, lawname, K, watched)
                if "failed" in r:
                    print(f"{name:22s} {lawname:6s} {str(watched):10s} failed: {r['failed']}")
                    continue
                print(f"{name:22s} {lawname:6s} {str(watched):10s} {r['trials']:>8s} {r['final']:10.3g} {r['lowest']:10.3g} "
                      f"{r['peak']:10.3g} {str(r['taken_back']):>5s} {str(r['reid']):>4s} {r['stop']:12s} {r['seconds']:5.1f}")


if __name__ == "__main__":
    np.seterr(all="ignore")
    main()
