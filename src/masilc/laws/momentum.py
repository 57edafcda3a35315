"""Acceleration over past trials: the heavy-ball (momentum) step around a linear law.

    u_{j,k+1} = u_{j,k} + Δu_{j,k} + μ (u_{j,k} − u_{j,k−1}),    u_{j,−1} = u_{j,0},

with Δu_{j,k} = γ_k K_j ξ_{j,k} the base law's update.  Each agent keeps
its own previous input, so the law stays distributed.  The error then
obeys the second-order recursion (from e_{k+1} − e_k = −G(u_{k+1} − u_k))

    e_{k+1} = ((1 + μ) I − W) e_k − μ e_{k−1},    W = blkdiag(G_j K_j)(P ⊗ I),

whose rate is the spectral radius of the companion matrix
[[(1 + μ)I − W, −μI], [I, 0]] (:func:`masilc.analysis.convergence.momentum_rate`).
When W ≈ γ(P ⊗ I) (an accurate Ĝ with the norm-optimal base) and the
spectrum of P is real in [a, b], the classical heavy-ball choice
γ = 4/(√a + √b)², μ = ((√b − √a)/(√b + √a))² gives the rate √μ; with the
paper's diagonal gains W keeps the LTV coupling and the same μ can
diverge.  Whether it is safe is decided by the analysis of the
recursion, never assumed (see :func:`masilc.tuning.recommendation.recommend`).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from masilc._validation import finite_real
from masilc.errors import MasilcError
from masilc.laws.base import Law, register_law
from masilc.laws.linear import LinearLaw
from masilc.laws.optimal import NormOptimalLaw

__all__ = ["MomentumLaw", "heavy_ball_parameters"]


def heavy_ball_parameters(eigenvalues) -> tuple[float, float]:
    """(γ, μ) of the heavy-ball method for a real positive spectrum in [a, b].

    Parameters
    ----------
    eigenvalues : array_like
        Eigenvalues of P (or of W); they must be real (to 1e-9) and > 0.

    Examples
    --------
    >>> g, mu = heavy_ball_parameters([1.0, 1.0])
    >>> float(g), float(mu)
    (1.0, 0.0)
    """
    lam = np.asarray(eigenvalues, dtype=complex)
    if np.any(np.abs(lam.imag) > 1e-9 * np.abs(lam).max()) or np.any(lam.real <= 0):
        raise MasilcError("heavy ball: needs a real, positive spectrum")
    a, b = float(lam.real.min()), float(lam.real.max())
    ra, rb = np.sqrt(a), np.sqrt(b)
    return 4.0 / (ra + rb) ** 2, ((rb - ra) / (rb + ra)) ** 2


@dataclass(frozen=True)
class MomentumState:
    base: object
    previous: np.ndarray | None  # u_{k-1}, (M, N) (None before the first update)


@dataclass(frozen=True)
class AgentMomentumState:
    base: object
    previous: np.ndarray | None  # u_{j,k-1}, (N,)


@register_law
@dataclass(frozen=True)
class MomentumLaw(Law):
    """Heavy-ball acceleration of a linear ``base`` law with weight μ (see the module doc).

    Parameters
    ----------
    base : LinearLaw
        Norm-optimal (r = 0.01) by default.
    momentum : float
        μ in [0, 1).
    """

    base: Law = NormOptimalLaw()
    momentum: float = 0.0

    name = "momentum"
    linear = False

    def __post_init__(self):
        if not isinstance(self.base, LinearLaw):
            raise MasilcError(f"law 'momentum': base must be a linear law, got {getattr(self.base, 'name', self.base)!r}")
        mu = finite_real(self.momentum, "law 'momentum' momentum", nonnegative=True)
        if mu >= 1:
            raise MasilcError(f"law 'momentum' momentum: must be in [0, 1), got {mu}")
        object.__setattr__(self, "momentum", mu)

    @property
    def needs(self) -> str:
        return self.base.needs

    def init(self, problem, model, *, safeguards=None) -> MomentumState:
        return MomentumState(base=self.base.init(problem, model, safeguards=safeguards), previous=None)

    def step(self, state: MomentumState, k: int, u, y, xi):
        u = np.asarray(u, dtype=float)
        u_base, base = self.base.step(state.base, k, u, y, xi)
        prev = u if state.previous is None else state.previous
        return u_base + self.momentum * (u - prev), MomentumState(base=base, previous=u.copy())

    def agent_state(self, state: MomentumState, j: int) -> AgentMomentumState:
        prev = None if state.previous is None else state.previous[j].copy()
        return AgentMomentumState(base=self.base.agent_state(state.base, j), previous=prev)

    def agent_step(self, agent_state: AgentMomentumState, k: int, u_j, y_j, xi_j):
        u_j = np.asarray(u_j, dtype=float)
        u_base, base = self.base.agent_step(agent_state.base, k, u_j, y_j, xi_j)
        prev = u_j if agent_state.previous is None else agent_state.previous
        return u_base + self.momentum * (u_j - prev), dataclasses.replace(agent_state, base=base, previous=u_j.copy())

    def operator(self, state, k: int):
        return None

    def analysis_operator(self, state, k: int):
        return None

    def base_operator(self, state: MomentumState, k: int):
        """K_j of the base law (the W of the recursion in the module doc)."""
        return self.base.operator(state.base, k)
