"""Input constraints by projection: every input stays within the input limit U.

Wrapped around a linear ``base`` law, the update of agent j is

* constrained norm-optimal (base :class:`~masilc.laws.optimal.NormOptimalLaw`):
  the box-constrained least squares

      Δu_j = argmin ‖γ_k ξ_j − Ĝ_j Δ‖² + r‖Δ‖²   subject to |u_j(t) + Δ(t)| <= U,

  solved per agent and iteration as the box-constrained quadratic programme
  min ½ΔᵀH_jΔ − b_jᵀΔ, H_j = Ĝ_jᵀĜ_j + r I, b_j = γ_k Ĝ_jᵀ ξ_j
  (:func:`masilc.numerics.boxqp.box_qp`, an active-set method started
  from H_j⁻¹ b_j with H_j⁻¹ computed once in ``init``; :func:`scipy.optimize.lsq_linear`,
  bounded-variable least squares, if it does not end); without an active
  bound it is the norm-optimal update exactly, at the cost of one product;
* any other base (paper, P/PD-type, gradient, momentum): the projected step
  u_{j,k+1} = clip(u_{j,k} + Δu_j, −U, U).

So the campaign never has to stop for the input limit: no input beyond U is
ever proposed.  The law is nonlinear (``operator`` is None); while no bound
is active it equals its base, whose operator :meth:`ConstrainedLaw.analysis_operator`
hands to the analysis.  U is the ``limit`` field, or the safeguards'
``input_limit`` when ``limit`` is not given.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from masilc._threads import blas_threads
from masilc._validation import finite_real
from masilc.errors import MasilcError
from masilc.laws.base import Law, register_law
from masilc.laws.optimal import NormOptimalLaw
from masilc.numerics.boxqp import BoxQPNotConverged, box_qp

__all__ = ["ConstrainedLaw", "ConstrainedState", "respects_limit"]


@dataclass(frozen=True)
class ConstrainedState:
    """The base law's state, the bound U and (norm-optimal base) the least-squares data.

    The same type serves all M agents and one agent j (:meth:`ConstrainedLaw.agent_state`,
    agent j's base state and rows).  ``lifted`` ``(M, 2N, N)`` (one agent: ``(2N, N)``):
    [Ĝ_j; √r I]; ``hessian`` ``(M, N, N)`` (``(N, N)``): H_j = Ĝ_jᵀĜ_j + r I and
    ``inverse`` H_j⁻¹ (None for another base, or for a singular H_j).
    """

    base: object
    limit: float
    lifted: np.ndarray | None
    hessian: np.ndarray | None = None
    inverse: np.ndarray | None = None


@register_law
@dataclass(frozen=True)
class ConstrainedLaw(Law):
    """A linear law whose inputs are kept within ±U by projection (see the module doc).

    Parameters
    ----------
    base : Law
        The unconstrained law (norm-optimal with r = 0.01 by default).
    limit : float, optional
        U > 0; by default the safeguards' input limit.
    """

    base: Law = NormOptimalLaw()
    limit: float | None = None

    name = "constrained"
    linear = False

    def __post_init__(self):
        if not isinstance(self.base, Law) or isinstance(self.base, ConstrainedLaw):
            raise MasilcError(f"law 'constrained': base must be an unconstrained law, got {getattr(self.base, 'name', self.base)!r}")
        if self.limit is not None:
            object.__setattr__(self, "limit", finite_real(self.limit, "law 'constrained' limit", positive=True))

    @property
    def needs(self) -> str:  # what the base needs (lifted for the norm-optimal projection)
        return self.base.needs

    @property
    def least_squares(self) -> bool:
        return isinstance(self.base, NormOptimalLaw)

    def init(self, problem, model, *, safeguards=None) -> ConstrainedState:
        limit = self.limit if self.limit is not None else (None if safeguards is None else safeguards.input_limit)
        if limit is None:
            raise MasilcError("law 'constrained': needs a limit, or safeguards with an input_limit")
        u0 = np.asarray(problem.u0)
        if np.abs(u0).max() > limit:
            raise MasilcError(f"law 'constrained': u0 reaches {np.abs(u0).max():.4g}, beyond the limit {limit:g}")
        base = self.base.init(problem, model, safeguards=safeguards)
        lifted = hessian = inverse = None
        if self.least_squares:
            G = np.asarray(model.lifted, dtype=float)
            N = G.shape[1]
            root = np.sqrt(self.base.weight) * np.eye(N)
            lifted = np.stack([np.vstack([G[j], root]) for j in range(G.shape[0])])
            with blas_threads():
                hessian = np.einsum("jts,jtr->jsr", G, G) + self.base.weight * np.eye(N)[None]
                try:
                    np.linalg.cholesky(hessian)       # positive definite, or r = 0 with a singular Ĝ_j
                    inverse = np.linalg.inv(hessian)
                except np.linalg.LinAlgError:         # then bounded least squares solves it
                    hessian = inverse = None
        return ConstrainedState(base=base, limit=float(limit), lifted=lifted, hessian=hessian, inverse=inverse)

    def agent_state(self, state: ConstrainedState, j: int) -> ConstrainedState:
        return ConstrainedState(base=self.base.agent_state(state.base, j), limit=state.limit,
                                lifted=None if state.lifted is None else state.lifted[j],
                                hessian=None if state.hessian is None else state.hessian[j],
                                inverse=None if state.inverse is None else state.inverse[j])

    def agent_step(self, agent_state: ConstrainedState, k: int, u_j, y_j, xi_j):
        U = agent_state.limit
        u_j = np.asarray(u_j, dtype=float)
        if agent_state.lifted is None:
            u_free, base = self.base.agent_step(agent_state.base, k, u_j, y_j, xi_j)
            return np.clip(u_free, -U, U), dataclasses.replace(agent_state, base=base)
        A = agent_state.lifted
        N = u_j.shape[0]
        target = np.concatenate([self.base.gain_at(k) * np.asarray(xi_j, dtype=float), np.zeros(N)])
        lower, upper = -U - u_j, U - u_j
        lower, upper = np.minimum(lower, 0.0), np.maximum(upper, 0.0)  # u_j itself is within ±U
        if agent_state.hessian is not None:
            G = A[:N]
            with blas_threads():
                try:
                    step = box_qp(agent_state.hessian, G.T @ target[:N], lower, upper, inverse=agent_state.inverse)
                except BoxQPNotConverged:
                    step = None
            if step is not None:
                return np.clip(u_j + step, -U, U), agent_state
        from scipy.optimize import lsq_linear   # start-up: scipy.optimize costs ~0.1 s to import

        with blas_threads():   # after the import: the cap covers the BLAS it loads
            sol = lsq_linear(A, target, bounds=(lower, upper), method="bvls" if N <= 400 else "trf",
                             tol=1e-12, lsq_solver="exact")
        return np.clip(u_j + sol.x, -U, U), agent_state

    def step(self, state: ConstrainedState, k: int, u, y, xi):
        if state.lifted is None:
            u_free, base = self.base.step(state.base, k, u, y, xi)
            return np.clip(u_free, -state.limit, state.limit), dataclasses.replace(state, base=base)
        out = np.empty_like(np.asarray(u, dtype=float))
        with blas_threads():   # one cap for the M least-squares problems
            for j in range(out.shape[0]):
                out[j], _ = self.agent_step(self.agent_state(state, j), k, u[j], y[j], xi[j])
        return out, state

    def operator(self, state, k: int):
        return None

    def analysis_operator(self, state: ConstrainedState, k: int):
        """The base law's K_j: the constrained law's operator while no bound is active."""
        return self.base.operator(state.base, k)


def respects_limit(law) -> bool:
    """Whether ``law`` (through its wrappers) projects its inputs onto an input limit."""
    while isinstance(law, Law):
        if isinstance(law, ConstrainedLaw):
            return True
        law = getattr(law, "base", None)
    return False
