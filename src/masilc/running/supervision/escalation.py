"""Escalation: a more conservative law takes over from the best input when the line search is exhausted.

With an identified Ĝ_j, gradient ILC (:class:`~masilc.laws.optimal.GradientLaw`)
with gain ``conservative_gain`` takes over; without one, the law in
charge keeps stepping with its step times ``conservative_gain``.  Each
further escalation multiplies the gain by ``conservative_gain`` again.
"""

from __future__ import annotations

from dataclasses import dataclass

from masilc.errors import MasilcError
from masilc.laws.base import make_law

__all__ = ["ActiveLaw", "default_init", "hand_over"]


@dataclass
class ActiveLaw:
    """The law now in charge (the user's, or a conservative one), its state and step factor."""

    law: object
    state: object
    factor: float = 1.0
    label: str = ""
    escalations: int = 0


def default_init(law, problem, model, safeguards):
    """How a law is built on the rows held: ``law.init(problem, model, safeguards=...)``."""
    return law.init(problem, model, safeguards=safeguards)


def hand_over(active: ActiveLaw, gain_factor: float, identification, best, build, agree, base_label: str):
    """The next, more conservative law after ``active``; ``(law, recompute)``.

    Parameters
    ----------
    active : ActiveLaw
        The law in charge.
    gain_factor : float
        ``conservative_gain`` in (0, 1).
    identification : IdentificationResult
        With a lifted Ĝ, gradient ILC at gain ``gain_factor ** level`` is built on it.
    best : TrialPoint
        The best trial; without a lifted model (or when gradient ILC cannot be built on it) its step ``du``
        is scaled by ``gain_factor`` in place and the law in charge keeps it.
    build : callable
        ``build(law) -> state`` (raises :class:`~masilc.errors.MasilcError` when the law cannot be built).
    agree : callable
        ``agree(failed) -> bool``: whether any agent failed to build it (one agent's failure is everyone's).
    base_label : str
        How the user's law is named in the texts.

    Returns
    -------
    law : ActiveLaw
    recompute : bool
        True when the new law's step from the best point must be computed.
    """
    level = active.escalations + 1
    gain = gain_factor ** level
    if identification.lifted is not None:
        law = make_law("gradient", gain=gain)
        try:
            state = build(law)
        except MasilcError:   # e.g. an agent whose identified G_j is all zero
            state = None
        if agree(state is None):
            state = None
        if state is not None:
            return ActiveLaw(law, state, 1.0, f"gradient ILC (gain {gain:.3g})", level), True
    # no lifted model: the law in charge with a smaller step (the best point's step scaled, not recomputed)
    factor = active.factor * gain_factor
    best.du = best.du * gain_factor
    return ActiveLaw(active.law, best.state, factor, f"{base_label} with its step × {factor:.3g}", level), False
