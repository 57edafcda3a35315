"""Perturbation designs that need fewer trials than N + 1: comb and random.

Both perturb several time steps in one trial and estimate a band of w
Markov parameters per row of G_j by least squares
(:class:`~masilc.identification.banded.BandedLeastSquares`).  One
experiment is the base trial u0 (eq. 3.2) and L perturbed trials; Q
experiments repeat it (Remark 4), Q·(L+1) trials in all against the
paper's Q·(N+1).

**Comb** (spacing L, bandwidth w = L).  Trial r = 0..L−1 applies
``u0 + δ_s`` at every s ≡ r (mod L).  Each window [t−L+1, t] holds exactly
one perturbed time per trial, so row t is solved exactly by differences:
``Ĝ[t, s] = (y_r[t] − y_0[t]) / δ_s`` with r = s mod L — the paper's
eq. 3.5 applied to a comb.  By causality, the earlier teeth s − mL (m ≥ 1)
of the same trial act on y_r[t] too, so

    Ĝ[t, s] = G[t, s] + Σ_{m ≥ 1, s − mL ≥ 0} (δ_{s−mL} / δ_s) G[t, s − mL],   0 <= t − s < L,

and entries with t − s ≥ L are set to zero.  **Exact** when the Markov
parameters vanish beyond the lag (G[t, s] = 0 for t − s ≥ L), e.g. an
agent whose state dies out in fewer than L steps.  **Biased** otherwise,
by the aliased sum above: the sign of the bias of ĝ(t) = Ĝ[t, t] is the
sign of Σ_{m≥1} G[t, t − mL].  For an LTI agent with Markov parameters
h_k = c A^k b and constant δ, ĝ(t) − g = Σ_{m=1}^{⌊t/L⌋} h_{mL}: an
overestimate when the impulse response is positive (the law's gain 1/ĝ is
then too small: slower, not unstable), and for x+ = a x + b u, y = c x the
closed form c b a^L (1 − a^{L⌊t/L⌋}) / (1 − a^L), of the sign of a^L.  Its
size is at most Σ_{k ≥ L} |h_k|, so it falls geometrically with L for a
stable agent.  With L = N the comb is the paper's design (same inputs) and
the least-squares estimate coincides with eq. 3.5 without noise.

**Random** (R trials, bandwidth w <= R).  Trial i applies ``u0 + δ ⊙ s_i``
with independent s_i(t) uniform in [−1, 1] at every time step (so no trial
leaves the allowed deviation δ).  For a lag below w it is exact (for almost
every draw, R >= w).  Beyond it the
unmodelled inputs are independent of the window's regressors, so the
least-squares error has mean zero over designs: no systematic bias, but an
extra variance of about ``Σ_{t−s ≥ w} G[t, s]²/R`` per parameter (the comb
turns the same tail into a deterministic bias of known sign).

Under noise (eq. 4.2) the least squares uses every trial: for row t, the
trials perturbed only after t are replicates of the base trial (causality),
so the estimate of ĝ(t) has variance between χ²/δ² and Theorem 3's 2χ²/δ².
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np

from masilc._validation import per_agent_time, positive_int
from masilc.errors import IdentificationError, MasilcError

if TYPE_CHECKING:   # imported by the methods that estimate: reading a scenario needs none of them
    from masilc.identification.model import DesignResult
    from masilc.identification.session import FixedSession

__all__ = ["CombDesign", "RandomDesign", "PerturbationPlan", "check_assumption2"]


@dataclass(frozen=True)
class PerturbationPlan:
    """The trials of a comb or random design for a given u0.

    Attributes
    ----------
    u0 : ndarray, shape (M, N)
    delta : ndarray, shape (M, N)
    signs : ndarray, shape (L, N)
        The perturbation pattern of the L perturbed trials of one experiment
        (0 or 1 for a comb, in [−1, 1] for a random design); the same for every agent.
    repeats : int
        Q.
    bandwidth : int
    method : str
    """

    u0: np.ndarray
    delta: np.ndarray
    signs: np.ndarray
    repeats: int
    bandwidth: int
    method: str

    @property
    def n_trials(self) -> int:
        """Q·(L+1)."""
        return self.repeats * (self.signs.shape[0] + 1)

    def trial_input(self, i: int) -> np.ndarray:
        """Input ``(M, N)`` of trial i (experiment after experiment: base, then the L perturbed)."""
        if not 0 <= i < self.n_trials:
            raise MasilcError(f"trial index: expected 0..{self.n_trials - 1}, got {i}")
        s = i % (self.signs.shape[0] + 1)
        if s == 0:
            return self.u0.copy()
        return self.u0 + self.delta * self.signs[s - 1][None, :]

    def inputs(self) -> np.ndarray:
        """All inputs ``(Q·(L+1), M, N)``."""
        return np.stack([self.trial_input(i) for i in range(self.n_trials)])

    def max_abs_input(self) -> float:
        """The largest |u| any trial sends."""
        return float(np.max(np.abs(self.u0) + self.delta))

    def estimate(self, outputs, *, zero_tolerance: float = 1e-8) -> DesignResult:
        """The least-squares band from the measured outputs of :meth:`inputs`."""
        # start-up: reading a scenario needs the design, not its estimator
        from masilc.identification.banded import BandedLeastSquares

        Y = np.asarray(outputs, dtype=float)
        if Y.shape != (self.n_trials, *self.u0.shape):
            raise MasilcError(f"outputs: expected shape ({self.n_trials}, {self.u0.shape[0]}, "
                              f"{self.u0.shape[1]}), got {Y.shape}")
        if not np.all(np.isfinite(Y)):
            raise MasilcError("outputs: non-finite values")
        est = BandedLeastSquares(self.u0, self.bandwidth)
        est.add(self.inputs(), Y)
        details = {"spacing": int(self.signs.shape[0]), "bandwidth": self.bandwidth, "repeats": self.repeats,
                   "trials": self.n_trials}
        result = est.design_result(method=self.method, trials=self.n_trials, delta=self.delta, base_output=Y[0],
                                   details=details)
        check_assumption2(result.iocp, result.lifted, zero_tolerance)
        return replace(result, estimator=est)  # for online refinement; not saved with the result


def check_assumption2(iocp, lifted, zero_tolerance: float = 1e-8) -> None:
    """Raise :class:`IdentificationError` for a zero or near-zero identified IOCP."""
    scale = np.abs(lifted).max(axis=(1, 2))[:, None]
    small = np.abs(iocp) <= zero_tolerance * scale
    if np.any(small):
        j, t = np.argwhere(small)[0]
        raise IdentificationError(
            f"agent {j + 1}, t = {t}: identified IOCP c(t+1)b(t) = {iocp[j, t]:.3g} is zero or near zero; "
            "Assumption 2 requires it to be nonzero")


def _session(plan: PerturbationPlan, zero_tolerance: float) -> FixedSession:
    # start-up: reading a scenario needs the design, not its estimator
    from masilc.identification.session import FixedSession

    lower = plan.u0 - plan.delta if plan.signs.min() < 0 else plan.u0
    envelope = np.maximum(np.abs(lower), np.abs(plan.u0 + plan.delta))
    return FixedSession(plan, lambda Y: plan.estimate(Y, zero_tolerance=zero_tolerance), envelope)


def _common(u0, delta, n_agents, horizon):
    u0 = np.asarray(u0, dtype=float)
    if u0.ndim == 2:
        n_agents, horizon = u0.shape
    if n_agents is None or horizon is None:
        raise MasilcError("u0: a scalar or (N,) u0 needs n_agents and horizon")
    u0 = per_agent_time(u0, n_agents, horizon, "u0")
    delta = per_agent_time(delta, n_agents, horizon, "delta")
    if np.any(delta <= 0):
        raise MasilcError(f"delta: the maximum allowable control deviation must be > 0, got {delta.min()}")
    return u0, delta


@dataclass(frozen=True)
class CombDesign:
    """Comb design: L + 1 trials per experiment, band w = L (see the module doc).

    Parameters
    ----------
    spacing : int
        L >= 1 (L = N: the paper's N-step inputs).
    delta : float or array_like
        δ > 0: scalar, ``(N,)`` or ``(M, N)``.
    repeats : int
        Q >= 1.
    """

    spacing: int
    delta: object = 1.0
    repeats: int = 1

    method = "comb"

    def __post_init__(self):
        positive_int(self.spacing, "spacing L")
        positive_int(self.repeats, "repeats Q")

    def plan(self, u0, *, n_agents: int | None = None, horizon: int | None = None) -> PerturbationPlan:
        u0, delta = _common(u0, self.delta, n_agents, horizon)
        N = u0.shape[1]
        L = self.spacing
        if L > N:
            raise MasilcError(f"spacing L: must be <= N = {N}, got {L}")
        signs = (np.arange(N)[None, :] % L == np.arange(L)[:, None]).astype(float)
        return PerturbationPlan(u0=u0, delta=delta, signs=signs, repeats=self.repeats, bandwidth=L, method="comb")


    def session(self, u0, *, zero_tolerance: float = 1e-8) -> FixedSession:
        """The trial-by-trial run of this design for base input u0 ``(M, N)``."""
        return _session(self.plan(u0), zero_tolerance)

    def n_trials(self, horizon: int) -> int:
        return self.repeats * (min(self.spacing, horizon) + 1)

    def to_dict(self) -> dict:
        return {"method": "comb", "spacing": self.spacing, "repeats": self.repeats}


@dataclass(frozen=True)
class RandomDesign:
    """Random design: R + 1 trials per experiment, band w <= R (see the module doc).

    Parameters
    ----------
    trials : int
        R >= 1 perturbed trials.
    bandwidth : int, optional
        w <= R (default R).
    delta : float or array_like
    repeats : int
    seed : int
        Seed of the signs (``numpy.random.default_rng(seed)``).
    """

    trials: int
    bandwidth: int | None = None
    delta: object = 1.0
    repeats: int = 1
    seed: int = 0

    method = "random"

    def __post_init__(self):
        positive_int(self.trials, "trials R")
        positive_int(self.repeats, "repeats Q")
        positive_int(self.seed, "seed", minimum=0)
        if self.bandwidth is not None:
            positive_int(self.bandwidth, "bandwidth w")
            if self.bandwidth > self.trials:
                raise MasilcError(f"bandwidth w: must be <= trials R = {self.trials}, got {self.bandwidth}")

    def plan(self, u0, *, n_agents: int | None = None, horizon: int | None = None) -> PerturbationPlan:
        u0, delta = _common(u0, self.delta, n_agents, horizon)
        N = u0.shape[1]
        w = min(self.trials if self.bandwidth is None else self.bandwidth, N)
        signs = np.random.default_rng(self.seed).uniform(-1.0, 1.0, size=(self.trials, N))
        return PerturbationPlan(u0=u0, delta=delta, signs=signs, repeats=self.repeats, bandwidth=w, method="random")


    def session(self, u0, *, zero_tolerance: float = 1e-8) -> FixedSession:
        """The trial-by-trial run of this design for base input u0 ``(M, N)``."""
        return _session(self.plan(u0), zero_tolerance)

    def n_trials(self, horizon: int) -> int:
        return self.repeats * (self.trials + 1)

    def to_dict(self) -> dict:
        return {"method": "random", "trials": self.trials, "bandwidth": self.bandwidth, "repeats": self.repeats,
                "seed": self.seed}
