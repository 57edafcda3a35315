"""Max-norm ILC: each update minimises the largest predicted error, max_t |e|, on the identified Ĝ_j.

The tolerance a user sets is on max_{j,t} |e_j(t)|; the norm-optimal laws
minimise a 2-norm, whose optimum under an input limit can leave a larger
peak than necessary.  Here agent j, from its own identified lifted matrix
Ĝ_j (eq. 3.1) and its consensus error ξ_j (eq. 3.12), takes the input
change that minimises the largest entry of the predicted residual, with
its inputs kept within ±U::

    Δu_j = argmin_Δ  max_t |γ_k ξ_j(t) − (Ĝ_j Δ)(t)|  +  c_j ‖Δ‖₁
           subject to  |u_j(t) + Δ(t)| <= U,

with c_j = r·‖Ĝ_j‖_∞ / N (r = ``weight``, dimensionless; ‖·‖_∞ the
largest absolute row sum).  The small ℓ1 term picks, among the input
changes that reach the smallest peak (there are many), the least
aggressive one, and keeps an ill-conditioned Ĝ_j from being inverted
(for r·κ_∞(Ĝ_j) < 1 and no active bound the update is γ_k Ĝ_j⁻¹ ξ_j, the
paper's law with the whole lifted matrix as gain).  With Δ = p − q,
p, q >= 0, it is the linear programme::

    minimise   s + c_j Σ (p + q)
    subject to  Ĝ_j (p − q) − s·1 <= γ_k ξ_j,   −Ĝ_j (p − q) − s·1 <= −γ_k ξ_j,
                0 <= p <= U − u_j,   0 <= q <= U + u_j,   s >= 0,

in 2N + 1 variables and 2N inequality rows, solved per agent and update by
scipy's HiGHS (:func:`scipy.optimize.linprog`, ``method="highs"``).
Δ = 0 is always feasible, so every programme has a solution.  Without a
limit (no ``limit`` and no safeguards' ``input_limit``) p and q are
bounded below only.

As in the other laws the update is a function of agent j's own Ĝ_j, u_j
and ξ_j: the law is distributed.  At its fixed point Δ = 0 is optimal,
i.e. (the objective is convex and positively homogeneous in (ξ_j, Δ))
no feasible input change lowers max_t |ξ_j| by more than c_j per unit of
‖Δ‖₁; with a single agent (P = 1) that is the minimax input of the model
within the limit, up to the ℓ1 term.  The law is nonlinear (``operator``
is None); it is forecast by running it on the model.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from masilc._threads import blas_threads
from masilc._validation import finite_real
from masilc.errors import MasilcError
from masilc.laws.base import Law, Schedule, model_part, register_law

__all__ = ["MaxNormLaw", "MaxNormState", "AgentMaxNormState", "constraint_rows", "max_norm_step"]


@dataclass(frozen=True)
class MaxNormState:
    """Per agent: Ĝ_j ``(M, N, N)``, the programme's constraint rows (sparse), c_j ``(M,)``; the bound U (None: no limit)."""

    lifted: np.ndarray
    rows: tuple
    penalty: np.ndarray
    limit: float | None


@dataclass(frozen=True)
class AgentMaxNormState:
    """Agent j's own Ĝ_j ``(N, N)``, its constraint rows, c_j and U."""

    lifted: np.ndarray
    rows: object
    penalty: float
    limit: float | None


def constraint_rows(G):
    """The inequality rows [[Ĝ, −Ĝ, −1], [−Ĝ, Ĝ, −1]] of the programme, ``(2N, 2N+1)`` sparse (see the module doc)."""
    from scipy.sparse import csr_matrix, hstack, vstack   # start-up: not needed to load a scenario

    A = csr_matrix(np.asarray(G, dtype=float))
    ones = csr_matrix(np.ones((A.shape[0], 1)))
    return vstack([hstack([A, -A, -ones]), hstack([-A, A, -ones])], format="csr")


def max_norm_step(G, target, u, penalty: float, limit: float | None, *, rows=None) -> np.ndarray:
    """Δ minimising max_t |target − G Δ| + penalty·‖Δ‖₁ with |u + Δ| <= limit (see the module doc).

    Parameters
    ----------
    G : ndarray, shape (N, N)
        The lifted matrix of one agent.
    target : ndarray, shape (N,)
        γ_k ξ_j.
    u : ndarray, shape (N,)
        The current input u_j (within ±limit).
    penalty : float
        c_j >= 0.
    limit : float or None
        U > 0, or None for no bound.
    rows : sparse matrix, optional
        :func:`constraint_rows` of ``G``, when already built.

    Returns
    -------
    ndarray, shape (N,)
        The input change Δ (u + Δ within ±limit up to the solver's tolerance).

    Raises
    ------
    MasilcError
        If HiGHS reports no optimal solution (it cannot be infeasible: Δ = 0 is feasible).
    """
    from scipy.optimize import linprog   # start-up: scipy.optimize costs ~0.1 s to import

    b = np.asarray(target, dtype=float)
    N = b.shape[0]
    A_ub = constraint_rows(G) if rows is None else rows
    cost = np.concatenate([np.full(2 * N, float(penalty)), [1.0]])
    bounds = np.zeros((2 * N + 1, 2))
    bounds[:, 1] = np.inf
    if limit is not None:
        u = np.asarray(u, dtype=float)
        bounds[:N, 1] = np.maximum(limit - u, 0.0)
        bounds[N:2 * N, 1] = np.maximum(limit + u, 0.0)
    with blas_threads():
        res = linprog(cost, A_ub=A_ub, b_ub=np.concatenate([b, -b]), bounds=bounds, method="highs")
    if res.status != 0 or res.x is None:
        raise MasilcError(f"law 'max-norm': the linear programme of an update failed ({res.message})")
    return res.x[:N] - res.x[N:2 * N]


@register_law
@dataclass(frozen=True)
class MaxNormLaw(Law):
    """Max-norm ILC: the input change with the smallest predicted max_t |e| (see the module doc).

    Parameters
    ----------
    gain : float
        γ > 0: the fraction of ξ_j the update aims to remove.
    schedule : Schedule
        γ_k = γ·φ_k.
    weight : float
        r >= 0, the dimensionless weight of the ℓ1 term c_j = r·‖Ĝ_j‖_∞/N.
    limit : float, optional
        U > 0; by default the safeguards' input limit; without either, no bound.
    """

    gain: float = 1.0
    schedule: Schedule = Schedule()
    weight: float = 1e-4
    limit: float | None = None

    name = "max-norm"
    needs = "lifted"
    linear = False

    def __post_init__(self):
        object.__setattr__(self, "gain", finite_real(self.gain, "law 'max-norm' gain", positive=True))
        if not isinstance(self.schedule, Schedule):
            object.__setattr__(self, "schedule", Schedule.from_dict(self.schedule))
        object.__setattr__(self, "weight", finite_real(self.weight, "law 'max-norm' weight", nonnegative=True))
        if self.limit is not None:
            object.__setattr__(self, "limit", finite_real(self.limit, "law 'max-norm' limit", positive=True))

    def gain_at(self, k: int) -> float:
        """γ_k = gain · φ_k."""
        return self.gain * self.schedule.factor(k)

    def init(self, problem, model, *, safeguards=None) -> MaxNormState:
        G = model_part(self, model, problem)
        limit = self.limit if self.limit is not None else (None if safeguards is None else safeguards.input_limit)
        u0 = np.asarray(problem.u0, dtype=float)
        if limit is not None and np.abs(u0).max() > limit:
            raise MasilcError(f"law 'max-norm': u0 reaches {np.abs(u0).max():.4g}, beyond the limit {limit:g}")
        row_sums = np.abs(G).sum(axis=2).max(axis=1)
        if np.any(row_sums == 0):
            raise MasilcError(f"lifted: agent {int(np.argmax(row_sums == 0)) + 1} has an all-zero identified G_j")
        penalty = self.weight * row_sums / G.shape[1]
        return MaxNormState(lifted=G, rows=tuple(constraint_rows(G[j]) for j in range(G.shape[0])), penalty=penalty,
                            limit=None if limit is None else float(limit))

    def agent_state(self, state: MaxNormState, j: int) -> AgentMaxNormState:
        return AgentMaxNormState(lifted=state.lifted[j], rows=state.rows[j], penalty=float(state.penalty[j]),
                                 limit=state.limit)

    def agent_step(self, agent_state: AgentMaxNormState, k: int, u_j, y_j, xi_j):
        u_j = np.asarray(u_j, dtype=float)
        target = self.gain_at(k) * np.asarray(xi_j, dtype=float)
        delta = max_norm_step(agent_state.lifted, target, u_j, agent_state.penalty, agent_state.limit,
                              rows=agent_state.rows)
        u_next = u_j + delta
        if agent_state.limit is not None:   # the solver's tolerance: never a hair beyond U
            u_next = np.clip(u_next, -agent_state.limit, agent_state.limit)
        return u_next, agent_state

    def step(self, state: MaxNormState, k: int, u, y, xi):
        u = np.asarray(u, dtype=float)
        out = np.empty_like(u)
        for j in range(u.shape[0]):
            out[j], _ = self.agent_step(self.agent_state(state, j), k, u[j], y[j], xi[j])
        return out, state

    def operator(self, state, k: int):
        return None

    def analysis_operator(self, state, k: int):
        return None
