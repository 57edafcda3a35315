"""The noise-aware part of the choice of ``auto``: what to wrap the chosen law in when the data are noisy.

When the identification estimates measurement noise χ̂ > 0 (Theorem 3,
or the noise rows of a probe), :func:`noise_aware` takes the law that
:func:`~masilc.laws.recommend.recommend` chose on the noise-free forecast
and scores a few variants of it on the identified model *with* simulated
noise of std χ̂ (:func:`~masilc.analysis.noise_forecast.noisy_forecast`,
a few seeded sequences, no plant trial):

* the law as chosen (projected onto the input limit when there is one);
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

The variant with the smallest mean true max|e| after K iterations among
those that never rise above the initial error in any sequence is chosen
(if none is, the one with the smallest peak).  Every number is in the
returned notes.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from masilc.analysis.forecast import forecast
from masilc.analysis.noise_forecast import NoisyForecast, noisy_forecast
from masilc.errors import MasilcError
from masilc.laws.averaged import AveragedLaw
from masilc.laws.base import Law, Schedule
from masilc.laws.constrained import ConstrainedLaw
from masilc.laws.gated import GatedLaw

__all__ = ["NoiseChoice", "noise_aware", "averaging_start", "decreasing_gain", "respects_limit", "SEQUENCES"]

#: Noise sequences per variant in the Monte Carlo scoring.
SEQUENCES = 3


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


def respects_limit(law) -> bool:
    """Whether ``law`` (through its wrappers) projects its inputs onto an input limit."""
    while isinstance(law, Law):
        if isinstance(law, ConstrainedLaw):
            return True
        law = getattr(law, "base", None)
    return False


def _rank(f: NoisyForecast) -> tuple:
    if f.never_above_initial:
        return (0, f.final, 0.0)
    return (1, f.peak_ratio, f.final)


def noise_aware(law: Law, problem, model, iterations: int, noise_std: float, *, input_limit: float | None = None,
                safeguards=None, sequences: int = SEQUENCES, seed: int = 0) -> NoiseChoice:
    """Score the noise-aware variants of ``law`` under simulated noise and choose one (see the module doc).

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
    input_limit : float, optional
        U: variants are projected onto it.
    safeguards : Safeguards, optional
    sequences, seed : int
        Noise sequences per variant and the seed of their generator.

    Returns
    -------
    NoiseChoice
    """
    K = int(iterations)
    if not noise_std > 0:
        raise MasilcError(f"noise-aware choice: needs a noise std > 0, got {noise_std}")
    plain = law
    if input_limit is not None and not respects_limit(plain):
        plain = ConstrainedLaw(base=plain, limit=input_limit)
    gated = GatedLaw(base=plain, noise_std=float(noise_std))
    variants = [("as chosen", plain), ("gated", gated)]
    d = forecast(gated, problem, model, K, safeguards=safeguards).error_max
    slow = decreasing_gain(plain, d, K)
    if slow is not None:
        variants.append(("gated, decreasing gain", GatedLaw(base=slow, noise_std=float(noise_std))))
    notes = []
    if K >= 2:
        s = averaging_start(d, float(noise_std), problem.n_agents * problem.horizon)
        variants.append((f"gated, averaged over iterates {s}..{K}", AveragedLaw(base=gated, start=s, final=K)))
    scored = []
    for label, candidate in variants:
        f = noisy_forecast(candidate, problem, model, K, noise_std, sequences=sequences, seed=seed,
                           safeguards=safeguards)
        scored.append((label, candidate, f))
        notes.append(f"noise std {noise_std:.3g}, {label}: predicted true max|e| {f.final:.4g} +- "
                     f"{f.final_spread:.2g} at k = {K} over {sequences} simulated noise sequences, peak "
                     f"{f.peak_ratio:.4g} x the initial")
    label, chosen, best = min(scored, key=lambda item: _rank(item[2]))
    notes.append(f"under noise: {label} chosen (predicted true max|e| {best.final:.4g} at k = {K}"
                 + (", never above the initial error" if best.never_above_initial else
                    f", peak {best.peak_ratio:.4g} x the initial") + ")")
    return NoiseChoice(law=chosen, label=label, variants=tuple(scored), notes=tuple(notes))
