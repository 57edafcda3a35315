"""Reproduce Section 5 of the paper: Examples 1-3, Figures 2-10 and a report.

Each example runs from a scenario file shipped with masilc.  The learning
code sees the plants only through trials; this module alone also reads the
simulators' true IOCPs and lifted matrices, to measure the estimation
errors of Figures 4, 5 and 8 (eqs. 5.5 and 5.6) and to explain results.

The report (``report.md``, with the numbers in ``report.json``) sets each
claim of the paper beside the value measured here.  Where a claim is not
borne out, it says so with numbers and explains why; no example is tuned.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
from scipy.signal import BadCoefficients, ss2zpk

from masilc.analysis.convergence import predict_errors
from masilc.identification import identify
from masilc.plotting import plot_iocp_curves, plot_outputs, plot_tracking_error
from masilc.reports import html_available, write_reproduce_report
from masilc.experiment import paper_experiment
from masilc.results import write_json, write_run_outputs
from masilc._io import ResultSet, atomic_write
from masilc.beyond import beyond_the_paper
from masilc.running.options import RunOptions
from masilc.running.runner import run
from masilc.scenario import Scenario, builtin_scenario_path, load_scenario
from masilc.system.simulator import MultiAgentSystem

__all__ = ["reproduce", "PAPER"]

#: Numbers printed in the paper.
PAPER = {
    "rho": 0.9428,
    "zoh_A": [[1.0000, 0.0468, 0.0007], [0.0, 0.8314, 0.0222], [0.0, -5.0676, 0.0929]],
    "zoh_b": [0.3409, 17.9218, 538.753],
    "zoh_decimals_A": 4,
    "zoh_decimals_b": [4, 4, 3],
    "deltas": [5.0, 10.0, 20.0],
    "repeats": 100,
}

#: Iterations of the long runs that explain Example 3.
LONG_RUN = 3000


def _load(name: str) -> Scenario:
    return load_scenario(builtin_scenario_path(name))


def _run(sc: Scenario, out: Path, progress: bool, iterations: int | None = None, plant=None):
    K = sc.iterations if iterations is None else iterations
    callback = None
    if progress:
        from tqdm import tqdm   # start-up: tqdm (~0.08 s) is loaded where a progress bar is shown

        bar = tqdm(total=K + 1, desc=sc.name, leave=False)
        callback = lambda k, emax: bar.update(1)  # noqa: E731
    hist = paper_experiment(sc, iterations=K).run(callback=callback, plant=plant)
    if progress:
        bar.close()
    write_run_outputs(hist, out / sc.name, name=sc.name, output_iterations=(5, None), publish=False)
    return hist


def _iocp_study(sc: Scenario, agent: int, seed: int) -> dict:
    """Eqs. 5.5 and 5.6 for one agent, for each δ of the paper, with Q = 100."""
    plant = sc.plant(seed)
    true = plant.iocp()[agent]
    chi2 = plant.noise.variance
    rows = {}
    for delta in PAPER["deltas"]:
        ident = identify(plant, sc.u0, delta=delta, repeats=PAPER["repeats"])
        single = ident.experiments[:, agent, :]
        err = ident.iocp[agent] - true                              # eq. 5.5
        var = np.mean((single - true[None]) ** 2, axis=0)          # eq. 5.6
        theory = 2 * chi2 / delta**2
        rows[delta] = {
            "error": err, "variance": var, "sample_variance": ident.variance[agent],
            "theory_variance": theory,
            "mean_abs_error": float(np.mean(np.abs(err))),
            "theory_mean_abs_error": float(np.sqrt(2 / np.pi) * np.sqrt(theory / PAPER["repeats"])),
            "variance_ratio": float(np.mean(var) / theory),
            "mean_variance_ratio": float(np.mean(err**2) / (theory / PAPER["repeats"])),
            "trials": ident.trials,
        }
    return {"chi2": chi2, "rows": rows, "true": true}


def _claim(claim: str, paper: str, measured: str, verdict: str, note: str = "") -> dict:
    return {"claim": claim, "paper": paper, "measured": measured, "verdict": verdict, "note": note}


def _fmt(x: float) -> str:
    return f"{x:.4g}"


def reproduce(out_dir, *, progress: bool = False, result_set=None, before_publish=None) -> dict:
    """Run Examples 1-3 and write Figures 2-10, ``report.md`` and ``report.json``.

    Parameters
    ----------
    out_dir : path
        Created if needed.  Each example's run also goes to ``out_dir/<name>/``.
        Everything is written into a staging folder and published as one set
        (:class:`masilc._io.ResultSet`), so ``out_dir`` is either as before
        or complete.
    progress : bool
        Show progress bars (for a terminal).
    result_set : ResultSet, optional
        A set for ``out_dir`` claimed earlier.
    before_publish : callable, optional
        Called once everything is written, just before the set is published
        (it may raise to abandon the set).

    Returns
    -------
    dict
        The report: ``claims``, ``numbers`` and ``figures``.
    """
    rs = result_set if result_set is not None else ResultSet(out_dir).claim()
    try:
        try:
            report = _reproduce_into(rs.path(""), progress)
            if before_publish is not None:
                before_publish()
        except OSError as exc:
            raise rs.translate(exc) from None
        rs.publish()
    finally:
        rs.release()
    return report


def _reproduce_into(out_dir, progress: bool) -> dict:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    figures, claims, numbers = [], [], {}

    def fig(name: str) -> Path:
        figures.append(name)
        return out / name

    # ---------------- Example 1 ----------------
    sc1 = _load("example1")
    h1 = _run(sc1, out, progress)
    plot_tracking_error(h1, fig("fig02_example1_tracking_error.png"), title="Fig. 2: tracking errors, Example 1")
    plot_outputs(h1, [5, 40], fig("fig03_example1_outputs.png"), title="Fig. 3")
    plant1 = sc1.plant()
    e1 = h1.error_max
    ident_err = float(np.max(np.abs(h1.identification.iocp - plant1.iocp())))
    lifted_err = float(np.max(np.abs(h1.identification.lifted - plant1.lifted())))
    peak_ref = float(np.max(np.abs(sc1.reference)))
    numbers["example1"] = {
        "rho": sc1.topology.rho, "spectral_radius": sc1.topology.spectral_radius,
        "analysis": h1.analysis.to_dict(),
        "identification_trials": h1.identification_trials, "learning_trials": h1.learning_trials,
        "iocp_max_abs_error": ident_err, "lifted_max_abs_error": lifted_err,
        "error_max_iteration_0": e1[0].tolist(), "error_max_iteration_5": e1[5].tolist(),
        "error_max_iteration_40": e1[40].tolist(),
        "monotone_decrease": bool(np.all(np.diff(np.linalg.norm(h1.errors.reshape(e1.shape[0], -1), axis=1)) < 0)),
    }
    rho = sc1.topology.rho
    claims.append(_claim("rho = ||I - P||_2 for the topology of Figure 1", "0.9428", f"{rho:.4f}",
                         "agrees" if round(rho, 4) == PAPER["rho"] else "differs",
                         f"The exact asymptotic rate, the spectral radius of I - P, is {sc1.topology.spectral_radius:.4f}."))
    claims.append(_claim(
        "Theorem 1: noise-free N-step identification gives the IOCPs exactly",
        "exact", f"max |g_hat - c(t+1)b(t)| = {ident_err:.2g} over {h1.identification_trials} trials",
        "agrees" if ident_err < 1e-12 else "differs"))
    final1 = float(e1[40].max())
    claims.append(_claim(
        "Example 1: tracking errors converge to zero; all agents track y_d after 40 iterations",
        "converges, tracks at k = 40",
        f"max_t|e| from {_fmt(e1[0].max())} (k = 0) to {_fmt(e1[5].max())} (k = 5) and {_fmt(final1)} (k = 40), "
        f"{100 * final1 / peak_ref:.2f} % of max|y_d|; ||T||_2 = {h1.analysis.monotonic_norm:.4f}",
        "agrees" if final1 < 0.01 * peak_ref and h1.analysis.monotone else "differs",
        "||T||_2 < 1 from identified data predicts the monotone decrease of the 2-norm of the error."))

    # ---------------- Example 2 ----------------
    sc2 = _load("example2")
    study2 = _iocp_study(sc2, agent=0, seed=21)
    _iocp_figures(study2, fig("fig04_example2_iocp_error.png"), fig("fig05_example2_iocp_variance.png"),
                  "Agent 1, Example 2", ("Fig. 4", "Fig. 5"))
    h2 = _run(sc2, out, progress)
    plot_tracking_error(h2, fig("fig06_example2_tracking_error.png"), title="Fig. 6: tracking errors, Example 2")
    plot_outputs(h2, [5, 40], fig("fig07_example2_outputs.png"), title="Fig. 7")
    numbers["example2"] = _study_numbers(study2)
    e2, t2 = h2.error_max, h2.true_error_max
    numbers["example2"].update({
        "learning_delta": float(sc2.delta[0]), "learning_repeats": sc2.repeats,
        "identification_trials": h2.identification_trials, "analysis": h2.analysis.to_dict(),
        "error_max_iteration_0": e2[0].tolist(), "error_max_iteration_40": e2[40].tolist(),
        "true_error_max_iteration_40": t2[40].tolist(),
        "true_error_max_last10_mean": float(t2[-10:].max(axis=1).mean()),
    })
    claims += _study_claims(study2, "Example 2 (Agent 1)")
    claims.append(_claim(
        "Example 2 / Theorem 4: with noise N(0, 0.01^2) the tracking error converges to a bound",
        "bounded", f"measured max_t|e| {_fmt(e2[0].max())} -> {_fmt(e2[40].max())} at k = 40 "
                   f"(noise-free part {_fmt(t2[40].max())}; noise std 0.01); "
                   f"identification with delta = {sc2.delta[0]:g}, Q = {sc2.repeats} ({h2.identification_trials} trials)",
        "agrees" if t2[40].max() < 0.1 * t2[0].max() else "differs",
        "The paper does not state delta and Q of the learning run; masilc uses delta = 10 and Q = 100. "
        "The floor is set by the noise, which enters xi and is divided by the IOCP (about 0.76) at every update."))

    # ---------------- Example 3 ----------------
    sc3 = _load("example3")
    A, b, c = sc3.agents[0].matrices(1)
    dA = np.abs(A[0] - np.array(PAPER["zoh_A"]))
    db = np.abs(b[0] - np.array(PAPER["zoh_b"]))
    tolA = 0.5 * 10.0 ** -PAPER["zoh_decimals_A"]
    tolb = 0.5 * 10.0 ** -np.array(PAPER["zoh_decimals_b"], dtype=float)
    zoh_ok = bool(np.all(dA <= tolA + 1e-12) and np.all(db <= tolb + 1e-12))
    claims.append(_claim(
        "Eq. 5.10: zero-order-hold discretisation of eq. 5.9 at Ts = 0.05 s",
        "A, b as printed", f"max |A - A_paper| = {dA.max():.2g}, |b - b_paper| = {np.round(db, 6).tolist()}",
        "agrees" if zoh_ok else "differs", "Within the rounding of the printed digits."))
    study3 = _iocp_study(sc3, agent=0, seed=31)
    _iocp_figures(study3, fig("fig08_example3_iocp_error.png"), None, "UAV 1, Example 3", ("Fig. 8", None))
    claims += _study_claims(study3, "Example 3 (UAV 1)")
    h3 = _run(sc3, out, progress)
    plot_tracking_error(h3, fig("fig09_example3_tracking_error.png"), title="Fig. 9: tracking errors, Example 3")
    plot_outputs(h3, [60], fig("fig10_example3_outputs.png"), title="Fig. 10")
    numbers["example3"] = _study_numbers(study3)
    numbers["example3"].update(_explain_example3(sc3, h3))
    n3 = numbers["example3"]
    e3 = h3.error_max.max(axis=1)
    # "Approaches y_d with a bounded error": below its initial value at k = 60 and never far above it.
    approaches = bool(e3[60] < e3[0] and e3.max() < 10 * e3[0])
    n3["approaches_reference"] = approaches
    claims.append(_claim(
        "Example 3: after 60 iterations the UAVs approach y_d with a bounded error",
        "approach y_d, bounded error",
        f"max_t|e| {_fmt(e3[0])} (k = 0), peak {_fmt(n3['measured_peak'])} (k = {n3['measured_peak_iteration']}), "
        f"{_fmt(e3[60])} at k = 60",
        "agrees" if approaches else "not borne out",
        "" if approaches else "See 'Why Example 3 does not converge' below."))

    beyond_lines, numbers["beyond_the_paper"], beyond_figures = beyond_the_paper(
        {"example1": sc1, "example2": sc2, "example3": sc3}, out)
    report = {"claims": claims, "numbers": numbers, "figures": figures + beyond_figures}
    write_json(report, out / "report.json")
    text = _markdown(report, sc2, sc3, beyond_lines)
    atomic_write(out / "report.md", lambda fh: fh.write(text), binary=False)
    if html_available():
        write_reproduce_report(out / "report.html", report, text, {sc.name: h for sc, h in ((sc1, h1), (sc2, h2), (sc3, h3))})
    return report


def _iocp_figures(study, err_path, var_path, who, labels):
    errs = {f"delta = {d:g}": r["error"] for d, r in study["rows"].items()}
    plot_iocp_curves(errs, err_path, title=f"{labels[0]}: error of the mean of Q = {PAPER['repeats']} estimates, {who}",
                     ylabel=r"$\frac{1}{Q}\sum_q \hat g^q(t) - c(t+1)b(t)$  (eq. 5.5)")
    if var_path is not None:
        var = {f"delta = {d:g}": r["variance"] for d, r in study["rows"].items()}
        ref = {f"delta = {d:g}": np.full_like(r["variance"], r["theory_variance"]) for d, r in study["rows"].items()}
        plot_iocp_curves(var, var_path, title=f"{labels[1]}: variance of the estimates (eq. 5.6), {who}; dotted: 2chi^2/delta^2",
                         ylabel="eq. 5.6", log=True, references=ref)


def _study_numbers(study) -> dict:
    return {"chi2": study["chi2"], "iocp_true_agent1": study["true"].tolist(), "by_delta": {
        f"{d:g}": {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in r.items()}
        for d, r in study["rows"].items()}}


def _study_claims(study, who) -> list[dict]:
    rows = study["rows"]
    ds = sorted(rows)
    maes = [rows[d]["mean_abs_error"] for d in ds]
    ratios = [rows[d]["variance_ratio"] for d in ds]
    decreasing = all(a > b for a, b in zip(maes, maes[1:]))
    out = [_claim(
        f"{who}: the IOCP estimation error falls as delta grows",
        "error decreases with delta",
        "mean_t |eq. 5.5| = " + ", ".join(f"{_fmt(m)} (delta = {d:g})" for d, m in zip(ds, maes))
        + "; expected sqrt(2/pi) sqrt(2chi^2/(Q delta^2)) = "
        + ", ".join(_fmt(rows[d]["theory_mean_abs_error"]) for d in ds),
        "agrees" if decreasing else "differs")]
    # eq. 5.6 averaged over N times from Q samples each: relative sd about sqrt(2/(Q N)).
    n = len(rows[ds[0]]["variance"])
    tol = 5 * np.sqrt(2 / (PAPER["repeats"] * n))
    out.append(_claim(
        f"{who} / Theorem 3: the variance of one estimate is 2chi^2/delta^2",
        "2chi^2/delta^2", "mean_t eq. 5.6 / (2chi^2/delta^2) = " + ", ".join(f"{r:.3f} (delta = {d:g})" for d, r in zip(ds, ratios)),
        "agrees" if all(abs(r - 1) <= tol for r in ratios) else "differs",
        f"A ratio of 1 is exact; sampling tolerance 5 sd = {tol:.3f}."))
    return out


def _explain_example3(sc: Scenario, hist) -> dict:
    """Numbers behind the Example 3 result, from the library's own analysis."""
    A, b, c = sc.agents[0].matrices(1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", BadCoefficients)  # leading zeros of the numerator, harmless here
        zeros, poles, _ = ss2zpk(A[0], b[0][:, None], c[0][None, :], np.zeros((1, 1)))
    ident = hist.identification
    e0 = sc.reference[None, :] - ident.base_outputs.mean(axis=0)
    pred = np.abs(predict_errors(ident.lifted, 1.0 / ident.iocp, sc.topology.P, e0, LONG_RUN)).max(axis=(1, 2))
    below = np.flatnonzero((pred < pred[0]) & (np.arange(pred.size) > np.argmax(pred)))
    tiny = np.flatnonzero(pred < 1e-3)
    # The same learning loop run much longer: on the agents without noise, and with the scenario's noise.
    clean = MultiAgentSystem(sc.agents, sc.horizon)
    ec = run(clean, sc.problem(), supervision=False,
             options=RunOptions(iterations=LONG_RUN, analysis=False)).error_max.max(axis=1)
    noisy = paper_experiment(sc, iterations=LONG_RUN).run(stop_at_tolerance=False, analysis=False)
    en = noisy.true_error_max.max(axis=1)

    def first(mask):
        idx = np.flatnonzero(mask)
        return int(idx[0]) if idx.size else None

    after_peak = np.arange(LONG_RUN + 1) > np.argmax(ec)
    # The exact input that tracks y_d: u_d = G^{-1} y_d (lifted model, one agent).
    G = clean.lifted()[0]
    u_d = np.linalg.solve(G, sc.reference - clean.noise_free_outputs(np.zeros((1, sc.n_agents, sc.horizon)))[0, 0])
    markov = G[:, 0] / G[0, 0]
    measured = hist.error_max.max(axis=1)
    return {
        "analysis": hist.analysis.to_dict(),
        "identification_trials": hist.identification_trials,
        "measured_peak": float(measured.max()), "measured_peak_iteration": int(measured.argmax()),
        "measured_error_max_iteration_60": float(measured[60]),
        "discrete_zeros": np.real(zeros).tolist(), "discrete_poles": np.real(poles).tolist(),
        "markov_ratio_max": float(np.max(np.abs(markov))),
        "tracking_input_max_abs": float(np.max(np.abs(u_d))),
        "predicted_peak": float(pred.max()), "predicted_peak_iteration": int(pred.argmax()),
        "predicted_error_iteration_60": float(pred[60]),
        "predicted_below_initial_iteration": int(below[0]) if below.size else None,
        "predicted_below_1e-3_iteration": int(tiny[0]) if tiny.size else None,
        "long_run_iterations": LONG_RUN,
        "noise_free_run_peak": float(ec.max()), "noise_free_run_peak_iteration": int(ec.argmax()),
        "noise_free_run_below_initial_iteration": first(after_peak & (ec < ec[0])),
        "noise_free_run_below_1e-3_iteration": first(ec < 1e-3),
        "noise_free_run_final": float(ec[-1]),
        "noisy_run_final": float(en[-1]), "noisy_run_min_after_k60": float(en[60:].min()),
    }


def _markdown(report: dict, sc2: Scenario, sc3: Scenario, beyond: list[str] = ()) -> str:
    """The report as markdown; the Example 3 explanation only when its claim fails."""
    n2, n3 = report["numbers"]["example2"], report["numbers"]["example3"]
    lines = [
        "# masilc: the paper's Section 5, reproduced",
        "",
        "Generated by `masilc reproduce`. Every number below was measured in this run; the figures are beside this file.",
        "",
        "| claim of the paper | paper | measured | verdict |",
        "|---|---|---|---|",
    ]
    for c in report["claims"]:
        cells = (c["claim"], c["paper"], c["measured"], f"**{c['verdict']}**")
        lines.append("| " + " | ".join(cell.replace("|", "\\|") for cell in cells) + " |")
    lines += ["", "Notes:", ""]
    lines += [f"- {c['claim']}: {c['note']}" for c in report["claims"] if c["note"]]
    lines += [
        "",
        "## Settings the paper leaves open",
        "",
        f"- Example 2 learning run: identification with delta = {sc2.delta[0]:g} and Q = {sc2.repeats} "
        f"({n2['identification_trials']} trials); noise seed {sc2.seed}.",
        f"- Example 3: Figure 8 uses Q = {PAPER['repeats']} (as Figures 4-5); the learning run uses delta = "
        f"{sc3.delta[0]:g} and Q = {sc3.repeats}; noise seed {sc3.seed}; t in y_d is the sample index 1..20.",
        "- Figures 4, 5 and 8 come from identification runs of their own (seeds 21 and 31), one per delta.",
        "",
    ]
    if not n3["approaches_reference"]:
        lines += _why_example3(n3)
    lines += list(beyond)
    lines += [
        "## Figures",
        "",
    ]
    lines += [f"- `{f}`" for f in report["figures"]]
    lines.append("")
    return "\n".join(lines)


def _why_example3(n3: dict) -> list[str]:
    a3 = n3["analysis"]
    return [
        "## Why Example 3 does not converge",
        "",
        f"The paper's condition holds (rho = {a3['rho']:.4f} < 1) and so does the exact asymptotic condition "
        f"(rho(T) = {a3['asymptotic_rate']:.4f} < 1), but the norm of the lifted error map from the identified data is "
        f"||T||_2 = {a3['monotonic_norm']:.4g}: learning is not monotone, and masilc warns about it before the first "
        "learning trial. The reasons are in the plant:",
        "",
        f"- The zero-order-hold model of the triple integrator-like yaw dynamics has a sampling zero at "
        f"z = {min(n3['discrete_zeros']):.3f}, outside the unit circle. The exact tracking input "
        f"u_d = G^-1 y_d reaches |u_d| = {n3['tracking_input_max_abs']:.3g}: perfect tracking needs an unbounded-looking input.",
        f"- The Markov parameters grow along the horizon: |c A^k b| / |c b| reaches {n3['markov_ratio_max']:.3g}, so the "
        "off-diagonal part of T dominates its diagonal blocks I - P. The lambda-norm argument of Theorem 2 "
        "guarantees convergence only as k -> infinity; it says nothing of the transient.",
        f"- Predicted from the identified data (e_k = T^k e_0, no plant trials): the error peaks at "
        f"{n3['predicted_peak']:.3g} at iteration {n3['predicted_peak_iteration']}, is {n3['predicted_error_iteration_60']:.3g} "
        f"at iteration 60, falls below its initial value at iteration {n3['predicted_below_initial_iteration']} and below 1e-3 at "
        f"iteration {n3['predicted_below_1e-3_iteration']}.",
        f"- Measured on the simulated UAVs with noise: peak {n3['measured_peak']:.3g} at iteration "
        f"{n3['measured_peak_iteration']}, {n3['measured_error_max_iteration_60']:.3g} at iteration 60.",
        f"- Run on the simulated UAVs without noise for {n3['long_run_iterations']} iterations, the learning loop "
        f"follows that prediction: peak {n3['noise_free_run_peak']:.3g} at iteration {n3['noise_free_run_peak_iteration']}, "
        f"below the initial error at iteration {n3['noise_free_run_below_initial_iteration']}, below 1e-3 at iteration "
        f"{n3['noise_free_run_below_1e-3_iteration']}, {n3['noise_free_run_final']:.3g} at the end.",
        f"- With the noise of the example (std 0.02), every trial's noise enters xi and is amplified by the same "
        f"transient: after {n3['long_run_iterations']} iterations the noise-free part of the error is still "
        f"{n3['noisy_run_final']:.3g} (lowest after iteration 60: {n3['noisy_run_min_after_k60']:.3g}). The bound of "
        "Theorem 4 is finite but astronomically large here.",
        "",
        "A faithful implementation of the law (4.16) on the model (5.10) as printed therefore does not give "
        "Figures 9-10, and the paper reports no setting that would change this. The example has not been tuned "
        "to match them. Where the plant's lifted matrix is this far from its diagonal, laws that use the "
        "whole identified matrix (the columns masilc keeps in IdentificationResult.lifted) are the natural "
        "next step; they are not part of the paper's method and not used here.",
        "",
    ]
