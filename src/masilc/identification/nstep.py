"""N-step identification of the IOCPs from trials (Theorems 1 and 3, Remark 4).

Experiment q (q = 1..Q) runs a base trial with ``u0`` (eq. 3.2/4.3) and N
perturbed trials, trial ``t`` using ``u0 + δ_t e_t`` (eqs. 3.4-3.10 and
4.5-4.13). The output difference of trial t is ``δ_t`` times column t of
the lifted matrix G_j (eq. 3.1) plus noise, so

    ĝ_j(t) = (1/Q) Σ_q (y^q_{j,t}(t+1) - y^q_{j,0}(t+1)) / δ_{j,t}

is the IOCP estimate of Remark 4 (exact without noise, Theorem 1), with
single-experiment variance 2χ²/δ² (Theorem 3), and the whole difference
gives the identified lifted matrix Ĝ_j.

The plan (which inputs to apply) and the estimate (what the outputs say)
are pure functions, so hardware runs can apply the plan one trial at a
time; :func:`identify` runs the whole plan on a plant in one batch.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from masilc._validation import as_float_array, check_shape, per_agent_time, positive_int
from masilc.errors import IdentificationError, MasilcError
from masilc.system.plant import Plant, run_trials

__all__ = ["IdentificationPlan", "IdentificationResult", "plan_identification", "estimate_iocp", "identify"]


@dataclass(frozen=True)
class IdentificationPlan:
    """The identification experiments: Q·(N+1) trials.

    Attributes
    ----------
    u0 : ndarray, shape (M, N)
        Base input of Step 0.
    delta : ndarray, shape (M, N)
        Maximum allowable control deviation δ_{j,t} > 0 (δ = 1 is Theorem 1).
    repeats : int
        Q, the number of repeated experiments (Remark 4).
    """

    u0: np.ndarray
    delta: np.ndarray
    repeats: int

    @property
    def n_agents(self) -> int:
        return self.u0.shape[0]

    @property
    def horizon(self) -> int:
        return self.u0.shape[1]

    @property
    def n_trials(self) -> int:
        """Q·(N+1) plant trials."""
        return self.repeats * (self.horizon + 1)

    def experiment_inputs(self) -> np.ndarray:
        """Inputs of one experiment, ``(N+1, M, N)``: the base trial, then trial t = 0..N-1."""
        M, N = self.u0.shape
        U = np.broadcast_to(self.u0, (N + 1, M, N)).copy()
        t = np.arange(N)
        U[1 + t, :, t] += self.delta.T
        return U

    def trial_input(self, i: int) -> np.ndarray:
        """The input ``(M, N)`` of trial ``i`` of ``inputs()``, without building the rest."""
        if not 0 <= i < self.n_trials:
            raise MasilcError(f"trial index: expected 0..{self.n_trials - 1}, got {i}")
        u = self.u0.copy()
        s = i % (self.horizon + 1)
        if s:
            u[:, s - 1] += self.delta[:, s - 1]
        return u

    def inputs(self) -> np.ndarray:
        """All inputs, ``(Q·(N+1), M, N)``, experiment after experiment."""
        return np.tile(self.experiment_inputs(), (self.repeats, 1, 1))


def plan_identification(u0, delta=1.0, repeats: int = 1, *, n_agents: int | None = None,
                        horizon: int | None = None) -> IdentificationPlan:
    """Build and validate an :class:`IdentificationPlan`.

    Parameters
    ----------
    u0 : array_like
        ``(M, N)`` base inputs; a scalar or ``(N,)`` needs ``n_agents`` and ``horizon``.
    delta : float or array_like
        δ: a scalar, ``(N,)`` per time step, or ``(M, N)`` per agent and time; > 0.
    repeats : int
        Q >= 1.
    """
    Q = positive_int(repeats, "repeats Q")
    u0 = as_float_array(u0, "u0", ndim=(0, 1, 2))
    if u0.ndim == 2:
        M, N = u0.shape
    else:
        if n_agents is None or horizon is None:
            raise MasilcError("u0: a scalar or (N,) u0 needs n_agents and horizon")
        M, N = positive_int(n_agents, "n_agents M"), positive_int(horizon, "horizon N")
    if N < 1 or M < 1:
        raise MasilcError(f"u0: expected shape (M, N) with M, N >= 1, got {u0.shape}")
    u0 = per_agent_time(u0, M, N, "u0")
    delta = per_agent_time(delta, M, N, "delta")
    if np.any(delta <= 0):
        j, t = np.argwhere(delta <= 0)[0]
        raise MasilcError(
            f"delta: the maximum allowable control deviation must be > 0, got {delta[j, t]} "
            f"for agent {j + 1} at t = {t}"
        )
    return IdentificationPlan(u0=u0, delta=delta, repeats=Q)


@dataclass(frozen=True)
class IdentificationResult:
    """Identified IOCPs and lifted matrices.

    Attributes
    ----------
    iocp : ndarray, shape (M, N)
        ĝ_j(t), the mean over Q experiments of the estimate (Remark 4).
    variance : ndarray, shape (M, N), or None
        Sample variance (ddof = 1) over the Q experiments of the
        single-experiment estimate (tends to 2χ²/δ², Theorem 3); None if Q = 1.
    experiments : ndarray, shape (Q, M, N)
        The single-experiment estimates.
    lifted : ndarray, shape (M, N, N)
        Ĝ_j: the mean output differences divided by δ, column t from trial t
        (lower triangular by causality of eq. 2.1).
    base_outputs : ndarray, shape (Q, M, N)
        Measured outputs of the base trials (input u0).
    delta : ndarray, shape (M, N)
    repeats : int
    trials : int
        Plant trials used, Q·(N+1).
    """

    iocp: np.ndarray
    variance: np.ndarray | None
    experiments: np.ndarray
    lifted: np.ndarray
    base_outputs: np.ndarray
    delta: np.ndarray
    repeats: int
    trials: int

    @property
    def standard_error(self) -> np.ndarray | None:
        """Standard error of ``iocp`` (sqrt(variance / Q)), or None if Q = 1."""
        return None if self.variance is None else np.sqrt(self.variance / self.repeats)


def estimate_iocp(plan: IdentificationPlan, outputs, *, zero_tolerance: float = 1e-8) -> IdentificationResult:
    """Estimate the IOCPs from the measured outputs of ``plan.inputs()``.

    Parameters
    ----------
    plan : IdentificationPlan
    outputs : array_like, shape (Q·(N+1), M, N)
        Measured outputs in the order of ``plan.inputs()``.
    zero_tolerance : float
        An estimate with ``|ĝ_j(t)| <= zero_tolerance * max|Ĝ_j|`` counts as zero.

    Raises
    ------
    IdentificationError
        If an IOCP estimate is zero or near zero, or (Q > 1) the single
        estimates change sign across experiments: Assumption 2 is violated
        and the gain 1/ĝ of eq. 3.14 would blow up.
    """
    M, N, Q = plan.n_agents, plan.horizon, plan.repeats
    Y = np.asarray(outputs, dtype=float)
    check_shape(Y, (Q * (N + 1), M, N), "outputs")
    if not np.all(np.isfinite(Y)):
        raise MasilcError("outputs: non-finite values")
    Y = Y.reshape(Q, N + 1, M, N)
    base = Y[:, 0]                                              # (Q, M, N)
    # trial t minus the base trial, at time t+1, divided by δ_t: (Q, M, N)
    experiments = (np.diagonal(Y[:, 1:], axis1=1, axis2=3) - base) / plan.delta[None]
    # Ĝ_j column s = mean over experiments of (trial s − base) / δ_s; averaged before differencing
    diff = Y[:, 1:].mean(axis=0) - base.mean(axis=0)[None]     # (s, M, t)
    lifted = np.tril(diff.transpose(1, 2, 0) / plan.delta[:, None, :])
    iocp = experiments.mean(axis=0)
    variance = experiments.var(axis=0, ddof=1) if Q > 1 else None
    _check_assumption2(iocp, experiments, lifted, zero_tolerance)
    return IdentificationResult(iocp=iocp, variance=variance, experiments=experiments, lifted=lifted,
                                base_outputs=base, delta=plan.delta, repeats=Q, trials=plan.n_trials)


def _check_assumption2(iocp, experiments, lifted, zero_tolerance):
    scale = np.abs(lifted).max(axis=(1, 2))[:, None]
    small = np.abs(iocp) <= zero_tolerance * scale
    if np.any(small):
        j, t = np.argwhere(small)[0]
        raise IdentificationError(
            f"agent {j + 1}, t = {t}: identified IOCP c(t+1)b(t) = {iocp[j, t]:.3g} is zero or near zero; "
            "Assumption 2 requires it to be nonzero, and the learning gain 1/IOCP would blow up"
        )
    if experiments.shape[0] > 1:
        flips = np.any(np.sign(experiments) != np.sign(iocp)[None], axis=0)
        if np.any(flips):
            j, t = np.argwhere(flips)[0]
            e = experiments[:, j, t]
            raise IdentificationError(
                f"agent {j + 1}, t = {t}: the IOCP estimates change sign across the {e.size} experiments "
                f"(min {e.min():.3g}, max {e.max():.3g}); Assumption 2 requires a nonzero IOCP, "
                "so the noise swamps it: increase delta or repeats"
            )


def identify(plant: Plant, u0, delta=1.0, repeats: int = 1, *, zero_tolerance: float = 1e-8) -> IdentificationResult:
    """Run the identification experiments on ``plant`` in one batch and estimate the IOCPs.

    Parameters
    ----------
    plant : Plant
        Seen only through ``run_trials``.
    u0 : array_like
        Base input: scalar, ``(N,)`` or ``(M, N)``.
    delta : float or array_like
        δ > 0: scalar, ``(N,)`` or ``(M, N)``.
    repeats : int
        Q >= 1.

    Examples
    --------
    >>> import numpy as np
    >>> from masilc import LTVAgent, MultiAgentSystem
    >>> plant = MultiAgentSystem([LTVAgent([[0.9]], [0.5], [2.0])], horizon=4)
    >>> identify(plant, u0=0.1).iocp
    array([[1., 1., 1., 1.]])
    """
    plan = plan_identification(u0, delta, repeats, n_agents=plant.n_agents, horizon=plant.horizon)
    if plan.u0.shape != (plant.n_agents, plant.horizon):
        raise MasilcError(f"u0: expected shape ({plant.n_agents}, {plant.horizon}), got {plan.u0.shape}")
    outputs = run_trials(plant, plan.inputs())
    return estimate_iocp(plan, outputs, zero_tolerance=zero_tolerance)
