"""A law whose model is refined from the learning trials: adaptive ILC.

:class:`AdaptiveLaw` wraps any law that needs an identified model (the
paper's law, gradient, norm-optimal, ...).  Before each update it adds the
trial just measured to the model (recursive least squares or a Broyden
rank-one update, :mod:`masilc.identification.online`) and rebuilds the
wrapped law's operators from the refined model, then takes the wrapped
law's step::

    Ĝ_{j,k} = refine(Ĝ_{j,k−1}; u_{j,k}, y_{j,k}),     u_{j,k+1} = step_base(Ĝ_{j,k}; u_{j,k}, ξ_{j,k}).

It is the model-free adaptive ILC idea (pseudo-partial derivatives
updated from Δy = G Δu) on top of a model-based distributed law; every
agent refines its own Ĝ_j from its own u_j and y_j.  The trial that the
identification already used (iteration 0 reuses the base trial) is not
counted twice.

Wrapping the law ``auto`` refines the law it chose (the choice is made
once, on the identified data; the chosen law's operators are rebuilt from
each refined model).  For analysis, :meth:`AdaptiveLaw.operator` gives the
wrapped law's operator for the current model (the law is linear between refinements,
with an operator that changes as the model does).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field, replace

from typing import TYPE_CHECKING

import numpy as np

from masilc._validation import finite_real
from masilc.errors import MasilcError
from masilc.identification.online import REFINE_MODES, OnlineRefiner
from masilc.laws.base import Law, register_law
from masilc.laws.reciprocal import ReciprocalIOCPLaw

if TYPE_CHECKING:
    from masilc.identification.spec import IdentificationSpec

__all__ = ["AdaptiveLaw", "AdaptiveState", "carry_memory", "refined_law"]


def carry_memory(old, new):
    """The state ``new`` (rebuilt from a refined model) with the run-time memory of ``old``.

    A law's ``init`` leaves its memory of past trials empty (None, e.g. the
    previous input of a momentum law); those fields are taken from the old
    state, recursively through nested states, so that rebuilding the
    operators from a refined model does not reset the law's memory.
    """
    if old is None or type(old) is not type(new) or not dataclasses.is_dataclass(new):
        return new
    changes = {}
    for f in dataclasses.fields(new):
        nv, ov = getattr(new, f.name), getattr(old, f.name)
        if nv is None and ov is not None:
            changes[f.name] = ov
        elif dataclasses.is_dataclass(nv) and not isinstance(nv, type):
            carried = carry_memory(ov, nv)
            if carried is not nv:
                changes[f.name] = carried
    return dataclasses.replace(new, **changes) if changes else new


@dataclass(frozen=True)
class AdaptiveState:
    """State of :class:`AdaptiveLaw`: the refiner and the wrapped law's state."""

    refiner: OnlineRefiner | None
    base_state: object
    problem: object
    safeguards: object
    agent: int | None = None
    law: object = None
    recommendation: object = None
    inner: object = None   # agent j's own state of the wrapped law (its memory of past trials), per-agent path


@register_law
@dataclass(frozen=True)
class AdaptiveLaw(Law):
    """Refine the model from every learning trial, then step the wrapped law.

    Parameters
    ----------
    base : Law
        The wrapped law (needs "iocp" or "lifted"); the paper's law by default.
    refine : str
        "rls" (recursive least squares on all trials), "broyden", or "auto":
        what the identification chose (``model.details["refine"]`` of
        ``method = "auto"``; no refinement if it chose none).
    forgetting : float
        λ in (0, 1]: below 1 the refinement weighs trial k − i by λ^i, with an information floor that keeps
        the covariance bounded (stabilised forgetting, :mod:`masilc.identification.online`), for a plant
        that drifts; 1 (the default) fits all trials alike (rls) or the last one (broyden).
    """

    base: Law = field(default_factory=ReciprocalIOCPLaw)
    refine: str = "rls"
    forgetting: float = 1.0

    name = "adaptive"
    needs = "lifted"
    linear = False

    def __post_init__(self):
        if not isinstance(self.base, Law):
            raise MasilcError(f"law 'adaptive': base must be a law, got {type(self.base).__name__}")
        if self.base.needs == "none":
            raise MasilcError(f"law 'adaptive': the wrapped law {self.base.name!r} uses no model to refine")
        if self.refine not in REFINE_MODES + ("auto",):
            raise MasilcError(f"law 'adaptive': refine must be one of {', '.join(REFINE_MODES + ('auto',))}, "
                              f"got {self.refine!r}")
        try:
            forgetting = finite_real(self.forgetting, "forgetting", positive=True)
        except MasilcError as exc:
            raise MasilcError(f"law 'adaptive': {exc}") from None
        if not forgetting <= 1:
            raise MasilcError(f"law 'adaptive': forgetting must be in (0, 1], got {forgetting:g}")
        object.__setattr__(self, "forgetting", forgetting)

    def init(self, problem, model, *, safeguards=None) -> AdaptiveState:
        if model is None or isinstance(model, np.ndarray) or model.lifted is None:
            raise MasilcError("law 'adaptive' needs an identified lifted matrix to refine")
        mode = self.refine
        if mode == "auto":
            mode = (model.details or {}).get("refine", "none")
        base_state = self.base.init(problem, model, safeguards=safeguards)   # checks the model against the problem
        refiner = None if mode == "none" else OnlineRefiner.start(model, problem.u0, mode, forgetting=self.forgetting)
        law, recommendation = self.base, None
        chosen = getattr(base_state, "law", None)   # a law that chooses another (law "auto"): refine the choice
        if isinstance(chosen, Law) and chosen.needs != "none":
            law, recommendation, base_state = chosen, getattr(base_state, "recommendation", None), base_state.state
        return AdaptiveState(refiner=refiner, base_state=base_state, problem=problem, safeguards=safeguards, law=law,
                             recommendation=recommendation)

    def _refined(self, state: AdaptiveState, u, y) -> OnlineRefiner | None:
        if state.refiner is None:
            return None
        model = state.refiner.model
        base_y = np.asarray(model.base_outputs)[0]
        if state.refiner.updates == 0 and np.array_equal(u, state.problem.u0) and np.array_equal(y, base_y):
            return state.refiner  # the identification's own base trial: already in the model
        return state.refiner.update(u, y)

    def step(self, state: AdaptiveState, k: int, u, y, xi):
        refiner = self._refined(state, u, y)
        base_state = state.base_state
        if refiner is not state.refiner:
            base_state = carry_memory(state.base_state,
                                      state.law.init(state.problem, refiner.model, safeguards=state.safeguards))
        u_next, base_state = state.law.step(base_state, k, u, y, xi)
        return u_next, replace(state, refiner=refiner, base_state=base_state)

    def agent_state(self, state: AdaptiveState, j: int) -> AdaptiveState:
        return replace(state, agent=j)

    def agent_step(self, agent_state: AdaptiveState, k: int, u_j, y_j, xi_j):
        """Agent j alone: its own Ĝ_j refined from its own u_j, y_j (other agents' rows are untouched)."""
        j = agent_state.agent
        if agent_state.refiner is None:
            law = agent_state.law
            inner = agent_state.inner if agent_state.inner is not None else law.agent_state(agent_state.base_state, j)
            u_next, inner = law.agent_step(inner, k, u_j, y_j, xi_j)
            return u_next, replace(agent_state, inner=inner)
        model = agent_state.refiner.model
        # the refiner works per agent; feed agent j's data and keep the others' last values
        U = np.array(agent_state.problem.u0, dtype=float)
        Y = np.asarray(model.base_outputs, dtype=float)[0].copy()
        first = agent_state.refiner.updates == 0
        if first and np.array_equal(u_j, agent_state.problem.u0[j]) and np.array_equal(y_j, Y[j]):
            refiner = agent_state.refiner
        else:
            U[j], Y[j] = u_j, y_j
            refiner = agent_state.refiner.update(U, Y)
        law = agent_state.law
        base_state = carry_memory(agent_state.base_state,
                                  law.init(agent_state.problem, refiner.model, safeguards=agent_state.safeguards))
        inner = carry_memory(agent_state.inner, law.agent_state(base_state, j))   # keep agent j's memory
        u_next, inner = law.agent_step(inner, k, u_j, y_j, xi_j)
        return u_next, replace(agent_state, refiner=refiner, base_state=base_state, inner=inner)

    def operator(self, state: AdaptiveState, k: int):
        return state.law.operator(state.base_state, k)


def refined_law(law, spec: IdentificationSpec | None) -> Law:
    """``law`` (the paper's by default) wrapped for the online refinement ``spec`` asks for.

    ``refine = "rls" | "broyden"`` wraps it in :class:`AdaptiveLaw`;
    ``method = "auto"`` without ``refine`` lets the identification decide
    (``refine = "auto"``); a model-free law, an adaptive one and any law
    without a spec are returned as they are.

    Parameters
    ----------
    law : Law or None
    spec : IdentificationSpec or None
        The ``[identification]`` table (:mod:`masilc.identification.spec`).
    """
    law = ReciprocalIOCPLaw() if law is None else law
    if spec is None or getattr(law, "needs", "iocp") == "none" or isinstance(law, AdaptiveLaw):
        return law
    refine = spec.refine if spec.refine is not None else "auto"
    if refine == "none":
        return law
    return AdaptiveLaw(base=law, refine=refine, forgetting=spec.forgetting)
