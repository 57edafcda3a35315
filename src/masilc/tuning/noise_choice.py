"""The noise-aware part of the choice of ``auto``: what to wrap the chosen law in when the data are noisy.

When the identification estimates measurement noise χ̂ > 0 (Theorem 3,
or the noise rows of a probe), :func:`noise_aware` takes the law that
:func:`~masilc.tuning.recommendation.recommend` chose on the noise-free forecast
and scores a few variants of it on the identified model *with* simulated
noise of std χ̂ and a plant drawn within the model's standard error
(:func:`~masilc.analysis.noise_forecast.noisy_forecast`, a few seeded
sequences, no plant trial):

* the law as chosen (projected onto the input limit when there is one),
  and the other laws it is given (the fastest safe law of every family);
* gated (:class:`~masilc.laws.gated.GatedLaw`): each agent holds its input
  while its ξ_j is indistinguishable from noise;
* gated, with a decreasing gain γ_k = γ/(1 + k/k0) (k0: the predicted
  trials to come within a factor 2 of the predicted final error), the
  stochastic-ILC schedule;
* gated, with iterate averaging (:class:`~masilc.laws.averaged.AveragedLaw`)
  from the start s that minimises the predicted final error
  mean_{k>=s} d_k + q·χ̂/√(K − s) (:func:`averaging_start`; d_k the
  noise-free forecast, q ≈ √(2 ln 2MN) the expected largest of MN
  standard normal samples).

Every law is first scored gated and averaged; the best of them is then
also scored as it is, gated, and gated with a decreasing gain.  A variant
is acceptable when its true max|e| never rises above the initial one by
more than q·χ̂ in any sequence (a rise the measurements, whose largest
noise sample is about q·χ̂, cannot tell from noise).  The acceptable
variant with the smallest mean true max|e| after K iterations is chosen,
except that among those within a factor :data:`CLOSE` of it the one with
the lowest peak is preferred (if none is acceptable, the one with the
smallest peak).  Every number is in the returned notes.

A noise std at the rounding level of the outputs (at most
:data:`ROUNDING` ·√ε times max(|y_d|, |ŷ_0|), what a least-squares
residual leaves on noise-free data) is not measurement noise: the law is
then kept as chosen.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from masilc.analysis.forecast import forecast, model_base_output
from masilc.analysis.noise_forecast import NoisyForecast, model_standard_error, noisy_forecast
from masilc.errors import MasilcError
from masilc.laws.averaged import AveragedLaw
from masilc.laws.base import Law, Schedule
from masilc.laws.constrained import ConstrainedLaw, respects_limit
from masilc.laws.gated import GatedLaw

__all__ = ["NoiseChoice", "noise_aware", "is_measurement_noise", "averaging_start", "decreasing_gain", "tracking",
           "SEQUENCES"]

#: Noise sequences per variant in the Monte Carlo scoring.
SEQUENCES = 3
#: A noise std below ROUNDING·√ε times the output scale is rounding, not noise.
ROUNDING = 100.0


def is_measurement_noise(noise_std, problem, model) -> bool:
    """Whether χ̂ is above the rounding level of the outputs (see the module doc)."""
    if noise_std is None or not noise_std > 0:
        return False
    scale = max(float(np.abs(problem.reference).max()), float(np.abs(model_base_output(model)).max()), 1e-300)
    return bool(noise_std > ROUNDING * np.sqrt(np.finfo(float).eps) * scale)


@dataclass(frozen=True)
class NoiseChoice:
    """What :func:`noise_aware` chose and the Monte Carlo forecasts behind it.

    Attributes
    ----------
    law : Law
        The variant chosen.
    label : str
        Its name in ``variants``.
    variants : tuple of (str, Law, NoisyForecast)
    notes : tuple of str
    """

    law: Law
    label: str
    variants: tuple
    notes: tuple

    def to_dict(self) -> dict:
        return {"chosen": self.label, "variants": [dict(label=lab, **f.to_dict()) for lab, _, f in self.variants]}


def averaging_start(error_max, noise_std: float, samples: int) -> int:
    """The first averaged iterate s minimising mean_{k=s..K} d_k + q χ̂ / √(K − s) (see the module doc).

    Parameters
    ----------
    error_max : array_like, shape (K+1,)
        d_k, the noise-free forecast of max|e| (finite).
    noise_std : float
        χ̂.
    samples : int
        M·N, the samples whose largest error counts.

    Returns
    -------
    int
        s in 0..K−1 (0 when K = 0).
    """
    d = np.asarray(error_max, dtype=float)
    K = d.size - 1
    if K < 1 or not np.all(np.isfinite(d)):
        return max(K - 1, 0) if K >= 1 else 0
    q = np.sqrt(2.0 * np.log(2.0 * max(samples, 1)))
    s = np.arange(K)
    tail = np.cumsum(d[::-1])[::-1]  # tail[s] = Σ_{k>=s} d_k
    predicted = tail[s] / (K + 1 - s) + q * noise_std / np.sqrt(K - s)
    return int(s[np.argmin(predicted)])


def decreasing_gain(law: Law, error_max, iterations: int) -> Law | None:
    """``law`` with γ_k = γ/(1 + k/k0), k0 = first k with d_k <= 2 d_K (at least 5); None if it has no gain."""
    d = np.asarray(error_max, dtype=float)
    hit = np.flatnonzero(d <= 2.0 * max(float(d[-1]), 0.0))
    sched = Schedule("decreasing", k0=float(max(5, int(hit[0]) if hit.size else iterations)), power=1.0)
    if isinstance(getattr(law, "schedule", None), Schedule):
        return dataclasses.replace(law, schedule=sched)
    base = getattr(law, "base", None)
    if isinstance(base, Law):
        inner = decreasing_gain(base, d, iterations)
        return None if inner is None else dataclasses.replace(law, base=inner)
    return None


def tracking(law: Law) -> Law:
    """``law`` without what assumes a plant that stays: iterate averaging removed, decreasing gains made constant.

    Both average the trials' noise over many trials, which is right for a
    plant that is the same at every trial and wrong for one that drifts: an
    average of inputs that suited earlier plants, or a gain that has decayed
    by the time the plant moved, leaves the error where the drift put it.
    A gate (:class:`~masilc.laws.gated.GatedLaw`), a projection and the law
    itself are kept.
    """
    if isinstance(law, AveragedLaw):
        return tracking(law.base)
    changes = {}
    schedule = getattr(law, "schedule", None)
    names = {f.name for f in dataclasses.fields(law)} if dataclasses.is_dataclass(law) else set()
    if isinstance(schedule, Schedule) and not schedule.constant and "schedule" in names:
        changes["schedule"] = Schedule()
    base = getattr(law, "base", None)
    if isinstance(base, Law) and "base" in names:
        inner = tracking(base)
        if inner is not base:
            changes["base"] = inner
    return dataclasses.replace(law, **changes) if changes else law


#: Variants whose predicted final errors are within this factor of the best one count as equal;
#: among them the one with the lowest predicted peak is chosen.
CLOSE = 1.1


def _rank(f: NoisyForecast, allowed_rise: float) -> tuple:
    """Acceptable (peak within the initial error plus a rise the measurements cannot tell from noise) first."""
    if f.error_max.max() <= f.initial * (1 + 1e-9) + allowed_rise:
        return (0, f.final, f.peak_ratio)
    return (1, f.peak_ratio, f.final)


def _best(scored, allowed_rise: float):
    """The acceptable variant with the smallest final error, preferring the lowest peak among close ones."""
    ranked = sorted(scored, key=lambda item: _rank(item[2], allowed_rise))
    top = _rank(ranked[0][2], allowed_rise)
    if top[0] != 0:
        return ranked[0]
    close = [item for item in ranked if _rank(item[2], allowed_rise)[0] == 0 and item[2].final <= CLOSE * top[1]]
    return min(close, key=lambda item: (item[2].peak_ratio, item[2].final))


def _constrained(law: Law, input_limit) -> Law:
    if input_limit is not None and not respects_limit(law):
        return ConstrainedLaw(base=law, limit=input_limit)
    return law


def noise_aware(law: Law, problem, model, iterations: int, noise_std: float, *, alternatives=(),
                input_limit: float | None = None, safeguards=None, sequences: int = SEQUENCES,
                seed: int = 0, model_error=None, plant=None) -> NoiseChoice:
    """Score the noise-aware variants of ``law`` under simulated noise and choose one (see the module doc).

    Two stages: each of ``law`` and ``alternatives`` (e.g. the fastest safe law of
    every family), gated and averaged, is scored; the best of them is then also
    scored as it is, gated, and gated with a decreasing gain.

    Parameters
    ----------
    law : Law
        The law chosen on the noise-free forecast.
    problem : ILCProblem
    model : IdentificationResult
        Needs ``lifted``.
    iterations : int
        K, the learning iterations planned (the budget the averaging uses).
    noise_std : float
        χ̂ > 0, the measurement noise the identification estimated.
    alternatives : sequence of Law
        Further laws (predicted safe without noise) to score under noise.
    input_limit : float, optional
        U: variants are projected onto it.
    safeguards : Safeguards, optional
    sequences, seed : int
        Noise sequences per variant and the seed of their generator.
    model_error : array_like, shape (M, N) or (M, N, N), optional
        σ of the entries of the plants drawn (:attr:`ModelError.sigma`, or
        the spread of a plausible plant); by default the identification's
        standard error √(2/Q)·χ̂/δ (Theorem 3).
    plant : PlausiblePlant, optional
        The plant the variants are scored on
        (:func:`~masilc.identification.model_error.plausible_plant`): its
        lifted matrices, with its spread as ``model_error``; by default Ĝ.

    Returns
    -------
    NoiseChoice
    """
    K = int(iterations)
    if not noise_std > 0:
        raise MasilcError(f"noise-aware choice: needs a noise std > 0, got {noise_std}")
    if not is_measurement_noise(noise_std, problem, model):
        return NoiseChoice(law=law, label="as chosen", variants=(), notes=(
            f"noise std {noise_std:.3g} estimated: at the rounding level of the outputs, treated as noise-free",))
    chi = float(noise_std)
    rise = np.sqrt(2.0 * np.log(2.0 * problem.n_agents * problem.horizon)) * chi   # q χ̂: within the noise
    bases, seen = [], set()
    for b in (law, *alternatives):
        key = repr(b.to_dict())
        if key not in seen:
            seen.add(key)
            bases.append(b)
    scored, notes, first = [], [], []

    sigma_g = model_standard_error(model, chi) if model_error is None else np.asarray(model_error, dtype=float)
    lifted = None
    if plant is not None:
        lifted, sigma_g = plant.lifted, plant.spread
    on = model if lifted is None else dataclasses.replace(model, lifted=lifted)   # the plant a forecast runs on

    def score(label, candidate):
        f = noisy_forecast(candidate, problem, model, K, chi, sequences=sequences, seed=seed, safeguards=safeguards,
                           model_error=sigma_g, plant=lifted)
        scored.append((label, candidate, f))
        notes.append(f"noise std {chi:.3g}, {label}: predicted true max|e| {f.final:.4g} +- {f.final_spread:.2g} "
                     f"at k = {K} over {sequences} simulated noise sequences, peak {f.peak_ratio:.4g} x the initial")
        return f

    for i, b in enumerate(bases):   # stage 1: every base law, gated and averaged
        plain = _constrained(b, input_limit)
        gated = GatedLaw(base=plain, noise_std=chi)
        d = forecast(gated, problem, on, K, safeguards=safeguards,
                     state=gated.init(problem, model, safeguards=safeguards)).error_max
        name = "as chosen" if i == 0 else b.name
        if K >= 2 and np.all(np.isfinite(d)):
            s = averaging_start(d, chi, problem.n_agents * problem.horizon)
            f = score(f"{name}, gated, averaged over iterates {s}..{K}", AveragedLaw(base=gated, start=s, final=K))
        else:
            f = score(f"{name}, gated", gated)
        first.append((_rank(f, rise), i, plain, gated, d, name))
    _, _, plain, gated, d, name = min(first, key=lambda item: item[:2])
    score(name, plain)                # stage 2: the best base as it is, gated, with a decreasing gain
    score(f"{name}, gated", gated)
    slow = decreasing_gain(plain, d, K)
    if slow is not None:
        score(f"{name}, gated, decreasing gain", GatedLaw(base=slow, noise_std=chi))
    label, chosen, best = _best(scored, rise)
    notes.append(f"under noise: {label} chosen (predicted true max|e| {best.final:.4g} at k = {K}"
                 + (", never above the initial error" if best.never_above_initial else
                    f", peak {best.peak_ratio:.4g} x the initial") + ")")
    return NoiseChoice(law=chosen, label=label, variants=tuple(scored), notes=tuple(notes))
