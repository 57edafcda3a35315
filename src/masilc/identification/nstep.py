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
from masilc.identification.diagnostics import NoiseProbe, probe_diagnostics
from masilc.identification.model import (DEFAULT_BATCH_MEMORY, DEFAULT_MEMORY, IdentificationResult, LiftedBand,
                                         band_length, batch_size, lifted_kept)
from masilc.system.plant import Plant, run_trials

__all__ = ["IdentificationPlan", "IdentificationAccumulator", "plan_identification", "estimate_iocp", "identify"]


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

    def trial_inputs(self, start: int, stop: int) -> np.ndarray:
        """Inputs of trials ``start..stop-1`` of ``inputs()``, ``(stop - start, M, N)``,
        without building the others."""
        if not 0 <= start <= stop <= self.n_trials:
            raise MasilcError(f"trial range: expected 0 <= start <= stop <= {self.n_trials}, got {start}..{stop}")
        U = np.broadcast_to(self.u0, (stop - start, *self.u0.shape)).copy()
        s = np.arange(start, stop) % (self.horizon + 1)
        rows = np.flatnonzero(s)
        U[rows, :, s[rows] - 1] += self.delta[:, s[rows] - 1].T
        return U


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
    acc = IdentificationAccumulator(plan, lifted="full", keep_experiments=True, zero_tolerance=zero_tolerance)
    acc.record(Y)
    return acc.result()


def _check_assumption2(iocp, scale, lo, hi, Q, zero_tolerance):
    """Assumption 2 on the estimates: nonzero, and (Q > 1) one sign in every experiment.

    ``scale (M,)``: max |Ĝ_j|; ``lo``, ``hi`` ``(M, N)``: the smallest and largest
    single-experiment estimate.
    """
    small = np.abs(iocp) <= zero_tolerance * scale[:, None]
    if np.any(small):
        j, t = np.argwhere(small)[0]
        raise IdentificationError(
            f"agent {j + 1}, t = {t}: identified IOCP c(t+1)b(t) = {iocp[j, t]:.3g} is zero or near zero; "
            "Assumption 2 requires it to be nonzero, and the learning gain 1/IOCP would blow up (a zero first "
            "Markov parameter dy(t+1)/du(t): the input reaches the output two or more samples later, a relative "
            "degree of 2 or more)"
        )
    if Q > 1:
        # sign(ĝ^q) != sign(ĝ) for some q  <=>  the range of the ĝ^q touches or crosses 0
        flips = (lo <= 0) & (hi >= 0)
        if np.any(flips):
            j, t = np.argwhere(flips)[0]
            raise IdentificationError(
                f"agent {j + 1}, t = {t}: the IOCP estimates change sign across the {Q} experiments "
                f"(min {lo[j, t]:.3g}, max {hi[j, t]:.3g}); Assumption 2 requires a nonzero IOCP, "
                "so the noise swamps it: increase delta or repeats"
            )


class IdentificationAccumulator:
    """The N-step estimate built trial by trial, in bounded memory.

    Takes the outputs of ``plan.inputs()`` in order, in batches of any size
    (:meth:`record`), and keeps only running sums:

    * the single-experiment estimates ĝ^q_j(t) ``(Q, M, N)`` when
      ``keep_experiments`` (their mean and ddof-1 variance are then those of
      :func:`estimate_iocp`, bit for bit); otherwise their running mean and
      variance by Welford's update, and their running min and max for the
      sign check of Assumption 2;
    * Ĝ_j as chosen by ``lifted``: "full" (M·N² floats), a lag w (the band
      ``0 <= t − s <= w``, a packed :class:`LiftedBand` of at most M·N·(w+1)
      floats), "none",
      or "auto": full when M·N²·8 bytes fit half of ``memory``, else the
      widest band that does.

    A trial's output is not kept once it has been added.  Also the session
    of the N-step design: ``pending(max_trials)``, ``record``, ``done``,
    ``result()``, ``envelope()``.

    Parameters
    ----------
    plan : IdentificationPlan
    lifted : "auto", "full", "none" or int
    keep_experiments : bool or None
        Keep ĝ^q and the base outputs of every experiment; None (default):
        when 2·Q·M·N·8 bytes fit a quarter of ``memory``.
    memory : int
        Bytes the retained estimate may take (default 1 GiB).
    zero_tolerance : float
        As for :func:`estimate_iocp`.
    """

    def __init__(self, plan: IdentificationPlan, *, lifted="auto", keep_experiments: bool | None = None,
                 memory: int = DEFAULT_MEMORY, zero_tolerance: float = 1e-8):
        self.plan = plan
        M, N, Q = plan.n_agents, plan.horizon, plan.repeats
        self.memory = positive_int(memory, "memory")
        self.zero_tolerance = zero_tolerance
        self.kept = lifted_kept(lifted, M, N, self.memory)
        if keep_experiments is None:
            keep_experiments = 16 * Q * M * N <= self.memory // 4
        self.keep_experiments = bool(keep_experiments)
        self._count = 0
        self._base = None                                   # base output of the current experiment
        self._base_sum = np.zeros((M, N))
        if self.keep_experiments:
            self._experiments = np.empty((Q, M, N))
            self._bases = np.empty((Q, M, N))
        else:
            self._experiments = self._bases = None
            self._first_base = None
            self._mean = np.zeros((M, N))
            self._m2 = np.zeros((M, N))
            self._lo = np.full((M, N), np.inf)
            self._hi = np.full((M, N), -np.inf)
        if self.kept == "full":
            self._sum = np.zeros((M, N, N))                   # [j, t, s]: Σ_q y^q_{j,s}(t+1)
        elif self.kept != "none":                            # lag d, entry s: Σ_q y^q_{j,s}(s+d+1)
            self._sum = LiftedBand.from_packed(np.zeros((M, band_length(self.kept, N))), N)
        else:
            self._sum = None
        self._scale = np.zeros(M)                           # max over trials of |Δy|/δ (no full Ĝ)
        self._probe = NoiseProbe(M)                         # pre-perturbation differences: pure noise
        self._result = None

    @property
    def probe(self) -> NoiseProbe:
        """The pre-perturbation differences seen so far (:class:`~masilc.identification.diagnostics.NoiseProbe`)."""
        return self._probe

    # -- the session protocol ----------------------------------------------
    @property
    def trials(self) -> int:
        """Trials recorded so far."""
        return self._count

    @property
    def done(self) -> bool:
        return self._count == self.plan.n_trials

    def pending_count(self) -> int:
        return self.plan.n_trials - self._count

    def next_input(self) -> np.ndarray:
        if self.done:
            raise MasilcError("identification is complete; no further identification trials")
        return self.plan.trial_input(self._count)

    def pending(self, max_trials: int | None = None) -> np.ndarray:
        """The inputs of the next ``max_trials`` trials (all remaining by default)."""
        stop = self.plan.n_trials if max_trials is None else min(self.plan.n_trials, self._count + max_trials)
        return self.plan.trial_inputs(self._count, stop)

    def envelope(self) -> np.ndarray:
        return np.maximum(np.abs(self.plan.u0), np.abs(self.plan.u0 + self.plan.delta))

    # -- adding trials -------------------------------------------------------
    def record(self, outputs) -> None:
        """Add the outputs ``(B, M, N)`` (or ``(M, N)``) of the next B trials of the plan."""
        plan = self.plan
        M, N = plan.n_agents, plan.horizon
        Y = np.asarray(outputs, dtype=float)
        if Y.ndim == 2:
            Y = Y[None]
        if Y.ndim != 3 or Y.shape[1:] != (M, N):
            raise MasilcError(f"outputs: expected shape (B, {M}, {N}), got {Y.shape}")
        if Y.shape[0] > self.pending_count():
            raise MasilcError(f"outputs: {Y.shape[0]} trials recorded but {self.pending_count()} pending")
        if not np.all(np.isfinite(Y)):
            raise MasilcError("outputs: non-finite values")
        N = plan.horizon
        i = 0
        while i < Y.shape[0]:
            q, pos = divmod(self._count, N + 1)
            if pos == 0:
                self._add_base(q, Y[i])
                i += 1
                continue
            n = min(Y.shape[0] - i, N + 1 - pos)      # perturbed trials left in experiment q
            self._add_block(q, pos - 1, Y[i:i + n])
            i += n

    def _add_base(self, q: int, y: np.ndarray) -> None:
        """The base trial of experiment q."""
        self._count += 1
        self._base = y.copy()
        self._base_sum += y
        if self.keep_experiments:
            self._bases[q] = y
        elif q == 0:
            self._first_base = y.copy()

    def _add_block(self, q: int, s0: int, Y: np.ndarray) -> None:
        """Trials s0..s0+n-1 of experiment q (δ added at t = s), outputs ``Y (n, M, N)``.

        Each column s of the sums gets one addition per experiment, in experiment
        order, whatever the batches: the numbers do not depend on the batch size.
        """
        plan = self.plan
        N = plan.horizon
        n = Y.shape[0]
        self._count += n
        b = np.arange(n)
        cols = s0 + b
        d = plan.delta[:, cols]                                  # (M, n)
        est = (Y[b, :, cols].T - self._base[:, cols]) / d        # ĝ^q_j(s), Remark 4
        for k in range(n):                                       # pre-perturbation outputs: pure noise
            self._probe.add(int(cols[k]), Y[k], self._base)
        if self.keep_experiments:
            self._experiments[q][:, cols] = est
        else:                                                    # Welford over experiments q = 0..Q-1
            mean = self._mean[:, cols]
            delta1 = est - mean
            mean += delta1 / (q + 1)
            self._mean[:, cols] = mean
            self._m2[:, cols] += delta1 * (est - mean)
            self._lo[:, cols] = np.minimum(self._lo[:, cols], est)
            self._hi[:, cols] = np.maximum(self._hi[:, cols], est)
        if self.kept == "full":
            self._sum[:, :, cols] += Y.transpose(1, 2, 0)
            return
        for k in range(n):
            s = s0 + k
            np.maximum(self._scale, np.abs(Y[k, :, s:] - self._base[:, s:]).max(axis=1) / plan.delta[:, s],
                       out=self._scale)
        if self.kept != "none":
            # lag d of trial s is y_s(s+d+1): for the block's trials, one addition per lag
            for d in range(self.kept + 1):
                m = min(n, N - d - s0)                           # trials s with s + d < N
                if m <= 0:
                    break
                k = np.arange(m)
                self._sum.lag_entries(d)[:, s0:s0 + m] += Y[k, :, s0 + d + k].T

    # -- the estimate --------------------------------------------------------
    def result(self) -> IdentificationResult:
        """The :class:`IdentificationResult` once every trial of the plan was recorded."""
        if not self.done:
            raise MasilcError(f"identification: {self.pending_count()} trials still to run")
        if self._result is not None:
            return self._result
        plan = self.plan
        M, N, Q = plan.n_agents, plan.horizon, plan.repeats
        base_mean = self._base_sum / Q
        lifted = None
        if self.kept == "full":
            # Ĝ_j[t, s] = (mean_q y^q_{j,s}(t+1) − mean_q y^q_{j,0}(t+1)) / δ_{j,s}, in place
            lifted = self._sum
            self._sum = None
            lifted /= Q
            lifted -= base_mean[:, :, None]
            lifted /= plan.delta[:, None, :]
            iu = np.triu_indices(N, 1)
            for j in range(M):   # causality (eq. 2.1): zero above the diagonal
                lifted[j][iu] = 0.0
            scale = np.array([np.abs(lifted[j]).max() for j in range(M)])
        else:
            scale = self._scale
            if self.kept != "none":
                lifted = self._sum
                self._sum = None
                for dd in range(lifted.lag + 1):   # Ĝ_j[s+d, s] = (mean y_s(s+d+1) − mean y_0(s+d+1)) / δ_{j,s}
                    entries = lifted.lag_entries(dd)
                    entries /= Q
                    entries -= base_mean[:, dd:]
                    entries /= plan.delta[:, :N - dd]
        if self.keep_experiments:
            experiments = self._experiments
            iocp = experiments.mean(axis=0)
            variance = experiments.var(axis=0, ddof=1) if Q > 1 else None
            lo, hi = experiments.min(axis=0), experiments.max(axis=0)
            bases = self._bases
        else:
            experiments = None
            iocp = self._mean.copy()
            variance = self._m2 / (Q - 1) if Q > 1 else None
            lo, hi = self._lo, self._hi
            bases = self._first_base[None]
        if not (np.all(np.isfinite(iocp)) and np.all(np.isfinite(scale))):
            peak = max(float(np.abs(self._base_sum).max()) / Q, float(np.abs(bases).max()))
            raise MasilcError(f"identification: the output differences overflow (outputs up to |y| = {peak:.3g}); "
                              "the plant's outputs are too large for the estimate")
        _check_assumption2(iocp, scale, lo, hi, Q, self.zero_tolerance)
        diagnostics = probe_diagnostics(iocp, plan.delta, Q, self._probe)
        self._result = IdentificationResult(iocp=iocp, variance=variance, experiments=experiments, lifted=lifted,
                                            base_outputs=bases, delta=plan.delta, repeats=Q, trials=plan.n_trials,
                                            diagnostics=diagnostics)
        return self._result


def identify(plant: Plant, u0, delta=1.0, repeats: int = 1, *, zero_tolerance: float = 1e-8,
             lifted="auto", keep_experiments: bool | None = None, memory: int = DEFAULT_MEMORY,
             batch_memory: int = DEFAULT_BATCH_MEMORY) -> IdentificationResult:
    """Run the identification experiments on ``plant`` and estimate the IOCPs.

    The Q·(N+1) trials stream through the plant in batches of
    :func:`batch_size` trials (as many as fit ``batch_memory``) into an
    :class:`IdentificationAccumulator`, so memory does not grow with Q·N;
    the numbers are those of :func:`estimate_iocp` on all outputs at once.

    Parameters
    ----------
    plant : Plant
        Seen only through ``run_trials``.
    u0 : array_like or ILCProblem
        Base input: scalar, ``(N,)`` or ``(M, N)``; or the problem, whose
        ``u0`` is then the base input (as :func:`masilc.run` uses it).
    delta : float or array_like
        δ > 0: scalar, ``(N,)`` or ``(M, N)``.
    repeats : int
        Q >= 1.
    lifted, keep_experiments, memory
        What of the estimate to keep (see :class:`IdentificationAccumulator`).
    batch_memory : int
        Bytes for one batch of trials (default 256 MiB).

    Examples
    --------
    >>> import numpy as np
    >>> from masilc import LTVAgent, MultiAgentSystem
    >>> plant = MultiAgentSystem([LTVAgent([[0.9]], [0.5], [2.0])], horizon=4)
    >>> identify(plant, u0=0.1).iocp
    array([[1., 1., 1., 1.]])
    """
    if hasattr(u0, "u0") and hasattr(u0, "topology"):   # an ILCProblem: its base input is identified around
        u0 = u0.u0
    elif not isinstance(u0, (int, float, np.number, list, tuple, np.ndarray)):
        raise MasilcError(f"u0: expected the base input (a number, N numbers or an (M, N) array) or an "
                          f"ILCProblem, got a {type(u0).__name__}")
    plan = plan_identification(u0, delta, repeats, n_agents=plant.n_agents, horizon=plant.horizon)
    if plan.u0.shape != (plant.n_agents, plant.horizon):
        raise MasilcError(f"u0: expected shape ({plant.n_agents}, {plant.horizon}), got {plan.u0.shape}")
    acc = IdentificationAccumulator(plan, lifted=lifted, keep_experiments=keep_experiments, memory=memory,
                                    zero_tolerance=zero_tolerance)
    B = batch_size(plan.n_agents, plan.horizon, positive_int(batch_memory, "batch_memory"))
    while not acc.done:
        acc.record(run_trials(plant, acc.pending(B)))
    return acc.result()
