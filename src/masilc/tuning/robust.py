"""Robust scoring: laws ranked on plants drawn within the model error, not on the model alone.

:func:`~masilc.tuning.recommendation.recommend` ranks laws by their
forecast on the identified model.  When the plant is known to be farther
from the model than the identification's own standard error says (a
validation trial measured a large prediction error,
:mod:`masilc.identification.model_error`), the fastest law on the model
is often the most fragile: a near inverse of Ĝ_j amplifies exactly the
error it does not see.  :func:`robust_choice` runs every candidate on S
plants G_j = Ĝ_j + E_j with independent entries E_j(t, s) ~ N(0, σ_{j,s}²)
on the causal pattern of Ĝ_j (σ from :attr:`ModelError.sigma`), scaled
per agent by a gain factor f_{i,j} (:func:`gain_factors`: 1 − 2ε_j,
1 + 2ε_j, and 1 ± 2ε_j with a seeded sign per agent, ε_j the validated
relative error), and the measurement noise χ̂, with the law itself still
using Ĝ_j (:func:`~masilc.analysis.noise_forecast.noisy_forecast`,
seeded: the same data give the same choice), and ranks them by the true
error they leave.

**The error's structure.**  A gain factor moves every direction of Ĝ_j
alike; a nonlinear plant's error is not a gain (gravity sin q and Coulomb
friction change the response with the state, so the plant departs from
Ĝ_j in the directions learning steps in).  Given the validation's
residual where it is more model error than noise (``secant``,
:attr:`ModelError.secant`: r_j mapped back to the causal secant
perturbation E_j with (Ĝ_j + E_j) Δu_j = Δy_j,
:mod:`masilc.identification.secant`), the drawn plants are instead
Ĝ_j + c E_j for c in :data:`SECANT_SCALES` (the model, the plant the
validation measured, and twice its error: a larger step's error is larger
too), each with the independent entries above: a law whose steps follow
the validated one meets the measured error in full, a law that steps
elsewhere only its projection.  :func:`~masilc.tuning.recommendation.recommend`
(and so ``auto``) scores on the gain-scaled plants, and behind a fitted
input map on the map's plants; it does not pass a secant.

* a candidate is *robust* when, on every drawn plant, its true max|e|
  stays finite and never rises above :data:`RISE` × the initial max|e|
  plus q·χ̂ (q ≈ √(2 ln 2MN), the largest of MN standard normal samples: a
  rise the measurements cannot tell from noise);
* among the robust ones: with a tolerance, the fewest trials to reach it
  on the worst drawn plant, then the smallest mean final error; without,
  the smallest mean final true max|e| after K iterations, preferring the
  lowest peak among those within :data:`CLOSE` of it;
* if none is robust, the one with the lowest worst peak.

:func:`conservative_variants` adds, for each law, the same law with a
smaller gain (γ/2, γ/4, and γ/F, γ/(2F) when the drawn plants' gain
reaches F > 2 times the model's) or a larger weight (10 r, 100 r), so
that a robust law is among the candidates when the fastest ones are not.
If none is robust, the one that stays within the bound longest on its
worst drawn plant is chosen (then the one that leaves it by the least):
where every candidate blows up somewhere, the latest and slowest to do so.
No plant trial is spent.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from masilc._deferred import Deferred
from masilc.analysis.noise_forecast import NoisyForecast, noisy_forecast
from masilc.laws.base import Law
from masilc.laws.optimal import NormOptimalLaw
from masilc.tuning.batch_noisy import noisy_forecast_many

__all__ = ["RobustChoice", "robust_choice", "conservative_variants", "step_factors", "gain_factors", "SEQUENCES", "RISE",
           "CLOSE", "SECANT_SCALES"]

#: Plants drawn per candidate.
SEQUENCES = 3
#: A true max|e| above RISE x the initial one (plus the noise band) on a drawn plant is not robust.
RISE = 1.05
#: With a validated causal perturbation E (:mod:`masilc.identification.secant`): the plants Ĝ + c E drawn, one per c
#: (instead of the gain-scaled ones).
SECANT_SCALES = (0.0, 1.0, 2.0)
#: Robust candidates whose mean final error is within this factor of the best count as equal.
CLOSE = 1.1


@dataclass(frozen=True)
class RobustChoice:
    """What :func:`robust_choice` chose and the forecasts behind it.

    Attributes
    ----------
    law : Law
    label : str
    scored : tuple of (str, Law, NoisyForecast, bool)
        Every candidate: its label, the law, its forecast over the drawn plants, robust or not.
    reason : str
    """

    law: Law
    label: str
    scored: tuple
    reason: str

    def to_dict(self) -> dict:
        return {"chosen": self.label, "reason": self.reason,
                "candidates": [dict(label=lab, robust=ok, **f.to_dict()) for lab, _, f, ok in self.scored]}


def worst_trials(f: NoisyForecast, tolerance: float) -> float:
    """The most learning trials any drawn plant needs to bring the true max|e| to ``tolerance`` (inf: never)."""
    worst = 0
    for row in f.error_max:
        hit = np.flatnonzero(row <= tolerance)
        if not hit.size:
            return float("inf")
        worst = max(worst, int(hit[0]))
    return float(worst)


def gain_factors(relative, seed: int = 0) -> np.ndarray:
    """``(3, M)`` plant gain factors for the robust scoring: 1 − 2ε_j, 1 + 2ε_j, 1 ± 2ε_j (seeded signs).

    Parameters
    ----------
    relative : array_like, shape (M,)
        ε_j >= 0, the relative prediction error a validation trial measured
        (twice it: the error of a larger step than the first is larger too).
    seed : int
    """
    eps = 2.0 * np.asarray(relative, dtype=float)
    signs = np.where(np.random.default_rng(seed).random(eps.shape) < 0.5, -1.0, 1.0)
    return np.maximum(np.stack([1.0 - eps, 1.0 + eps, 1.0 + signs * eps]), 0.05)


def _robust(f: NoisyForecast, band: float) -> bool:
    e = f.error_max
    return bool(np.all(np.isfinite(e)) and e.max() <= RISE * f.initial + band)


def _scored(laws, problem, model, iterations, chi, sequences, seed, safeguards, sigma, factors, plant, band,
            input_map=None, secant=None, scales=None):
    """Each law's forecast on the drawn plants and whether it is robust: ``[(NoisyForecast, bool)]``.

    The forecasts run side by side (:func:`~masilc.tuning.batch_noisy.noisy_forecast_many`, the numbers of
    one forecast per law) and stop at the first true max|e| beyond RISE × the initial one + ``band``: the
    law is then not robust, whatever the rest shows, and its full forecast (the same numbers: the same seed)
    is run only when it is read (the choice reads it only when no candidate is robust).
    """
    kw = dict(sequences=sequences, seed=seed, safeguards=safeguards,
              model_error=sigma if plant is None else plant.spread, gain_factors=factors,
              plant=None if plant is None else plant.lifted, input_map=input_map, secant=secant,
              secant_scales=scales)
    out = []
    for law, f in zip(laws, noisy_forecast_many(laws, problem, model, iterations, chi, stop_above=(RISE, band), **kw)):
        if not f.stopped:
            out.append((f, _robust(f, band)))
            continue
        full = Deferred(lambda law=law: noisy_forecast(law, problem, model, iterations, chi, **kw))
        out.append((NoisyForecast(law=f.law, noise_std=f.noise_std,
                                  error_max=Deferred(lambda full=full: full.value().error_max),
                                  input_max=Deferred(lambda full=full: full.value().input_max)), False))
    return out


def step_factors(reach: float = 1.0) -> tuple[float, ...]:
    """The factors of a law's gain in :func:`conservative_variants`: 1/2, 1/4 and, for a plant whose gain may be
    ``reach`` > 2 times the model's, 1/reach and 1/(2 reach) as well (a step that suits the model, on a plant of
    ``reach`` times its gain, overshoots by that factor)."""
    reach = float(reach) if np.isfinite(reach) and reach > 0 else 1.0
    out = [0.5, 0.25]
    if reach > 2.0:
        out += [1.0 / reach, 0.5 / reach]
    return tuple(out)


def conservative_variants(law: Law, reach: float = 1.0) -> list[tuple[str, Law]]:
    """``law`` with smaller steps: its gain γ times each of :func:`step_factors` (``reach``: how many times the
    model's gain the plant's may be, e.g. the largest of :func:`gain_factors`), 10 r and 100 r for norm-optimal ILC.

    A wrapper (constrained, gated, ...) is varied through its ``base``; a law
    with neither a gain nor a base gives none.
    """
    out = []
    if isinstance(law, NormOptimalLaw):
        out += [(f"weight x {m:g}", dataclasses.replace(law, weight=max(law.weight, 1e-12) * m)) for m in (10.0, 100.0)]
    gain = getattr(law, "gain", None)
    if isinstance(gain, float) and "gain" in {f.name for f in dataclasses.fields(law)}:
        out += [(f"gain x {m:.3g}", dataclasses.replace(law, gain=gain * m)) for m in step_factors(reach)]
    elif not out:
        base = getattr(law, "base", None)
        if isinstance(base, Law) and "base" in {f.name for f in dataclasses.fields(law)}:
            out += [(label, dataclasses.replace(law, base=b)) for label, b in conservative_variants(base, reach)]
    return out


def _survival(f: NoisyForecast, band: float) -> tuple[int, float]:
    """How long and how far the worst drawn plant stays within RISE x the initial max|e| plus ``band``.

    (iterations within it on every plant, K + 1 for throughout; the largest max|e| at that first iteration out,
    relative to the initial, 0 if none left): the first smaller is worse, then the second larger is worse.
    """
    e = f.error_max
    within = np.isfinite(e) & (e <= RISE * f.initial + band)
    first = np.where(within.all(axis=1), e.shape[1], np.argmin(within, axis=1))
    k = int(first.min())
    if k >= e.shape[1]:
        return k, 0.0
    over = e[first == k, k]
    return k, float(np.max(np.where(np.isfinite(over), over, np.inf)) / max(f.initial, 1e-300))


def robust_choice(candidates, problem, model, iterations: int, sigma, *, relative=None, noise_std: float = 0.0,
                  tolerance: float | None = None, safeguards=None, seed: int = 0, plant=None,
                  input_map=None, secant=None) -> RobustChoice:
    """Score ``candidates`` on plants drawn within the model error and choose one (see the module doc).

    Parameters
    ----------
    candidates : sequence of (str, Law)
        Labelled laws (e.g. each family's fastest on the model and :func:`conservative_variants`).
    problem : ILCProblem
    model : IdentificationResult
        Needs ``lifted`` ``(M, N, N)`` and a base output.
    iterations : int
        K.
    sigma : array_like, shape (M, N)
        Entry spread of column s of the drawn G_j (:attr:`ModelError.sigma`).
    relative : array_like, shape (M,), optional
        ε_j, the validated relative error (:attr:`ModelError.validation`): the
        drawn plants' gains are scaled by :func:`gain_factors`; None: not scaled.
    noise_std : float
        χ̂ of the simulated measurement noise (0: none).
    tolerance : float, optional
        Target max|e|: robust candidates are ranked by worst-case trials to it.
    safeguards : Safeguards, optional
    seed : int
        The seed of the drawn plants, their noise and gain signs (:data:`SEQUENCES` plants per candidate).
    plant : PlausiblePlant, optional
        Draw the plants around its lifted matrices, with its spread instead of ``sigma``
        (:func:`~masilc.identification.model_error.plausible_plant`); by default around Ĝ.
    input_map : InputMap, optional
        ψ_j: the drawn plants take the inputs through it (Hammerstein plants,
        :func:`~masilc.analysis.noise_forecast.noisy_forecast`); the law still
        uses Ĝ.
    secant : CausalSecant, optional
        The validation's error as a causal perturbation E_j of Ĝ_j (:attr:`ModelError.secant`): where it
        holds a residual, the plants are Ĝ_j + c E_j, c in :data:`SECANT_SCALES`, instead of the gain-scaled
        ones (``relative`` is then not used); behind an ``input_map`` it must be the secant of what the map
        leaves unexplained along the mapped step ψ(u_k) − ψ(u_{k−1}).

    Returns
    -------
    RobustChoice
    """
    chi = float(noise_std or 0.0)
    sequences = SEQUENCES
    factors = None if relative is None else gain_factors(relative, seed)
    scales = None
    if secant is not None and np.any(secant.residual):   # the measured structure instead of a gain of every direction
        factors = None
        scales = np.asarray(SECANT_SCALES, dtype=float)
        sequences = len(SECANT_SCALES)
    else:
        secant = None
    band = np.sqrt(2.0 * np.log(2.0 * problem.n_agents * problem.horizon)) * chi
    unique, seen = [], set()
    for label, law in candidates:
        key = repr(law.to_dict())
        if key in seen:
            continue
        seen.add(key)
        unique.append((label, law))
    forecasts = _scored([law for _, law in unique], problem, model, iterations, chi, sequences, seed, safeguards,
                        sigma, factors, plant, band, input_map, secant, scales)
    scored = [(label, law, f, robust) for (label, law), (f, robust) in zip(unique, forecasts)]
    if not scored:
        raise ValueError("robust_choice: no candidate")

    def key(item):
        f = item[2]
        if tolerance is not None:
            return (worst_trials(f, tolerance), f.final)
        return (f.final, 0.0)

    robust = [item for item in scored if item[3]]
    if robust:
        best = min(robust, key=key)
        if tolerance is None or not np.isfinite(key(best)[0]):
            close = [item for item in robust if item[2].final <= CLOSE * best[2].final]
            best = min(close, key=lambda item: (item[2].peak_ratio, item[2].final))
        f = best[2]
        how = (f"reaches max|e| <= {tolerance:.4g} within {int(worst_trials(f, tolerance))} trials on every drawn plant"
               if tolerance is not None and np.isfinite(worst_trials(f, tolerance))
               else f"mean true max|e| {f.final:.4g} at k = {iterations}")
        reason = (f"{best[0]}: {how}, worst peak {f.peak_ratio:.3g} x the initial, robust on all {sequences} plants "
                  f"drawn within the model error ({len(robust)} of {len(scored)} candidates robust)")
    else:
        # the one that stays within the bound longest on its worst drawn plant, then the lowest worst peak: where
        # every candidate blows up on some plant, the latest to do so (the smallest step) and not the first scored
        def lasting(item):
            k, over = _survival(item[2], band)
            return (-k, over, item[2].peak_ratio if np.isfinite(item[2].peak_ratio) else np.inf, item[2].final)

        best = min(scored, key=lasting)
        kept, over = _survival(best[2], band)
        reason = (f"no candidate is robust on all {sequences} drawn plants; {best[0]} stays within the bound longest "
                  f"({kept} of {iterations + 1} iterations on its worst plant, then {over:.3g} x the initial; worst "
                  f"peak {best[2].peak_ratio:.3g} x the initial)")
    return RobustChoice(law=best[1], label=best[0], scored=tuple(scored), reason=reason)
