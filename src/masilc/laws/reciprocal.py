"""The distributed ILC law with the reciprocal IOCP as learning gain.

Consensus error (eq. 3.12), for agent j at time t+1::

    ξ_j(t+1) = Σ_i a_{j,i} (y_i(t+1) − y_j(t+1)) + s_j (y_d(t+1) − y_j(t+1))

and the update (eqs. 3.14 and 4.16), here with a gain γ_k (γ_k = 1 is the
paper's law exactly)::

    u_{j,k+1}(t) = u_{j,k}(t) + γ_k ξ_{j,k}(t+1) / ĝ_j(t),    t = 0..N-1.

Signals use masilc's convention: ``u[j, t]`` at t = 0..N-1 and
``y[j, i] = y_j(i+1)``, so ξ[j, t] (= ξ_j(t+1)) and ĝ[j, t] line up
index by index.

Two paths give the same numbers, bit for bit: :func:`agent_consensus_error`
and :func:`agent_update` need only one agent's own data and its
neighbours' outputs (what a hardware loop on one agent has);
:func:`consensus_error` and :meth:`ReciprocalIOCPLaw.step` do all agents at
once (eq. 3.12 row by row, summed as one agent sums it:
:mod:`masilc.system.consensus`; algebraically ξ = P e, eq. 3.18);
:meth:`ReciprocalIOCPLaw.agent_step` is the law's own per-agent path.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from masilc.errors import MasilcError
from masilc.laws.base import register_law
from masilc.laws.linear import LinearLaw
from masilc.system.consensus import consensus_sum, topology_consensus
from masilc.system.topology import Topology

__all__ = ["consensus_error", "agent_consensus_error", "agent_update", "ReciprocalIOCPLaw"]


def consensus_error(outputs: np.ndarray, reference: np.ndarray, topology: Topology) -> np.ndarray:
    """ξ for all agents, eq. 3.12 term by term (algebraically ξ = P e with e = y_d − y, eq. 3.18).

    Evaluated by :func:`masilc.system.consensus.topology_consensus`: each
    row in the order an agent sums its own (its neighbours' terms
    a_{j,i} (y_i − y_j) by sender, then s_j (y_d − y_j)), so a deployed
    agent's ξ_j is this row bit for bit, and y_d is read for the pinned
    agents only.  It vanishes exactly when every y_j equals y_d, whatever
    the rounding of a Laplacian typed in decimals (0.7 = 0.2 + 0.5).

    Parameters
    ----------
    outputs : ndarray, shape (M, N)
    reference : ndarray, shape (N,)
        y_d(t), t = 1..N.
    topology : Topology

    Returns
    -------
    ndarray, shape (M, N)
    """
    return topology_consensus(outputs, reference, topology)


def agent_consensus_error(own_output, neighbour_outputs, neighbour_weights, pinning: float, reference) -> np.ndarray:
    """ξ_j for one agent, eq. 3.12, from its own and its neighbours' outputs.

    The same sums, in the same order, as row j of :func:`consensus_error`
    when the neighbours come in ascending order (as
    :meth:`~masilc.system.topology.Topology.neighbours` gives them): bit for bit.

    Parameters
    ----------
    own_output : array_like, shape (N,)
        y_j.
    neighbour_outputs : array_like, shape (k, N)
        y_i of the k agents that agent j receives from.
    neighbour_weights : array_like, shape (k,)
        a_{j,i} >= 0.
    pinning : float
        s_j (0 if agent j does not see the leader).
    reference : array_like, shape (N,), or None
        y_d; only read when ``pinning`` > 0.

    Returns
    -------
    ndarray, shape (N,)
    """
    y = np.asarray(own_output, dtype=float)
    Yn = np.asarray(neighbour_outputs, dtype=float).reshape(-1, y.shape[0])
    w = np.asarray(neighbour_weights, dtype=float).reshape(-1)
    if w.shape[0] != Yn.shape[0]:
        raise MasilcError(f"neighbour_weights: expected {Yn.shape[0]} weights, got {w.shape[0]}")
    q = Yn.shape[0]
    return consensus_sum(y[None, :], np.zeros(q, dtype=np.intp), np.arange(q), w, Yn, np.array([float(pinning)]),
                         reference if pinning else None)[0]


def agent_update(u, xi, iocp) -> np.ndarray:
    """One agent's update, eq. 3.14: ``u + ξ / ĝ`` (element by element over t)."""
    return np.asarray(u, dtype=float) + np.asarray(xi, dtype=float) / np.asarray(iocp, dtype=float)


@register_law
@dataclass(frozen=True)
class ReciprocalIOCPLaw(LinearLaw):
    """The paper's law with a gain: u_{j,k+1}(t) = u_{j,k}(t) + γ_k ξ_{j,k}(t+1) / ĝ_j(t).

    With γ_k = 1 this is eq. 3.14 (noise-free IOCPs) and eq. 4.16 (IOCPs
    averaged over Q noisy experiments) exactly: K_j = diag(1/ĝ_j) is the
    H(t) of eq. 3.19.  A decreasing schedule γ_k = γ/(1 + k/k0)^a averages
    the measurement noise out instead of leaving the error floor of
    Theorem 4.  Needs the identified IOCPs only.

    Parameters
    ----------
    gain : float
        γ > 0 (1 by default).
    schedule : Schedule
        γ_k = γ φ_k; constant by default.

    Examples
    --------
    >>> import numpy as np
    >>> from masilc import ILCProblem, Topology
    >>> problem = ILCProblem(np.array([1.0, 1.0]), Topology([[0.0]], [1.0]), u0=0.0)
    >>> law = ReciprocalIOCPLaw()
    >>> state = law.init(problem, np.array([[2.0, 2.0]]))
    >>> y = np.zeros((1, 2))
    >>> xi = consensus_error(y, problem.reference, problem.topology)
    >>> u_next, state = law.step(state, 0, np.zeros((1, 2)), y, xi)
    >>> u_next
    array([[0.5, 0.5]])
    """

    name = "paper"
    needs = "iocp"

    def build(self, problem, part) -> np.ndarray:
        g = part
        if np.any(g == 0):
            j, t = np.argwhere(g == 0)[0]
            raise MasilcError(f"iocp: zero IOCP for agent {j + 1} at t = {t}; its reciprocal gain is undefined")
        return 1.0 / g

    def learning_gains(self, state) -> np.ndarray:
        """The diagonal learning gains 1/ĝ ``(M, N)`` at γ = 1."""
        return state.operators
