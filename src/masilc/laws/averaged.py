"""Iterate averaging (Polyak–Ruppert) around any law: the noise averaged out of the learned input.

Under measurement noise v_k (Assumption 4) the consensus error a law sees
is ξ_k = P(e_k − v_k), so with an accurate model (Ĝ_j K_j ≈ I) the true
error of a constant-gain law obeys

    e_{k+1} = e_k − γ A (e_k − v_k),    A = blkdiag(G_j K_j)(P ⊗ I),

and settles at a floor ∝ χ (Theorem 4).  A decreasing scalar gain
γ_k = c/(k + k0) averages the noise only in the modes with c·λ > 1/2 (λ
an eigenvalue of P) and costs a factor for the spread of P's spectrum.
Averaging the *iterates* instead does not depend on the spectrum: summing
the recursion over k = s..n−1,

    ē = (1/(n − s)) Σ_{k=s}^{n−1} e_k = v̄ − A⁻¹ (e_n − e_s) / (γ (n − s)),

so the error of the averaged input ū = mean(u_s, ..., u_n) (the plant is
linear in u: e(ū) is the mean of the e_k) is the mean of the measurement
noise over the averaged trials, of standard deviation χ/√(n − s) per
sample, plus a term that falls as 1/(n − s) (Polyak and Juditsky 1992;
for a constant gain on a linear recursion the same holds).  The same sum
gives the same conclusion for the heavy-ball recursion of
:mod:`masilc.laws.momentum`, and for a projected law the average stays
within the input limit (the box is convex).

:class:`AveragedLaw` runs its ``base`` law unchanged and keeps, per agent,
the running sum of the base law's iterates u_{j,k}, k = ``start`` ..
``final``; the update k = final − 1 returns the average ū_j instead of
u_{j,final}, so trial ``final`` runs it; every later update holds ū_j (the
learning is over).  Each agent averages its own inputs: the law stays
distributed.  It is nonlinear in the sense of :mod:`masilc.laws.base`
(``operator`` is None); before ``final`` it equals its base, whose
operator :meth:`AveragedLaw.analysis_operator` hands to the analysis.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from masilc._validation import positive_int
from masilc.errors import MasilcError
from masilc.laws.base import Law, register_law
from masilc.laws.reciprocal import ReciprocalIOCPLaw

__all__ = ["AveragedLaw", "AveragedState"]


@dataclass(frozen=True)
class AveragedState:
    """The base law's state and the running sum of its iterates.

    Attributes
    ----------
    base : object
        The base law's state (all agents, or agent j's on the per-agent path).
    total : ndarray, shape (M, N) or (N,), or None
        Σ u_k over the iterates averaged so far (None before ``start``).
    count : int or None
        How many iterates ``total`` holds.
    """

    base: object
    total: np.ndarray | None = None
    count: int | None = None


@register_law
@dataclass(frozen=True)
class AveragedLaw(Law):
    """Run ``base``, and send the average of its iterates u_start..u_final at trial ``final`` (module doc).

    Parameters
    ----------
    base : Law
        The law whose iterates are averaged (the paper's by default).
    start : int
        s >= 0, the first iterate u_s in the average.
    final : int
        n >= 1 (and >= s): the trial that runs the average ū = mean(u_s..u_n);
        usually the number of learning iterations K.
    """

    base: Law = field(default_factory=ReciprocalIOCPLaw)
    start: int = 0
    final: int = 1

    name = "averaged"
    linear = False

    def __post_init__(self):
        if not isinstance(self.base, Law):
            raise MasilcError(f"law 'averaged': base must be a law, got {type(self.base).__name__}")
        start = positive_int(self.start, "law 'averaged' start", minimum=0)
        final = positive_int(self.final, "law 'averaged' final", minimum=1)
        if start > final:
            raise MasilcError(f"law 'averaged': start = {start} is after final = {final}; "
                              "the average needs start <= final")
        object.__setattr__(self, "start", start)
        object.__setattr__(self, "final", final)

    @property
    def needs(self) -> str:
        return self.base.needs

    def init(self, problem, model, *, safeguards=None) -> AveragedState:
        return AveragedState(base=self.base.init(problem, model, safeguards=safeguards))

    def _advance(self, state: AveragedState, k: int, u, u_base, base_state):
        """Add the iterates of update k to the running sum; the input to send next."""
        total, count = state.total, state.count
        if k >= self.start:   # u_k, the iterate this trial ran
            total = u.copy() if total is None else total + u
            count = 1 if count is None else count + 1
        nxt = u_base
        if k + 1 == self.final:   # u_final joins the average, which is sent instead
            total = u_base.copy() if total is None else total + u_base
            count = 1 if count is None else count + 1
            nxt = total / count
        return nxt, dataclasses.replace(state, base=base_state, total=total, count=count)

    def step(self, state: AveragedState, k: int, u, y, xi):
        u = np.asarray(u, dtype=float)
        if k >= self.final:
            return u.copy(), state   # the average is sent; learning is over
        u_base, base = self.base.step(state.base, k, u, y, xi)
        return self._advance(state, k, u, np.asarray(u_base, dtype=float), base)

    def agent_state(self, state: AveragedState, j: int) -> AveragedState:
        return AveragedState(base=self.base.agent_state(state.base, j),
                             total=None if state.total is None else state.total[j].copy(), count=state.count)

    def agent_step(self, agent_state: AveragedState, k: int, u_j, y_j, xi_j):
        u_j = np.asarray(u_j, dtype=float)
        if k >= self.final:
            return u_j.copy(), agent_state
        u_base, base = self.base.agent_step(agent_state.base, k, u_j, y_j, xi_j)
        return self._advance(agent_state, k, u_j, np.asarray(u_base, dtype=float), base)

    def operator(self, state, k: int):
        return None

    def analysis_operator(self, state: AveragedState, k: int):
        """The base law's K_j: the averaged law equals its base before ``final``."""
        return self.base.analysis_operator(state.base, k)
