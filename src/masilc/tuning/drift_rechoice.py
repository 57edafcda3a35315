"""``auto`` watching the learning trials for drift, and choosing again for a drifting plant when they show it.

A drift that begins after the identification (or that the identification
trials could not show) is seen by the learning trials:
:class:`~masilc.identification.drift_watch.DriftWatch` fits a trend over the
last m trials to what of each agent's output the model does not explain.
A trial-to-trial disturbance (a random initial state, an iteration-varying
load) has none and is not taken for drift; an output that keeps moving is.
When it does, the law is chosen again, for the remaining iterations,
on the model re-centred at the trial (ŷ(u) = y_k + Ĝ(u − u_k)) with the
measured drift, by :func:`~masilc.tuning.drift_choice.drift_choice` (through
:func:`~masilc.tuning.recommendation.recommend`, called by
:class:`~masilc.tuning.auto_law.AutoLaw`).  The watch then
ends: one such re-choice for each model (a model identified anew during
the run is watched again).  A plant whose identification already reported
drift was chosen for it from the start and is not watched.
"""

from __future__ import annotations

import numpy as np

from masilc.identification.diagnostics import drifting
from masilc.identification.drift_watch import DriftWatch

__all__ = ["watch_step", "drift_decision", "MODEL_ERROR_FLOOR", "MODEL_ERROR_SAFETY"]

#: The model error the watch allows for is at least this (relative: a noisy Ĝ predicts the small steps of
#: late learning worse than the validation of the first, large step measured), ...
MODEL_ERROR_FLOOR = 0.3
#: ... and this many times the largest the validations measured.
MODEL_ERROR_SAFETY = 3.0


def _model_error(rec) -> float:
    error = getattr(rec, "model_error", None)
    validated = None if error is None else getattr(error, "validation", None)
    worst = float(np.max(validated, initial=0.0)) if validated is not None else 0.0
    return max(MODEL_ERROR_FLOOR, MODEL_ERROR_SAFETY * worst)


def watch_step(ctx: dict, rec, u, y) -> tuple[dict, dict | None]:
    """Add trial (u, y) to the watch in ``ctx`` (a new dict); the drift found, or None.

    ``ctx["watch"]`` is None once the watch is over (the identification reported drift, or a drift was found).
    """
    model = ctx["model"]
    if drifting(model) is not None:
        return {**ctx, "watch": None}, None
    G = np.asarray(model.lifted, dtype=float)
    watch = ctx.get("watch") or DriftWatch.start()
    watch = watch.add(G, u, y)
    found = watch.test(_model_error(rec))
    return {**ctx, "watch": None if found is not None else watch}, found


def drift_decision(k: int, found: dict, law, before) -> str:
    """The record of the re-choice at trial k for the drift ``found``: ``law`` instead of ``before``."""
    return (f"k = {k}: drift: {found['note']}; law chosen again from k = {k} for a drifting plant, on the model "
            f"re-centred at trial {k}: {law.describe()} instead of {before.describe()}")
