"""``method = "auto"``: choose the identification design from what the first trials measure.

The cost a user pays is plant trials, so auto spends as few as the plant
allows:

1. **Probe** (2 trials): the base trial u0 (it is also learning iteration
   0) and one trial with ``u0 + δ`` at the middle time s = ⌊N/2⌋ — trial s
   of the paper's N-step design.  By causality rows t < s of the
   difference y_1 − y_0 are pure noise (variance 2χ², Theorem 3), which
   measures the noise; rows t ≥ s are δ times column s of G_j, which shows
   how fast the Markov parameters h(k) = G_j[s + k, s] die out.
2. **Decision**: the smallest band w such that, for every agent, the
   Markov parameters at lags >= w are either below the noise (4 standard
   deviations of the estimate, √2·χ̂/δ each) or sum to at most
   ``model_error`` (1 %) of |h(0)|.  That sum bounds both the comb's
   aliasing bias and its truncation (see :mod:`masilc.identification.comb`),
   so the identified model's relative error is at most ``model_error``.
   If no such w < N exists within the probed window (slowly decaying or
   growing Markov parameters, e.g. the UAVs of Example 3), auto runs the
   paper's N-step design, which reuses the probe as its trial s.
3. **Comb** with spacing L = w (w more trials), estimated by least squares
   over all trials (the probe included, whose residual against the band is
   a check of the band assumption).
4. **Online refinement**: refine the band from the learning trials by
   recursive least squares when the probe measured noise (averaging it out
   over the learning trials) or the band leaves a tail above the noise
   (the learning trials then correct the fit where learning needs it);
   otherwise not.

Every choice and the numbers behind it are in ``result.details``.
Repeats Q are never used: with online refinement each learning trial is a
further experiment, at no extra cost.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from masilc._validation import per_agent_time
from masilc.errors import MasilcError
from masilc.identification.banded import BandedLeastSquares
from masilc.identification.comb import CombDesign, check_assumption2
from masilc.identification.session import stalled_error
from masilc.identification.nstep import estimate_iocp, plan_identification
from masilc.identification.model import DesignResult

__all__ = ["AutoDesign", "AutoSession", "choose_bandwidth", "tail_model"]

#: Standard deviations above which a Markov parameter counts as measured.
SIGNIFICANCE = 4.0


def choose_bandwidth(column: np.ndarray, noise_std: np.ndarray | None, delta: np.ndarray,
                     model_error: float) -> tuple[int | None, dict]:
    """The band w from a probed column of Markov parameters (step 2 of the module doc).

    Agent j's band w_j is the smallest w < W such that every |h_j(k)|, k >= w,
    is below the noise (SIGNIFICANCE standard deviations of the estimate,
    √2·χ̂_j/δ_j) or below ``model_error``·|h_j(0)|; w = max_j w_j.

    Parameters
    ----------
    column : ndarray, shape (M, W)
        h_j(k) = G_j[s + k, s], k = 0..W-1.
    noise_std : ndarray, shape (M,), or None
        χ̂_j (None: unknown, treated as noise-free).
    delta : ndarray, shape (M,)
        δ_j at the probed time.
    model_error : float

    Returns
    -------
    w : int or None
        None if no w < W qualifies for some agent.
    facts : dict
        Per agent: the band, the significant tail (the Markov parameters at
        lags >= w above the noise, which auto models from the probe) and its
        sum relative to |h_j(0)|.
    """
    M, W = column.shape
    sd = np.zeros(M) if noise_std is None else np.sqrt(2.0) * noise_std / delta
    chosen, tails, significant_tail = [], [], []
    for j in range(M):
        h = np.abs(column[j])
        floor = SIGNIFICANCE * sd[j]
        small = (h <= floor) | (h <= model_error * h[0])
        w_j = None
        for w in range(1, W):  # lags >= W are not observed: a band must end inside the window
            if np.all(small[w:]):
                w_j = w
                break
        chosen.append(w_j)
        if w_j is None:
            tails.append(None)
            significant_tail.append(None)
            continue
        sig = h[w_j:] > floor
        significant_tail.append(bool(np.any(sig)))
        tails.append(float(np.sum(h[w_j:][sig]) / h[0]) if h[0] > 0 else None)
    facts = {"bandwidth_by_agent": chosen, "modelled_tail_relative_sum_by_agent": tails}
    if any(w is None for w in chosen):
        return None, facts
    return int(max(chosen)), facts


def tail_model(column: np.ndarray, noise_std: np.ndarray | None, delta: np.ndarray, bandwidth: int,
               horizon: int) -> np.ndarray:
    """The Markov parameters beyond the band, from the probe: ``(M, N, N)``, zero inside the band.

    G_j[t, s] = h_j(t − s) for t − s >= w, where h_j is the probed column
    with the values below the noise set to zero, extended beyond the probed
    window by its last value when that is above the noise.  Exact when the
    agent is time-invariant at lags >= w and its impulse response is
    constant beyond the window (a slow mode that has settled); otherwise
    this is where the model errs.
    """
    M, W = column.shape
    sd = np.zeros(M) if noise_std is None else np.sqrt(2.0) * noise_std / delta
    h = np.where(np.abs(column) > SIGNIFICANCE * sd[:, None], column, 0.0)
    full = np.zeros((M, horizon))
    n = min(W, horizon)
    full[:, :n] = h[:, :n]
    if horizon > W:
        full[:, W:] = h[:, W - 1:W]
    t, s = np.indices((horizon, horizon))
    lag = t - s
    out = np.where((lag >= bandwidth)[None], full[:, np.clip(lag, 0, horizon - 1)], 0.0)
    return out


@dataclass(frozen=True)
class AutoDesign:
    """Identification chosen from the probe's measurements (see the module doc).

    Parameters
    ----------
    delta : float or array_like
        The maximum allowable control deviation δ (used in full: the
        largest δ gives the smallest noise, Theorem 3).
    model_error : float
        Largest relative model error accepted for a band (default 1 %).
    """

    delta: object = 1.0
    model_error: float = 0.01

    method = "auto"

    def session(self, u0, *, zero_tolerance: float = 1e-8) -> "AutoSession":
        return AutoSession(self, np.asarray(u0, dtype=float), zero_tolerance)

    def n_trials(self, horizon: int) -> int:
        """The most trials auto can use: N + 1 (the N-step design)."""
        return horizon + 1

    def to_dict(self) -> dict:
        return {"method": "auto", "model_error": self.model_error}

    @classmethod
    def from_dict(cls, data: dict, delta) -> "AutoDesign":
        return cls(delta=delta, model_error=float(data.get("model_error", 0.01)))


class AutoSession:
    """The adaptive run of :class:`AutoDesign` (same protocol as FixedSession)."""

    def __init__(self, design: AutoDesign, u0: np.ndarray, zero_tolerance: float):
        if u0.ndim != 2:
            raise MasilcError(f"u0: expected shape (M, N), got {u0.shape}")
        self.design = design
        self.u0 = u0
        M, N = u0.shape
        self.delta = per_agent_time(design.delta, M, N, "delta")
        if np.any(self.delta <= 0):
            raise MasilcError(f"delta: the maximum allowable control deviation must be > 0, got {self.delta.min()}")
        self.zero_tolerance = zero_tolerance
        self.probe_time = N // 2
        self._inputs: list[np.ndarray] = []
        self._outputs: list[np.ndarray] = []
        self._planned: list[np.ndarray] = [u0.copy(), self._impulse(self.probe_time)]
        self._stage = "probe"
        self._facts: dict = {}
        self._result = None
        self._nstep_plan = None
        self._tail = None
        self._noise = None

    def _impulse(self, s: int) -> np.ndarray:
        u = self.u0.copy()
        u[:, s] += self.delta[:, s]
        return u

    @property
    def trials(self) -> int:
        return len(self._outputs)

    @property
    def done(self) -> bool:
        return self._stage == "done"

    def pending_count(self) -> int:
        return len(self._planned) - len(self._outputs)

    def next_input(self) -> np.ndarray:
        if self.done:
            raise MasilcError("identification is complete; no further identification trials")
        if self.pending_count() == 0:
            raise stalled_error("auto", self._stage)
        return self._planned[len(self._outputs)].copy()

    def pending(self) -> np.ndarray:
        rest = self._planned[len(self._outputs):]
        return np.stack(rest) if rest else np.empty((0, *self.u0.shape))

    def envelope(self) -> np.ndarray:
        return np.maximum(np.abs(self.u0), np.abs(self.u0 + self.delta))

    def record(self, outputs) -> None:
        Y = np.asarray(outputs, dtype=float)
        if Y.ndim == 2:
            Y = Y[None]
        if Y.shape[0] > self.pending_count():
            raise MasilcError(f"outputs: {Y.shape[0]} trials recorded but {self.pending_count()} pending")
        for y in Y:
            self._inputs.append(self._planned[len(self._outputs)])
            self._outputs.append(y)
        if self.pending_count() == 0:
            self._advance()

    def _advance(self) -> None:
        M, N = self.u0.shape
        if self._stage == "probe":
            self._decide()
            if self.pending_count() == 0:   # N = 1: the probe is the whole N-step design
                self._advance()
        elif self._stage == "comb":
            w = self._facts["bandwidth"]
            est = BandedLeastSquares(self.u0, w, fixed=self._tail)
            est.add(np.stack(self._inputs), np.stack(self._outputs))
            result = est.design_result(method="auto", trials=self.trials, delta=self.delta,
                                       base_output=self._outputs[0], details=self._details())
            check_assumption2(result.iocp, result.lifted, self.zero_tolerance)
            # the probe's pure-noise rows, when there are any, give an unbiased estimate of χ
            noise = result.noise_std if self._noise is None else self._noise
            self._finish(replace(result, noise_std=noise, estimator=est))
        elif self._stage == "n-step":
            order = self._nstep_order()
            Y = np.stack([self._outputs[i] for i in order])
            ident = estimate_iocp(self._nstep_plan, Y, zero_tolerance=self.zero_tolerance)
            est = BandedLeastSquares(self.u0, N)
            est.add(np.stack(self._inputs), np.stack(self._outputs))
            theta = est.solve()
            var = est.residual_variance(theta)
            result = DesignResult(iocp=ident.iocp, variance=None, experiments=ident.experiments,
                                  lifted=ident.lifted, base_outputs=ident.base_outputs, delta=self.delta,
                                  repeats=1, trials=self.trials, method="auto", bandwidth=N,
                                  noise_std=None if var is None else float(np.sqrt(np.nanmean(var))),
                                  base_estimate=est.unpack(theta)[1], details=self._details(), estimator=est)
            self._finish(result)

    def _finish(self, result) -> None:
        self._result = result
        self._stage = "done"

    def _details(self) -> dict:
        return dict(self._facts, trials=self.trials)

    def _decide(self) -> None:
        M, N = self.u0.shape
        s = self.probe_time
        diff = self._outputs[1] - self._outputs[0]
        noise = None
        if s > 0:
            noise = np.sqrt(np.mean(diff[:, :s] ** 2, axis=1) / 2.0)  # rows t < s: pure noise, variance 2χ²
        column = diff[:, s:] / self.delta[:, s:s + 1]
        w, facts = choose_bandwidth(column, noise, self.delta[:, s], self.design.model_error)
        noise_max = None if noise is None else float(noise.max())
        self._noise = None if noise is None else float(np.sqrt(np.mean(noise ** 2)))
        self._facts.update(facts)
        self._facts.update({
            "probe_time": s, "probe_window": N - s, "noise_std_probe": noise_max,
            "model_error_accepted": self.design.model_error,
        })
        noisy = noise_max is not None and noise_max > 0
        if w is None or w + 2 >= N + 1:
            # the paper's N-step design: the probe is its trial s, the base trial its trial 0
            self._stage = "n-step"
            self._nstep_plan = plan_identification(self.u0, self.delta, 1)
            self._planned += [self._impulse(t) for t in range(N) if t != s]
            reason = ("the probed Markov parameters do not die out within the window "
                      f"of {N - s} lags" if w is None else
                      f"a band of w = {w} would cost {w + 2} trials, no fewer than N + 1 = {N + 1}")
            self._facts.update({"design": "n-step", "bandwidth": N, "refine": "rls" if noisy else "none",
                                "reason": reason + f"; N-step design, {N + 1} trials"})
            return
        self._stage = "comb"
        plan = CombDesign(spacing=w, delta=self.delta).plan(self.u0)
        self._planned += [plan.trial_input(i) for i in range(1, w + 1)]
        tails = [t for t in facts["modelled_tail_relative_sum_by_agent"] if t is not None]
        worst_tail = max(tails) if tails else 0.0
        if worst_tail > 0:
            self._tail = tail_model(column, noise, self.delta[:, s], w, N)
        refine = "rls" if noisy else "none"
        tail_text = (f"; the Markov parameters beyond lag {w} that are above the noise (up to "
                     f"{100 * worst_tail:.3g} % of the IOCP in sum) are taken from the probed column as "
                     "time-invariant" if worst_tail > 0 else f"; beyond lag {w} they are below the noise")
        self._facts.update({
            "design": "comb", "bandwidth": w, "spacing": w, "refine": refine,
            "tail_modelled": worst_tail > 0,
            "reason": (f"the probed Markov parameters at lags >= {w} are each below "
                       f"{100 * self.design.model_error:g} % of the IOCP or below the noise{tail_text}; "
                       f"comb with spacing {w}: {w + 2} trials instead of N + 1 = {N + 1}"
                       + ("; the learning trials refine the band by recursive least squares (noise "
                          f"std {noise_max:.3g} measured by the probe)" if noisy else "")),
        })

    def _nstep_order(self) -> list[int]:
        """Indices of the recorded trials in the order of the N-step plan (base, t = 0..N-1)."""
        N = self.u0.shape[1]
        s = self.probe_time
        rest = [t for t in range(N) if t != s]
        pos = {0: 0, s + 1: 1}
        for i, t in enumerate(rest):
            pos[t + 1] = 2 + i
        return [pos[k] for k in range(N + 1)]

    def result(self):
        if not self.done:
            raise MasilcError(f"identification: auto has not finished ({self.pending_count()} trials pending)")
        return self._result
