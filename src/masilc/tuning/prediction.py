"""The text of ``masilc check --predict``: a law's analysis and its forecast, as a band, on the identified model.

For the law ``auto`` it says what was chosen and why, family by family
(:func:`~masilc.tuning.recommendation.recommend`); then the rates of the
learning operator T (eq. 3.19: ρ(T) and ‖T‖₂, :func:`~masilc.analysis.convergence.analyze`)
and the forecast of the true max|e|.

The forecast is a band, not a point: the law is run (:func:`forecast_band`)
on :data:`BAND_PLANTS` plants drawn within the model error
(:mod:`masilc.identification.model_error`) and under the measurement
noise the identification estimated
(:func:`~masilc.analysis.noise_forecast.noisy_forecast`), each plant
G_j = f_j·Ĝ_j + E_j with f_j = f̂_j + ε'_j z (z standard normal, f̂_j the
gain by which the validation trial's measured change followed the
predicted one, ε'_j the relative error left beyond it; f̂_j = 1 and
ε'_j = ε_j without a fitted gain) and entries E_j(t, s) of the
identification's standard error, and the median and the 10–90 % band of the final true
max|e| are given.  Given a ``plant`` (check simulates the scenario's), the
law's first learning step is run on it as the validation trial, as the law
``auto`` does in a run; the forecast on the model alone (no noise, no
model error) is printed beside the band for reference.
"""

from __future__ import annotations

import time

import numpy as np

from masilc.analysis.convergence import analyze, periodic_rate
from masilc.analysis.forecast import BLOW_UP, forecast, model_base_output
from masilc.analysis.noise_forecast import noisy_forecast
from masilc.identification.model_error import identification_error, validation_error
from masilc.system.plant import run_trials
from masilc.tuning.noise_choice import is_measurement_noise

__all__ = ["prediction_lines", "forecast_band", "Band", "BAND_PLANTS"]

#: Plants drawn for the band (fewer when a law's forecast is slow: at least 5, about 3 s in all).
BAND_PLANTS = 20


class Band:
    """The final true max|e| over the drawn plants: ``finals`` ``(S,)``, ``peaks`` ``(S,)`` (peak / initial)."""

    def __init__(self, finals, peaks, plants: int, noise_std: float):
        self.finals = np.asarray(finals, dtype=float)
        self.peaks = np.asarray(peaks, dtype=float)
        self.plants, self.noise_std = plants, noise_std

    @property
    def median(self) -> float:
        return float(np.median(self.finals))

    @property
    def low(self) -> float:
        """10th percentile."""
        return float(np.percentile(self.finals, 10))

    @property
    def high(self) -> float:
        """90th percentile."""
        return float(np.percentile(self.finals, 90))

    def to_dict(self) -> dict:
        return {"median": self.median, "p10": self.low, "p90": self.high, "plants": self.plants,
                "noise_std": self.noise_std, "peak_p90": float(np.percentile(self.peaks, 90))}


def forecast_band(law, problem, model, iterations: int, error, *, safeguards=None, seed: int = 0,
                  plants: int = BAND_PLANTS, budget_seconds: float = 3.0) -> Band:
    """The law run on plants drawn within ``error`` under its noise (see the module doc).

    Parameters
    ----------
    law : Law
    problem : ILCProblem
    model : IdentificationResult
        Needs ``lifted``.
    iterations : int
        K.
    error : ModelError
    safeguards : Safeguards, optional
    seed : int
        Of the drawn plants, gain factors and noise.
    plants : int
        S, at most; fewer (at least 5) if the first one took more than ``budget_seconds`` / S.
    budget_seconds : float

    Returns
    -------
    Band
    """
    chi = error.noise_std if is_measurement_noise(error.noise_std, problem, model) else 0.0
    eps = np.zeros(problem.n_agents) if error.validation is None else np.asarray(error.validation, dtype=float)
    if error.gain is not None:   # centred on the gain the validation measured, spread by what is left beyond it
        centre, width = np.asarray(error.gain, dtype=float), np.asarray(error.gain_spread, dtype=float)
    else:
        centre, width = np.ones_like(eps), eps
    rng = np.random.default_rng(seed)
    finals, peaks = [], []
    started = time.perf_counter()
    S = int(plants)
    i = 0
    while i < S:
        factors = np.maximum(centre + width * rng.standard_normal(eps.shape), 0.05)[None]
        f = noisy_forecast(law, problem, model, iterations, chi or 0.0, sequences=1, seed=seed + 1 + i,
                           safeguards=safeguards, model_error=error.sigma, gain_factors=factors)
        finals.append(f.error_max[0, -1])
        peaks.append(f.peak_ratio)
        if i == 0:
            took = time.perf_counter() - started
            S = max(min(S, int(budget_seconds / max(took, 1e-9))), min(5, S))
        i += 1
    return Band(finals, peaks, len(finals), float(chi or 0.0))


def _validation(law, state, problem, model, plant, safeguards):
    """The first learning step run on ``plant`` as a validation trial: (state after it, ModelError)."""
    u0 = np.asarray(problem.u0, dtype=float)
    y0 = model_base_output(model)
    P = problem.topology.P
    ref = problem.reference[None, :]
    u1, state = law.step(state, 0, u0, y0, P @ (ref - y0))
    y1 = run_trials(plant, np.asarray(u1, dtype=float)[None])[0]
    if hasattr(state, "decisions"):      # the law auto validates itself (and may choose again)
        _, state = law.step(state, 1, u1, y1, P @ (ref - y1))
        rec = state.recommendation
        return state, rec.model_error
    return state, validation_error(model, u0, y0, u1, y1, base=identification_error(model), trial=1)


def prediction_lines(law, problem, model, iterations: int, *, safeguards=None, tolerance: float | None = None,
                     plant=None) -> list[str]:
    """What ``masilc check --predict`` prints for ``law``: the analysis, the forecast band and, for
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
    plant : Plant, optional
        A (simulated) plant for the validation trial (the law's first step); one trial is run on it.
    """
    lines = []
    K = iterations
    state = law.init(problem, model, safeguards=safeguards)
    lifted = None if model is None else model.lifted
    error = identification_error(model) if lifted is not None else None
    if plant is not None and lifted is not None:
        state, error = _validation(law, state, problem, model, plant, safeguards)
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
        planned = getattr(state, "planned", None)
        law, state = state.law, state.state
        if planned is not None:    # chosen again after the validation trial: forecast from there
            problem, model = planned
            iterations = iterations - 1
    else:
        lines.append(f"  law: {law.describe()}")
    op = law.analysis_operator(state, 0)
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
        band = forecast_band(law, problem, model, iterations, error, safeguards=safeguards)
        where = "" if error.validation is None else f", validated at trial {error.validated_at}"
        blown = int(np.sum(~np.isfinite(band.finals)))
        if blown > 0.1 * band.plants:
            lines.append(f"  forecast of the true max |e| at k = {K}: {blown} of {band.plants} plants drawn within the "
                         f"model error blow up (past {BLOW_UP:g} x the initial error) ({error.describe()}{where})")
        else:
            lines.append(f"  forecast of the true max |e| at k = {K}: median {band.median:.4g}, 10-90 % band "
                         f"[{band.low:.4g}, {band.high:.4g}] over {band.plants} plants drawn within the model error "
                         f"({error.describe()}{where})")
            lines.append(f"    peak over the learning: at most {float(np.percentile(band.peaks, 90)):.4g} x the "
                         f"initial in 90 % of them" + (f"; {blown} of them blow up" if blown else ""))
        f = forecast(law, problem, model, iterations, safeguards=safeguards, state=state)
        pred = f.error_max
        stop = f.blown_up_at
        if stop is None:
            lines.append(f"  on the model alone (no noise, no model error): max |e| {pred[0]:.4g} at k = 0, peak "
                         f"{f.peak:.4g} at k = {int(np.argmax(pred)) + K - iterations}, {pred[-1]:.4g} at k = {K}; max |u| "
                         f"{float(f.input_max.max()):.4g}")
        else:
            umax = f.input_max[np.isfinite(f.input_max)]
            lines.append(f"  on the model alone (no noise, no model error): max |e| {pred[0]:.4g} at k = 0, "
                         f"{pred[stop]:.4g} at k = {stop}: more than {BLOW_UP:g} x the initial error (the forecast "
                         f"stops there); max |u| {float(umax.max()) if umax.size else float('inf'):.4g} by then")
        if tolerance is not None:
            k = f.trials_to(tolerance)
            lines.append(f"  predicted learning trials to max |e| <= {tolerance:g} on the model alone: "
                         + (str(k) if k is not None else f"not within {iterations}"))
    for note in notes:
        lines.append(f"  warning: {note}")
    return lines
