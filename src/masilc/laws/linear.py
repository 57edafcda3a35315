"""Linear distributed laws Δu_j = γ_k K_j ξ_j, with the operators K_j built once.

A :class:`LinearLaw` differs from another only in how it builds each
agent's learning operator K_j in :meth:`LinearLaw.build` (diagonal ``(N,)``
or dense ``(N, N)``, from agent j's own identified data); the update, its
per-agent path and the operator handed to analysis are shared here.  The
gain at update k is γ_k = ``gain`` · φ_k with φ_k from the law's
:class:`~masilc.laws.base.Schedule`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from masilc._batched import matvec
from masilc._validation import finite_real
from masilc.errors import MasilcError
from masilc.laws.base import Law, Schedule, model_part

__all__ = ["LinearLaw", "LinearState", "AgentLinearState"]


@dataclass(frozen=True)
class LinearState:
    """What a linear law precomputes: K_j at γ = 1 for every agent.

    Attributes
    ----------
    operators : ndarray, shape (M, N) or (M, N, N)
        Diagonal (the diagonal of each K_j) or dense K_j.
    """

    operators: np.ndarray

    @property
    def diagonal(self) -> bool:
        return self.operators.ndim == 2


@dataclass(frozen=True)
class AgentLinearState:
    """Agent j's own operator K_j, ``(N,)`` (diagonal) or ``(N, N)``."""

    operator: np.ndarray


@dataclass(frozen=True)
class LinearLaw(Law):
    """Base of the linear laws: fields ``gain`` (γ > 0) and ``schedule``."""

    gain: float = 1.0
    schedule: Schedule = Schedule()

    def __post_init__(self):
        object.__setattr__(self, "gain", finite_real(self.gain, f"law {self.name!r} gain", positive=True))
        if not isinstance(self.schedule, Schedule):
            object.__setattr__(self, "schedule", Schedule.from_dict(self.schedule))

    def gain_at(self, k: int) -> float:
        """γ_k = gain · φ_k."""
        return self.gain * self.schedule.factor(k)

    def build(self, problem, part) -> np.ndarray:  # pragma: no cover - interface
        """K_j of every agent at γ = 1: ``(M, N)`` diagonal or ``(M, N, N)``."""
        raise NotImplementedError

    def init(self, problem, model, *, safeguards=None) -> LinearState:
        K = np.asarray(self.build(problem, model_part(self, model, problem)), dtype=float)
        if not np.all(np.isfinite(K)):
            raise MasilcError(f"law {self.name!r}: non-finite learning operator")
        return LinearState(operators=K)

    def update(self, operators: np.ndarray, k: int, u, xi) -> np.ndarray:
        """u + γ_k K ξ for any set of agents, the one definition of the update.

        ``operators`` is ``(A, N)`` (diagonal K_j) or ``(A, N, N)``, ``u`` and ``xi``
        ``(A, N)``, for A agents: all M (:meth:`step`) or one (:meth:`agent_step`).
        """
        g = self.gain_at(k)
        if operators.ndim == 2:
            return u + (g * operators) * xi
        return u + g * matvec(operators, xi)

    def step(self, state: LinearState, k: int, u, y, xi):
        return self.update(state.operators, k, u, xi), state

    def agent_state(self, state: LinearState, j: int) -> AgentLinearState:
        return AgentLinearState(operator=state.operators[j])

    def agent_step(self, agent_state: AgentLinearState, k: int, u_j, y_j, xi_j):
        u_next = self.update(agent_state.operator[None], k, np.asarray(u_j)[None], np.asarray(xi_j)[None])
        return u_next[0], agent_state

    def operator(self, state: LinearState, k: int) -> np.ndarray:
        return self.gain_at(k) * state.operators
