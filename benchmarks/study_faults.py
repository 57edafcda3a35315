"""Fault study: the figures of the fault targets, run by hand.

    python benchmarks/study_faults.py [--out DIR]

1. Example 1 with 20 % packet loss on every link (hold): plant trials
   (identification included) until the true max|e| < 1e-3, per law.
2. Example 1 switching every iteration between the paper's graph and one
   where agent 4 does not receive agent 3: the error over iterations and the
   analysis figures (masilc check reports the same).
3. Example 2 with initial-state shifts of std 0.01 in every state: the
   true-error floor for the paper's law with a constant and a decreasing
   gain, beside the predicted floors.
4. A hardware campaign (Example 1 driven one trial at a time) where trial 7
   raises and trial 12 returns NaN: with retries=1 it must give the numbers
   of a clean run; with retries=0 it stops, and resuming carries on.

Every number printed is measured here; nothing is tuned to a target.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

import masilc
from masilc import Campaign, ConvergenceWarning, IdentificationSpec, RunOptions, TrialFunctionPlant, run
from masilc.analysis.convergence import lifted_error_map
from masilc.analysis.faults import network_analysis, shift_analysis
from masilc.compare import parse_law_list
from masilc.laws.base import Schedule, make_law
from masilc.scenario import builtin_scenario_path, load_scenario
from masilc.system.attempts import TrialFailedError
from masilc.system.faults import free_response

TOL = 1e-3


def trials_to(hist, tol=TOL):
    e = hist.true_error_max.max(axis=1)
    first = hist.identification_trials + hist.learning_trials - hist.iterations
    hit = np.flatnonzero(e < tol)
    return (int(first + hit[0]) if hit.size else None), float(e[-1])


def run_scenario(sc, law, K, design=None):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        from masilc.laws.adaptive import refined_law
        return run(sc.plant(), sc.problem(), law=refined_law(law, sc.identification), safeguards=sc.safeguards,
                   network=sc.network(), identification=IdentificationSpec(design=sc.identification.design),
                   options=RunOptions(iterations=K, analysis=False))


def study_packet_loss(out):
    sc = load_scenario(builtin_scenario_path("example1_packet_loss"))
    clean = load_scenario(builtin_scenario_path("example1"))
    K = 200
    names = "paper,p-type,pd-type,gradient,norm-optimal,momentum:momentum=0.3,auto"
    rows = []
    for label, law in parse_law_list(names, iterations=K, tolerance=TOL):
        t0 = time.perf_counter()
        h = run_scenario(sc, law, K)
        n, final = trials_to(h)
        hc = run_scenario(clean, law, K)
        nc, finalc = trials_to(hc)
        rows.append({"law": label, "trials_to_1e-3_loss20": n, "final_loss20": final,
                     "trials_to_1e-3_clean": nc, "final_clean": finalc, "seconds": time.perf_counter() - t0})
        print(f"  {label:28s} 20% loss: {n} trials (final {final:.3g});  no loss: {nc} trials (final {finalc:.3g})")
    a = network_analysis(sc.network())
    print(f"  analysis (paper law, exact IOCPs): mean rate {a.mean_rate:.4f}, mean-square rate {a.mean_square_rate:.4f}")
    return {"rows": rows, "analysis": a.to_dict()}


def study_switching(out):
    sc = load_scenario(builtin_scenario_path("example1_switching"))
    h = run_scenario(sc, make_law("paper"), 80)
    e = h.true_error_max.max(axis=1)
    a = network_analysis(sc.network())
    n, _ = trials_to(h)
    graphs = [r["graph"] for r in h.metadata["network_faults"][:6]]
    print(f"  graphs of iterations 0-5: {graphs}; true max|e|: k=0 {e[0]:.3g}, k=20 {e[20]:.3g}, k=40 {e[40]:.3g}, "
          f"k=80 {e[80]:.3g}; trials to 1e-3: {n}")
    ratio = (e[80] / e[60]) ** (1 / 20)
    print(f"  measured rate over k = 60..80: {ratio:.4f}; predicted exact rate {a.exact_rate:.4f}; "
          f"max ||I - P_s|| = {max(a.graph_rho):.4f}; joint Assumption 1: "
          f"{'holds' if not a.joint_unreachable else a.joint_unreachable}")
    return {"error": e.tolist(), "trials_to_1e-3": n, "measured_rate_60_80": float(ratio), "analysis": a.to_dict()}


def study_initial_shift(out):
    sc = load_scenario(builtin_scenario_path("example2_initial_shift"))
    K = 200
    res = {}
    laws = {"constant gain": make_law("paper"),
            "decreasing gain (k0 = 10, power 1)": make_law("paper", schedule=Schedule("decreasing", k0=10.0))}
    for label, law in laws.items():
        h = run_scenario(sc, law, K)
        e = h.true_error_max.max(axis=1)
        floor = float(np.median(e[-50:]))
        rms = float(np.sqrt(np.mean(h.true_errors[-50:] ** 2)))
        res[label] = {"floor_median_max_e_last50": floor, "rms_e_last50": rms, "max_e_max": float(e.max()),
                      "e_first": float(e[0])}
        print(f"  {label:36s} true max|e|: k=0 {e[0]:.3g}, median over the last 50 of {K}: {floor:.4g}, "
              f"largest {e.max():.3g}; RMS e over the last 50: {rms:.4g}")
    G = np.stack([a.lifted(sc.horizon) for a in sc.agents])
    T = lifted_error_map(G, 1.0 / np.stack([a.iocp(sc.horizon) for a in sc.agents]), sc.topology.P)
    sa = shift_analysis(T, free_response(sc.agents, sc.horizon), std=0.01)
    rms_c = float(np.sqrt(np.mean(sa.std_constant ** 2)))
    rms_d = float(np.sqrt(np.mean(sa.std_decreasing ** 2)))
    print(f"  predicted RMS e (exact IOCPs, no measurement noise): constant gain {rms_c:.4g}, "
          f"decreasing gain {rms_d:.4g}; largest std {sa.std_constant.max():.4g} / {sa.std_decreasing.max():.4g}")
    res["predicted"] = {"rms_constant": rms_c, "rms_decreasing": rms_d, "max_std_constant": float(sa.std_constant.max()),
                        "max_std_decreasing": float(sa.std_decreasing.max())}
    return res


class Hardware:
    """Example 1, one trial at a time; noise per successful trial; scripted failures (first attempt only)."""

    def __init__(self, sc, failures=None):
        self.sim = masilc.MultiAgentSystem(sc.agents, sc.horizon)
        self.failures = dict(failures or {})
        self.done = 0

    def __call__(self, u):
        kind = self.failures.pop(self.done, None)
        if kind == "raise":
            raise RuntimeError("driver lost")
        y = self.sim.noise_free_outputs(u[None])[0]
        if kind == "nan":
            y = y.copy()
            y[1, 5] = np.nan
            return y
        noise = np.random.default_rng([7, self.done]).normal(0, 0.01, y.shape)
        self.done += 1
        return y + noise


def study_hardware(out):
    sc = load_scenario(builtin_scenario_path("example1"))
    problem = sc.problem()
    kw = dict(identification=IdentificationSpec(delta=5.0, repeats=2), options=RunOptions(iterations=20))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        clean = Campaign(problem, **kw)
        clean.drive(TrialFunctionPlant(Hardware(sc), 4, 80))
        ref = clean.history()
        with tempfile.TemporaryDirectory() as tmp:
            c1 = Campaign(problem, checkpoint=Path(tmp) / "r1", **kw)
            c1.drive(TrialFunctionPlant(Hardware(sc, {7: "raise", 12: "nan"}), 4, 80, retries=1))
            h1 = c1.history()
            same1 = all(np.array_equal(getattr(h1, n), getattr(ref, n)) for n in ("inputs", "outputs", "consensus"))
            print(f"  retries=1: finished, {c1.trials} trials, identical to the clean run: {same1}; failed attempts "
                  f"recorded: {[(r['trial'], r['kind']) for r in c1.failures]}")
            hw = Hardware(sc, {7: "raise", 12: "nan"})
            plant = TrialFunctionPlant(hw, 4, 80)
            c0 = Campaign(problem, checkpoint=Path(tmp) / "r0", **kw)
            errors = []
            while True:
                try:
                    c0.drive(plant)
                    break
                except TrialFailedError as exc:
                    errors.append(str(exc))
                    c0.close()
                    c0 = Campaign.resume(Path(tmp) / "r0", problem=problem)   # the cause is gone: carry on
            h0 = c0.history()
            same0 = all(np.array_equal(getattr(h0, n), getattr(ref, n)) for n in ("inputs", "outputs", "consensus"))
            for e in errors:
                print(f"  retries=0 stopped: {e}")
            print(f"  after {len(errors)} resume(s): finished, identical to the clean run: {same0}")
    return {"retries1_identical": same1, "retries0_errors": errors, "retries0_resumed_identical": same0}


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="fault-study", help="folder for study.json")
    args = p.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    report = {}
    for name, fn in (("packet_loss", study_packet_loss), ("switching", study_switching),
                     ("initial_shift", study_initial_shift), ("hardware", study_hardware)):
        print(f"{name}:")
        t0 = time.perf_counter()
        report[name] = fn(out)
        print(f"  ({time.perf_counter() - t0:.1f} s)")
    (out / "study.json").write_text(json.dumps(report, indent=1))
    print(f"study.json in {out}")


if __name__ == "__main__":
    main()
