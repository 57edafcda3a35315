"""The law ``auto``: the law and gain chosen from the identified data, then run.

``init`` calls :func:`masilc.tuning.recommendation.recommend` on the problem and
the identification (no plant trial) and keeps the chosen law and its
state; ``step``, the per-agent path and ``operator`` are the chosen law's.
With an input limit (the law's ``limit`` or the safeguards'
``input_limit``) the chosen law is wrapped in
:class:`~masilc.laws.constrained.ConstrainedLaw`, so that measurement
noise, which the noise-free forecast does not see, can never push an
input beyond the limit either.

The choice is a design-time computation on everyone's identified data and
the graph (as the choice of a gain is); once made, every agent updates
with its own data only.  Only the parameters below are stored in a
checkpoint: on resume the same identification gives the same choice.
"""

from __future__ import annotations

from dataclasses import dataclass

from masilc._validation import finite_real, positive_int
from masilc.errors import MasilcError
from masilc.laws.base import Law, register_law
from masilc.laws.constrained import ConstrainedLaw, respects_limit
from masilc.tuning.recommendation import FAMILIES, recommend

__all__ = ["AutoLaw", "AutoState"]


@dataclass(frozen=True)
class AutoState:
    """The chosen law, its state and the full recommendation."""

    law: Law
    state: object
    recommendation: object


@register_law
@dataclass(frozen=True)
class AutoLaw(Law):
    """Choose the law and gain with the fewest predicted trials among the safe ones (see the module doc).

    Parameters
    ----------
    iterations : int
        K, the learning iterations the forecasts look ahead.
    tolerance : float, optional
        Target max |e| for "trials to tolerance".
    limit : float, optional
        Input limit U; by default the safeguards' input_limit.
    families : tuple of str
        Law families to choose from (all of :data:`~masilc.tuning.recommendation.FAMILIES` by default).
    """

    iterations: int = 100
    tolerance: float | None = None
    limit: float | None = None
    families: tuple = FAMILIES

    name = "auto"
    needs = "lifted"
    linear = False

    def __post_init__(self):
        object.__setattr__(self, "iterations", positive_int(self.iterations, "law 'auto' iterations", minimum=1))
        if self.tolerance is not None:
            object.__setattr__(self, "tolerance", finite_real(self.tolerance, "law 'auto' tolerance", positive=True))
        if self.limit is not None:
            object.__setattr__(self, "limit", finite_real(self.limit, "law 'auto' limit", positive=True))
        fams = tuple(self.families)
        unknown = sorted(set(fams) - set(FAMILIES))
        if unknown or not fams:
            raise MasilcError(f"law 'auto' families: unknown family {unknown[0]!r} (known: {', '.join(FAMILIES)})"
                              if unknown else "law 'auto' families: give at least one")
        object.__setattr__(self, "families", fams)

    def init(self, problem, model, *, safeguards=None) -> AutoState:
        limit = self.limit if self.limit is not None else getattr(safeguards, "input_limit", None)
        rec = recommend(problem, model, iterations=self.iterations, tolerance=self.tolerance, input_limit=limit,
                        families=self.families)
        law = rec.choice
        if limit is not None and not respects_limit(law):
            law = ConstrainedLaw(base=law, limit=limit)
        return AutoState(law=law, state=law.init(problem, model, safeguards=safeguards), recommendation=rec)

    def step(self, state: AutoState, k: int, u, y, xi):
        u_next, inner = state.law.step(state.state, k, u, y, xi)
        return u_next, AutoState(law=state.law, state=inner, recommendation=state.recommendation)

    def agent_state(self, state: AutoState, j: int):
        return (state.law, state.law.agent_state(state.state, j))

    def agent_step(self, agent_state, k: int, u_j, y_j, xi_j):
        law, inner = agent_state
        u_next, inner = law.agent_step(inner, k, u_j, y_j, xi_j)
        return u_next, (law, inner)

    def operator(self, state: AutoState, k: int):
        return state.law.operator(state.state, k)

    def analysis_operator(self, state: AutoState, k: int):
        return state.law.analysis_operator(state.state, k)
