"""The text of ``masilc check --predict``: a law's analysis and forecast on the identified model.

For the law ``auto`` it says what was chosen and why, family by family
(:func:`~masilc.tuning.recommendation.recommend`); then the rates of the
learning operator T (eq. 3.19: ρ(T) and ‖T‖₂, :func:`~masilc.analysis.convergence.analyze`),
the noise-free forecast of max|e| (:func:`~masilc.analysis.forecast.forecast`)
and, when the identification estimated measurement noise, the Monte Carlo
forecast of the true error (:func:`~masilc.analysis.noise_forecast.noisy_forecast`).
No plant trial is spent.
"""

from __future__ import annotations

import numpy as np

from masilc.analysis.convergence import analyze, periodic_rate
from masilc.analysis.forecast import BLOW_UP, forecast
from masilc.analysis.noise_forecast import noisy_forecast
from masilc.identification.diagnostics import estimated_noise
from masilc.tuning.noise_choice import SEQUENCES, is_measurement_noise

__all__ = ["prediction_lines"]


def prediction_lines(law, problem, model, iterations: int, *, safeguards=None, tolerance: float | None = None) -> list[str]:
    """What ``masilc check --predict`` prints for ``law``: the analysis, the forecast and, for
    ``auto``, what it chose and why, in numbers.

    Parameters
    ----------
    law : Law
    problem : ILCProblem
    model : IdentificationResult
    iterations : int
        K.
    safeguards : Safeguards, optional
    tolerance : float, optional
    """
    lines = []
    state = law.init(problem, model, safeguards=safeguards)
    rec = getattr(state, "recommendation", None)
    if rec is not None:
        lines.append(f"  law auto chose {state.law.describe()}")
        lines.append(f"  because: {rec.reason}")
        for fam in rec.families:
            best = fam.fastest
            limit = "none" if fam.monotone_limit is None else f"{fam.monotone_limit:.4g}"
            if best is None:
                lines.append(f"    {fam.family}: largest monotone {fam.parameter} {limit}; no candidate predicted safe")
            else:
                trials = "-" if best.trials is None else str(best.trials)
                norm = "" if best.norm is None else f", ||T||_2 = {best.norm:.4g}"
                lines.append(f"    {fam.family}: largest monotone {fam.parameter} {limit}; fastest safe "
                             f"{fam.parameter} = {best.value:.4g}: {trials} trials, max|e| {best.forecast.final:.4g} "
                             f"at k = {iterations}, peak {best.forecast.peak:.4g}, max|u| "
                             f"{float(best.forecast.input_max.max()):.4g}{norm}")
        for note in rec.notes:
            lines.append(f"    note: {note}")
        law, state = state.law, state.state
    else:
        lines.append(f"  law: {law.describe()}")
    op = law.analysis_operator(state, 0)
    lifted = getattr(model, "lifted", None)
    notes = ()
    if op is not None and lifted is not None:
        a = analyze(problem.topology, lifted, op, warn=False)
        lines.append(f"  asymptotic rate rho(T) = {a.asymptotic_rate:.4f} "
                     f"({'converges' if a.converges else 'does not converge'})")
        lines.append(f"  ||T||_2 = {a.monotonic_norm:.4g} ({'monotone' if a.monotone else 'not monotone'})")
        notes = a.warnings
    elif op is None and lifted is not None and hasattr(law, "period_steps"):   # a periodic schedule (polynomial)
        steps = law.period_steps(state)
        rate = periodic_rate(lifted, steps, problem.topology.P)
        lines.append(f"  periodic schedule of {len(steps)} trials: rate rho(Phi)^(1/{len(steps)}) = {rate:.4f} per trial "
                     f"({'converges' if rate < 1 else 'does not converge'})")
    elif op is None:
        lines.append("  (nonlinear law: no single T; forecast by running the law on the identified model)")
    if lifted is not None:
        f = forecast(law, problem, model, iterations, safeguards=safeguards, state=state)
        pred = f.error_max
        stop = f.blown_up_at
        if stop is None:
            lines.append(f"  max |e|: {pred[0]:.4g} at k = 0, peak {f.peak:.4g} at k = {int(np.argmax(pred))}, "
                         f"{pred[-1]:.4g} at k = {iterations}; max |u| {float(f.input_max.max()):.4g}")
        else:
            umax = f.input_max[np.isfinite(f.input_max)]
            lines.append(f"  max |e|: {pred[0]:.4g} at k = 0, {pred[stop]:.4g} at k = {stop}: more than "
                         f"{BLOW_UP:g} x the initial error (the forecast stops there); "
                         f"max |u| {float(umax.max()) if umax.size else float('inf'):.4g} by then")
        if tolerance is not None:
            k = f.trials_to(tolerance)
            lines.append(f"  predicted learning trials to max |e| <= {tolerance:g}: "
                         + (str(k) if k is not None else f"not within {iterations}"))
        lines.extend(_noise_lines(law, problem, model, iterations, safeguards))
    for note in notes:
        lines.append(f"  warning: {note}")
    return lines


def _noise_lines(law, problem, model, iterations, safeguards) -> list[str]:
    """Under the measurement noise the identification estimated: the Monte Carlo forecast of the true error."""
    chi = estimated_noise(model)
    if not is_measurement_noise(chi, problem, model):
        return []
    f = noisy_forecast(law, problem, model, iterations, chi, sequences=SEQUENCES, safeguards=safeguards)
    return [f"  under the estimated measurement noise (std {chi:.3g}, {SEQUENCES} simulated sequences): true max |e| "
            f"{f.final:.4g} +- {f.final_spread:.2g} at k = {iterations}, peak {f.peak_ratio:.4g} x the initial"
            + ("" if f.never_above_initial else " (rises above the initial error)")]
