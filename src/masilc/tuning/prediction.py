"""The text of ``masilc check --predict``: a law's analysis and its forecast, as a band, on the identified model.

For the law ``auto`` it says what was chosen and why, family by family
(:func:`~masilc.tuning.recommendation.recommend`); then the rates of the
learning operator T (eq. 3.19: ρ(T) and ‖T‖₂, :func:`~masilc.analysis.convergence.analyze`)
and the forecast of the true max|e|.

The forecast is a band, not a point.  Given a ``plant`` (check simulates
the scenario's), the law's first learning step is run on it as the
validation trial, as the law ``auto`` does in a run, and a few probe
trials are run along the straight path from u_0 to where the run on the
model ends (:func:`~masilc.analysis.probe.probe_path`; more where the runs end beyond them).  Two
stand-in plants are fitted on those trials: the model corrected along the
probed path (:class:`~masilc.analysis.surrogate.SurrogatePlant`) and the
model behind a static input map (:class:`~masilc.analysis.input_map.InputMapPlant`);
the validation trial chooses between them agent by agent
(:func:`~masilc.analysis.probe.make_stand_in`).  The run, law and supervision as ``masilc run``
makes it, is then repeated on :data:`BAND_PLANTS` stand-ins drawn within
what the trials measured (:func:`~masilc.tuning.path_band.path_band`): G_j within the
identification's standard error (Theorem 3), the gain within the
stand-in's own error at trials it was not fitted on, the probed outputs
within their noise and the measurement noise the identification
estimated; the median and the 10–90 % band of the final true max|e| are
given, with every plant trial the forecast spent.  A band that rests on
inputs the probes did not reach on a plant that bent along the probed
path, or on a stand-in that misses its left-out trials, is said not to be
trusted.  Without a plant the band is over linear plants
G_j = f_j·Ĝ_j + E_j drawn within the model error
(:mod:`masilc.identification.model_error`, :func:`forecast_band`) with
f_j = f̂_j + ε'_j z (z standard normal, f̂_j the gain by which the
validation trial's measured change followed the predicted one, ε'_j the
relative error left beyond it; f̂_j = 1 and ε'_j = ε_j without a fitted
gain).  The forecast on the model alone (no noise, no model error) is
printed beside the band for reference.
"""

from __future__ import annotations

import time

import numpy as np

from masilc.analysis.convergence import analyze, periodic_rate
from masilc.analysis.forecast import BLOW_UP, forecast, model_base_output
from masilc.analysis.noise_forecast import noisy_forecast
from masilc.analysis.probe import PROBE_KNOTS, PROBE_MARGIN, StandIn, extend_probe, make_stand_in, probe_path
from masilc.analysis.surrogate import SurrogatePlant
from masilc.identification.model_error import identification_error, validation_error
from masilc.system.plant import run_trials
from masilc.tuning.noise_choice import is_measurement_noise
from masilc.tuning.path_band import BAND_PLANTS, Band, PreparedLaw, Run, law_run, path_band

__all__ = ["prediction_lines", "forecast_band", "PROBE_TRIALS", "STRAIGHT", "TRUST_SPREAD"]

#: Probe trials at most by default (``check --probes``): the knots, then each further one where the forecast
#: on the probed stand-in ends beyond the probed range.
PROBE_TRIALS = 4
#: Along a path whose every segment's measured change is the model's within this fraction
#: (:meth:`~masilc.analysis.probe.PathProbe.gains`), the plant is taken to continue as the model beyond the probed inputs.
STRAIGHT = 0.1
#: A stand-in that misses a trial it was not fitted on by more than this fraction of the trial's change
#: (:attr:`StandIn.spread`) gives a band that is not to be trusted.
TRUST_SPREAD = 0.3

def forecast_band(law, problem, model, iterations: int, error, *, safeguards=None, seed: int = 0,
                  plants: int = BAND_PLANTS, budget_seconds: float = 3.0, stand_in: "StandIn | None" = None,
                  runner=None) -> Band:
    """The law run on plants drawn within ``error`` under its noise (see the module doc).

    With a ``stand_in`` or a ``runner`` the plants are stand-ins fitted on
    probe trials (:func:`~masilc.tuning.path_band.path_band`), run by ``runner`` (law and supervision,
    as a run) or by the law alone; without either, the linear plants
    G_j = f_j·Ĝ_j + E_j run by the law alone.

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
    stand_in : StandIn, optional
    runner : callable, optional
        ``runner(plant, law) -> History`` (see :func:`~masilc.tuning.path_band.path_band`).

    Returns
    -------
    Band
    """
    if stand_in is not None or runner is not None:
        return path_band(law, problem, model, iterations, error, stand_in, runner=runner, safeguards=safeguards,
                         seed=seed, plants=plants, budget_seconds=budget_seconds)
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
    """The first learning step run on ``plant`` as a validation trial: (state after it, ModelError, (u_1, y_1))."""
    u0 = np.asarray(problem.u0, dtype=float)
    y0 = model_base_output(model)
    P = problem.topology.P
    ref = problem.reference[None, :]
    u1, state = law.step(state, 0, u0, y0, P @ (ref - y0))
    y1 = run_trials(plant, np.asarray(u1, dtype=float)[None])[0]
    if hasattr(state, "decisions"):      # the law auto validates itself (and may choose again)
        _, state = law.step(state, 1, u1, y1, P @ (ref - y1))
        rec = state.recommendation
        return state, rec.model_error, (np.asarray(u1, dtype=float), y1)
    error = validation_error(model, u0, y0, u1, y1, base=identification_error(model), trial=1)
    return state, error, (np.asarray(u1, dtype=float), y1)


def prediction_lines(law, problem, model, iterations: int, *, safeguards=None, tolerance: float | None = None,
                     plant=None, runner=None, probes: int = PROBE_TRIALS) -> list[str]:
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
        A (simulated) plant for the validation trial (the law's first step, one trial) and the
        probe trials along the path (:func:`~masilc.analysis.probe.probe_path`, at most ``probes``); every one is counted
        in the text.
    runner : callable, optional
        ``runner(plant, law) -> History``: ``law`` run on ``plant`` from ``model`` for K iterations
        with the run's supervision and limits (the CLI's runs through :mod:`masilc.experiment`);
        without one the forecast runs the law alone.
    probes : int
        Probe trials at most (0: none; the band is then on linear plants drawn within the model error).
    """
    lines = []
    K = iterations
    run_law, run_problem, run_model = law, problem, model
    state = initial = law.init(problem, model, safeguards=safeguards)
    lifted = None if model is None else model.lifted
    error = identification_error(model) if lifted is not None else None
    spent, trial = 0, None
    if plant is not None and lifted is not None:
        state, error, trial = _validation(law, state, problem, model, plant, safeguards)
        spent += 1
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
        if plant is not None:
            band_lines, probed = _path_forecast(PreparedLaw(run_law, run_problem, run_model, safeguards,
                                                            state=initial), run_problem, run_model, K, error,
                                                plant, runner, safeguards, trial, probes)
            spent += probed
            lines.extend(band_lines)
        else:
            band = forecast_band(law, problem, model, iterations, error, safeguards=safeguards)
            lines.extend(_band_lines(band, K, error, "plants drawn within the model error"))
        f = forecast(law, problem, model, iterations, safeguards=safeguards, state=state)
        pred = f.error_max
        stop = f.blown_up_at
        if stop is None:
            lines.append(f"  on the model alone (no noise, no model error): max |e| {pred[0]:.4g} "
                         f"at k = 0, peak {f.peak:.4g} at k = {int(np.argmax(pred)) + K - iterations}, {pred[-1]:.4g} "
                         f"at k = {K}; max |u| {float(f.input_max.max()):.4g}")
        else:
            umax = f.input_max[np.isfinite(f.input_max)]
            lines.append(f"  on the model alone (no noise, no model error): max |e| {pred[0]:.4g} "
                         f"at k = 0, {pred[stop]:.4g} at k = {stop}: more than {BLOW_UP:g} x the initial error (the "
                         f"forecast stops there); max |u| {float(umax.max()) if umax.size else float('inf'):.4g} by then")
        if tolerance is not None:
            k = f.trials_to(tolerance)
            lines.append(f"  predicted learning trials to max |e| <= {tolerance:g} on the model alone: "
                         + (str(k) if k is not None else f"not within {iterations}"))
        if plant is not None:
            lines.append(f"  plant trials the forecast spent beyond the identification: {spent} "
                         f"(1 validation, {spent - 1} along the path)")
    for note in notes:
        lines.append(f"  warning: {note}")
    return lines


def _band_lines(band: Band, K: int, error, made_of: str, doubt=()) -> list[str]:
    """The band in words: median, 10-90 %, the peak and how many runs stopped or blew up; with reasons to
    ``doubt`` it, the band is said not to be trusted and why, its figures given only as what the stand-ins gave."""
    where = "" if error.validation is None else f", validated at trial {error.validated_at}"
    blown = int(np.sum(~np.isfinite(band.finals)))
    if blown > 0.1 * band.plants:
        return [f"  forecast of the true max |e| at k = {K}: {blown} of {band.plants} {made_of} blow up (past "
                f"{BLOW_UP:g} x the initial error) ({error.describe()}{where})"]
    if doubt:
        out = [f"  forecast of the true max |e| at k = {K}: not to be trusted: {'; '.join(doubt)}; the runs on "
               f"{band.plants} {made_of} end at median {band.median:.4g}, 10-90 % [{band.low:.4g}, "
               f"{band.high:.4g}] ({error.describe()}{where})"]
    else:
        out = [f"  forecast of the true max |e| at k = {K}: median {band.median:.4g}, 10-90 % band "
               f"[{band.low:.4g}, {band.high:.4g}] over {band.plants} {made_of} ({error.describe()}{where})"]
    tail = f"; {blown} of them blow up" if blown else ""
    if band.stops:
        reasons = sorted(set(band.stops))
        tail += f"; {len(band.stops)} of them stop before k = {K} ({', '.join(reasons)})"
    out.append(f"    peak over the learning: at most {float(np.percentile(band.peaks, 90)):.4g} x the "
               f"initial in 90 % of them" + tail)
    return out


def _path_forecast(law, problem, model, K: int, error, plant, runner, safeguards, trial,
                   probes: int = PROBE_TRIALS) -> tuple[list[str], int]:
    """The band on stand-ins fitted on probe trials along the path the run takes: (lines, probe trials spent).

    1. The run on the model alone (noise-free, the stand-in without knots) gives where it ends, u_K.
    2. Trials at u_0 + s D, D = u_K − u_0, at s = :data:`~masilc.analysis.probe.PROBE_KNOTS` (within the input limit).
    3. The stand-ins fitted on them (:func:`~masilc.analysis.probe.make_stand_in`, judged by the validation
       ``trial``) and the run on them; where its inputs go beyond 1 / :data:`~masilc.analysis.probe.PROBE_MARGIN`
       of what was probed (:meth:`~masilc.analysis.probe.StandIn.covers`), one more trial that factor past
       them, while ``probes`` trials in all allow.
    4. The band (:func:`~masilc.tuning.path_band.path_band`) on stand-ins drawn within what the trials measured.

    The band is declared not to be trusted (:func:`_band_lines`) when the runs on the stand-in still end
    beyond the probed inputs on a path along which the plant departed from the model (a segment's measured
    change off the model's by more than :data:`STRAIGHT`; on a straight path the stand-in continues it as
    the model, and says so), when the stand-in's own error at trials it did not fit exceeds
    :data:`TRUST_SPREAD`, or, with ``probes = 0``, when the plant is nonlinear.
    """
    prepared = law if isinstance(law, PreparedLaw) else PreparedLaw(law, problem, model, safeguards)
    G = np.asarray(model.lifted, dtype=float)
    u0 = np.broadcast_to(np.asarray(problem.u0, dtype=float), G.shape[:2])
    chi = error.noise_std if is_measurement_noise(error.noise_std, problem, model) else 0.0
    chi = float(chi or 0.0)

    def run_on(stand_in) -> Run:
        if runner is not None:
            return Run.of(runner(stand_in, prepared))
        return law_run(prepared, problem, model, stand_in, K, safeguards=safeguards)

    alone = run_on(SurrogatePlant(G, model_base_output(model), u0))
    limit = None if safeguards is None else safeguards.input_limit
    knots = PROBE_KNOTS if probes >= len(PROBE_KNOTS) else PROBE_KNOTS[len(PROBE_KNOTS) - probes:]
    probe = probe_path(plant, problem, alone.inputs[-1], knots=knots, input_limit=limit) if probes > 0 else None
    lines = []
    supervised = "law and supervision, as the run" if runner is not None else "the law alone"
    lines.append(f"  the run on the model ({supervised}; no noise, no model error): max |e| "
                 f"{float(alone.true_error_max[0].max()):.4g} at k = 0, {alone.finals:.4g} at k = "
                 f"{alone.true_error_max.shape[0] - 1}"
                 + ("" if alone.stop_reason in ("completed", "tolerance") else f", stopped: {alone.stop_reason}"))
    if probe is None:
        band = path_band(law, problem, model, K, error, None, runner=runner, safeguards=safeguards, prepared=prepared)
        if probes == 0:
            made = f"plants drawn within the model error ({supervised}; no probe trial: --probes 0)"
            doubt = ([] if getattr(plant, "linear", True) else
                     ["the agents are nonlinear and no probe trial measured them beyond the validation trial"])
        else:
            made = f"plants drawn within the model error ({supervised}; the run does not move the input: no path)"
            doubt = []
        return lines + _band_lines(band, K, error, made, doubt), 0
    stand_in = make_stand_in(model, probe, trial, chi)
    need = stand_in.covers(run_on(stand_in.plant(model)).inputs)
    while need * PROBE_MARGIN > 1.0 and probe.trials < probes and probe.knots[-1] < probe.reach:
        probe = extend_probe(probe, plant, probe.knots[-1] * need * PROBE_MARGIN)
        stand_in = make_stand_in(model, probe, trial, chi)
        need = stand_in.covers(run_on(stand_in.plant(model)).inputs)
    band = path_band(law, problem, model, K, error, stand_in, runner=runner, safeguards=safeguards, prepared=prepared)
    doubt = []
    bend = float(np.max(np.abs(probe.gains(model) - 1.0)))
    if need > 1.0 and bend > STRAIGHT:
        doubt.append(f"the runs end beyond the probed inputs ({need:.3g} x the reach of the {probe.trials} probe "
                     f"trials" + (", the input limit's reach" if probe.knots[-1] >= probe.reach else
                                  f"; --probes {probe.trials} spent") + f"), where the plant departs from the "
                     f"model by {bend:.3g} of its change")
    if float(np.max(stand_in.spread)) > TRUST_SPREAD:
        doubt.append(f"the stand-in misses trials it was not fitted on by {float(np.max(stand_in.spread)):.3g} of "
                     f"their change (more than {TRUST_SPREAD:g})")
    lines.extend(_band_lines(band, K, error, f"plants fitted on the probe trials ({supervised})", doubt))
    lines.extend(_stand_in_lines(stand_in, model, band))
    if need > 1.0 and bend <= STRAIGHT:
        lines.append(f"      assumed: the runs end beyond the probed inputs ({need:.3g} x their reach), where the "
                     f"stand-in continues as the model: every probed segment's change was the model's within "
                     f"{bend:.3g}")
    return lines, probe.trials


def _stand_in_lines(stand_in: StandIn, model, band: Band) -> list[str]:
    """What the band's plants are made of, in numbers."""
    probe = stand_in.probe
    gains = probe.gains(model)
    segs = ", ".join(f"{lo:.3g}-{hi:.3g}" if abs(hi - lo) > 5e-4 * max(abs(hi), 1e-300) else f"{lo:.3g}"
                     for lo, hi in zip(gains.min(axis=1), gains.max(axis=1)))
    knots = ", ".join(f"{k:.3g}" for k in probe.knots)
    out = [f"    made of: {probe.trials} probe trial{'' if probe.trials == 1 else 's'} at s = {knots} of the step from u0 to where the run on the "
           f"model ends (the measured change over the model's, segment by segment, over the agents: {segs})"]

    def agents(js):
        return "agent" + ("s " if len(js) > 1 else " ") + ", ".join(str(j + 1) for j in js)

    judged = np.isfinite(stand_in.misfit[0])
    parts = []
    for chosen, what in ((True, "the model behind a static input map fitted on them"),
                         (False, "the model corrected along the probed path")):
        js = np.flatnonzero(stand_in.uses_map == chosen)
        if not js.size:
            continue
        seen = js[judged[js]]
        mine, other = (1, 0) if chosen else (0, 1)
        pairs = ", ".join(f"{stand_in.misfit[mine][j]:.3g} against {stand_in.misfit[other][j]:.3g}" for j in seen)
        why = (f"error at the validation trial over its change {pairs} for the other class"
               if 0 < seen.size <= 4 else
               f"error at the validation trial over its change up to {float(stand_in.misfit[mine][seen].max()):.3g}, "
               f"each below the other class's" if seen.size else "")
        if seen.size < js.size:
            rest = "not moved by the validation trial" if np.isfinite(stand_in.misfit).any() else "no validation trial"
            why += ("; " if why else "") + f"{agents(js[~judged[js]])}: {rest}, the better class over the others"
        parts.append(f"{agents(js)}: {what} ({why})")
    out.append("      " + "; ".join(parts))
    out.append(f"      drawn: the gain within the stand-in's error beyond the noise (up to "
               f"{float(np.max(stand_in.spread)):.3g} relative: the larger of its error at the validation trial and "
               f"at a probe trial left out of its fit), G within the identification's standard error, the probed "
               f"outputs within their noise, noise std {band.noise_std:.3g}; beyond s = {probe.knots[-1]:.3g} the "
               "path's slope between held and its last change continued")
    return out
