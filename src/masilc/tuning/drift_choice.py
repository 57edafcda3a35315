"""The choice of ``auto`` for a plant that drifts from trial to trial: laws scored on its tracking floor.

The noise-aware choice (:mod:`masilc.tuning.noise_choice`) scores laws on
a plant that stays: there iterate averaging and decreasing gains win,
because they average the noise out.  On a plant that drifts they learn
slowly once it has moved, and removing them from the law chosen that way
(:func:`~masilc.tuning.noise_choice.tracking`) leaves a law whose gain was
never scored without them.  When the identification measured a drift
(``diagnostics["drift"]`` of the N-step design, with its rate r_j, the
relative change of agent j's output gain per trial,
:meth:`~masilc.identification.diagnostics.NoiseProbe.drift_rate`),
:func:`drift_choice` scores instead, on the identified model with that
drift and the measured noise (:func:`~masilc.analysis.drift_forecast.drifting_forecast`):

every family's fastest law and its smaller steps
(:func:`~masilc.tuning.robust.conservative_variants`), without averaging
or decreasing gains, gated (:class:`~masilc.laws.gated.GatedLaw`) and
projected onto the input limit where there is one.  Under measurement
noise the forecasts run on the plausible plant
(:func:`~masilc.identification.model_error.plausible_plant`), as the
noise-aware choice's do.

A law is acceptable when its true max|e| never rises above the initial
one by more than the noise band q·χ̂ (as in the noise-aware choice); among
the acceptable ones the smallest tracking floor (mean true max|e| over the
last :data:`WINDOW` iterations, :func:`~masilc.analysis.drift_forecast.tracking_floor`)
is chosen.  Every score is in the notes.  No plant trial is spent.

A refinement of the model from the learning trials with forgetting
(:class:`~masilc.laws.adaptive.AdaptiveLaw`) is not scored here: each of
its steps solves the rows' normal equations, which over K forecast
iterations costs more than the whole choice.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from masilc.analysis.drift_forecast import drifting_forecast, tracking_floor
from masilc.laws.base import Law
from masilc.laws.constrained import ConstrainedLaw, respects_limit
from masilc.laws.gated import GatedLaw
from masilc.tuning.noise_choice import tracking
from masilc.tuning.robust import conservative_variants

__all__ = ["DriftChoice", "drift_choice", "drift_rate", "WINDOW"]

#: Iterations at the end of the horizon whose mean true max|e| is the tracking floor.
WINDOW = 10
#: Noise sequences per scored law.
SEQUENCES = 3


def drift_rate(drift: dict | None, n_agents: int) -> np.ndarray | None:
    """r_j ``(M,)`` from the identification's drift diagnostics (``diagnostics["drift"]``), or None without one."""
    if not drift or drift.get("rate") is None:
        return None
    rate = np.asarray(drift["rate"], dtype=float)
    if rate.shape != (n_agents,) or not np.all(np.isfinite(rate)):
        return None
    return rate


@dataclass(frozen=True)
class DriftChoice:
    """What :func:`drift_choice` chose.

    Attributes
    ----------
    law : Law
    label : str
    floor : float
        Its predicted tracking floor.
    scored : tuple of (str, float, bool)
        Every law scored: label, tracking floor, acceptable.
    notes : tuple of str
    """

    law: Law
    label: str
    floor: float
    scored: tuple
    notes: tuple


def _prepared(law: Law, input_limit, noise_std: float) -> Law:
    law = tracking(law)
    if input_limit is not None and not respects_limit(law):
        law = ConstrainedLaw(base=law, limit=input_limit)
    if noise_std > 0 and not isinstance(law, GatedLaw):
        law = GatedLaw(base=law, noise_std=noise_std)
    return law


def _stripped(law: Law) -> Law:
    """The law without the gate and the projection that :func:`_prepared` puts back."""
    while isinstance(law, (GatedLaw, ConstrainedLaw)) and isinstance(getattr(law, "base", None), Law):
        law = law.base
    return tracking(law)


def drift_choice(laws, problem, model, iterations: int, noise_std: float, rate, *, offset: int = 0,
                 input_limit: float | None = None, safeguards=None, seed: int = 0, plant=None) -> DriftChoice:
    """Score ``laws`` and their smaller steps on the drifting model and choose one (see the module doc).

    Parameters
    ----------
    laws : sequence of Law
        The candidates (e.g. the law chosen so far and the fastest of every family); wrappers that assume a
        plant that stays are removed.
    problem : ILCProblem
    model : IdentificationResult
        Needs ``lifted``.
    iterations : int
        K, the learning iterations planned.
    noise_std : float
        χ̂ >= 0.
    rate : array_like, shape (M,)
        r_j per trial (:func:`drift_rate`).
    offset : int
        Trials between the identification's base trial and the first learning trial.
    input_limit : float, optional
    safeguards : Safeguards, optional
    seed : int
    plant : PlausiblePlant, optional
        The plant the forecasts run on (its lifted matrices in place of Ĝ); by default Ĝ.

    Returns
    -------
    DriftChoice
    """
    K = int(iterations)
    chi = float(max(noise_std or 0.0, 0.0))
    rise = np.sqrt(2.0 * np.log(2.0 * problem.n_agents * problem.horizon)) * chi
    pool, seen = [], set()
    for law in laws:
        base = _stripped(law)
        for label, variant in [(base.describe(), base), *((f"{base.name}, {lab}", v)
                                                          for lab, v in conservative_variants(base))]:
            key = repr(variant.to_dict())
            if key not in seen:
                seen.add(key)
                pool.append((label, _prepared(variant, input_limit, chi)))
    window = max(1, min(WINDOW, K))
    lifted = None if plant is None else plant.lifted
    scored, notes = [], []

    def score(label, law):
        f = drifting_forecast(law, problem, model, K, chi, rate, offset=offset, sequences=SEQUENCES, seed=seed,
                              safeguards=safeguards, plant=lifted)
        floor = tracking_floor(f, window)
        ok = bool(np.isfinite(floor) and f.error_max.max() <= f.initial * (1 + 1e-9) + rise)
        scored.append((label, law, floor, ok))
        notes.append(f"drift: {label}: predicted tracking floor {floor:.4g} (mean true max|e| over the last "
                     f"{window} of {K} iterations, {SEQUENCES} noise sequences)" + ("" if ok else ", rises: not safe"))
        return floor, ok

    for label, law in pool:
        score(label, law)
    ranked = sorted(scored, key=lambda item: (not item[3], item[2]))
    label, law, floor, ok = ranked[0]
    r = np.asarray(rate, dtype=float)
    notes.append(f"drift of the output gain {', '.join(f'{x:.3g}' for x in r)} per trial measured: {label} chosen "
                 f"(predicted tracking floor {floor:.4g}" + ("" if ok else "; no law was predicted not to rise") + ")")
    return DriftChoice(law=law, label=label, floor=floor,
                       scored=tuple((lab, fl, good) for lab, _, fl, good in scored), notes=tuple(notes))
