"""Design-time cost against the run it serves, on every shipped scenario (CPU seconds).

    python benchmarks/bench_design.py                    # every shipped scenario
    python benchmarks/bench_design.py --only example2    # one (repeatable: --only a --only b)
    python benchmarks/bench_design.py --json out.json    # the figures as JSON too

The rule: the design (law ``auto``'s choice and every re-choice during
the run, ``masilc check --predict``'s forecast) costs seconds and never
more than the run it serves.  For each scenario the script runs, in this
process and through :func:`masilc.experiment.experiment` as ``masilc run``
does:

* the scenario with ``[law] kind = "auto"`` (its file otherwise as
  shipped), and with its own law;
* ``masilc check --predict``'s work for both laws: the identification on
  the simulated agents, the validation trial and the forecast
  (:func:`masilc.tuning.prediction.prediction_lines`).

For a run it prints, from the run's ``metadata["timings"]``
(:meth:`masilc.running.campaign.Campaign.timings`): the design seconds,
the plant trials' seconds, and the rest (learning updates, supervision,
analysis, the simulator's noise-free outputs), and the ratio design /
(trials + rest).  For a prediction: the seconds of the identification and
of the forecast (the choice included for ``auto``), against the run of
the same law.  Every figure is CPU time (:func:`time.process_time`), so
it holds on a loaded machine up to cache effects; the load average is
printed at the start and the end.  A first, short run of Example 1 with
law ``auto`` loads the modules a run imports, so that no figure holds an
import.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
import tomllib
import warnings

from masilc import ConvergenceWarning
from masilc.experiment import experiment
from masilc.identification.design import NStepDesign, run_design
from masilc.scenario import builtin_scenario_path, builtin_scenarios, parse_scenario
from masilc.tuning.prediction import prediction_lines

warnings.simplefilter("ignore", ConvergenceWarning)
warnings.simplefilter("ignore", RuntimeWarning)


def scenario(name: str, law: str | None):
    """The shipped scenario ``name``, with ``[law] kind = law`` when ``law`` is given."""
    path = builtin_scenario_path(name)
    data = tomllib.loads(path.read_text())
    if law is not None:
        data["law"] = {"kind": law}
    return parse_scenario(data, source=str(path))


def run_cost(sc) -> dict:
    """One run as ``masilc run`` makes it: its CPU seconds and their parts, its trials and final true error."""
    started = time.process_time()
    hist = experiment(sc).run()
    total = time.process_time() - started
    t = hist.metadata["timings"]
    true = hist.true_error_max
    return {"cpu": total, "design": t["design_seconds"], "trials": t["trials_seconds"],
            "rest": total - t["design_seconds"] - t["trials_seconds"],
            "plant_trials": hist.identification_trials + hist.learning_trials,
            "final_true": None if true is None else float(true[-1].max()),
            "law": (hist.metadata.get("law_choice") or {}).get("law", hist.metadata.get("law_params"))}


def predict_cost(sc) -> dict:
    """``masilc check --predict``'s work: the identification on the simulated agents, then the forecast."""
    design = sc.identification.design if sc.identification is not None else None
    if design is None or getattr(sc.law, "needs", "iocp") == "none":
        design = NStepDesign(delta=sc.delta, repeats=sc.repeats)
    started = time.process_time()
    plant = sc.plant()
    ident = run_design(design, plant, sc.u0)
    identified = time.process_time()
    prediction_lines(sc.law, sc.problem(), ident, sc.iterations, safeguards=sc.safeguards, tolerance=sc.tolerance,
                     plant=plant)
    return {"identification": identified - started, "forecast": time.process_time() - identified}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--only", action="append", metavar="NAME", help="a shipped scenario (repeatable)")
    parser.add_argument("--no-predict", action="store_true", help="skip check --predict")
    parser.add_argument("--json", metavar="FILE", help="also write the figures as JSON")
    args = parser.parse_args(argv)
    names = builtin_scenarios()
    for name in args.only or ():
        if name not in names:
            parser.error(f"--only: no shipped scenario {name!r} (known: {', '.join(names)})")
    names = args.only or names
    print(f"load average at the start: {' '.join(f'{x:.2f}' for x in os.getloadavg())} "
          f"({os.cpu_count()} CPUs); CPU seconds (time.process_time)", flush=True)
    experiment(scenario("example1", "auto"), iterations=2).run()      # loads the modules a run imports
    rows = {}
    print(f"{'scenario':24s} {'law':5s} {'design':>7s} {'trials':>7s} {'rest':>7s} {'d/run':>6s} "
          f"{'predict':>8s} {'p/run':>6s}  plant trials, final true max|e|, law")
    for name in names:
        for law in ("auto", None):
            sc = scenario(name, law)
            r = run_cost(sc)
            served = r["trials"] + r["rest"]
            r["design_over_run"] = r["design"] / served if served > 0 else float("inf")
            if not args.no_predict:
                p = predict_cost(sc)
                r["predict"] = p
                r["predict_over_run"] = p["forecast"] / r["cpu"] if r["cpu"] > 0 else float("inf")
            label = "auto" if law else "own"
            rows[f"{name}/{label}"] = r
            chosen = r["law"] or {}
            kind = chosen.get("kind", "?")
            pred = (f"{r['predict']['forecast']:8.2f} {r['predict_over_run']:6.2f}" if "predict" in r
                    else f"{'-':>8s} {'-':>6s}")
            final = "-" if r["final_true"] is None else f"{r['final_true']:.3g}"
            print(f"{name:24s} {label:5s} {r['design']:7.2f} {r['trials']:7.2f} {r['rest']:7.2f} "
                  f"{r['design_over_run']:6.2f} {pred}  {r['plant_trials']}, {final}, {kind}", flush=True)
    print(f"load average at the end: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    met = [k for k, r in rows.items() if k.endswith("/auto") and r["design"] <= r["trials"] + r["rest"]]
    auto = [k for k in rows if k.endswith("/auto")]
    print(f"design <= the rest of the run with law auto: {len(met)} of {len(auto)} scenarios"
          + (f" (not: {', '.join(k.split('/')[0] for k in auto if k not in met)})" if len(met) < len(auto) else ""))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"load": os.getloadavg(), "rows": rows}, fh, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
