"""The safety envelope and its trust region: each agent's step shortened before it is sent.

The envelope E = (1 + envelope) · max_j max_t |e_{j,0}(t)| is on the
tracking error e = y_d − y of the first learning trial (what tolerances
and the safety target are on).  It is kept **before** a step is sent, by a
trust region on the predicted tracking error (laws with a lifted Ĝ_j):
from the anchor trial's measured e_{a,j}, the step s_j Δu_j of agent j
gives (eq. 3.1)

    ê_j(s_j) = e_{a,j} − s_j Ĝ_j Δu_j,

and the true e_j differs from it by (G_j − Ĝ_j) s_j Δu_j.  Its margin is
s_j σ_j(t) + ε_j max_t |Ĝ_jΔu_j| max(s_j, r_j s_j²), with σ_j(t)
(:func:`~.bands.prediction_spread`) the spread the identification's
standard error √(2/Q)·χ̂_j/δ (Theorem 3) leaves in Ĝ_jΔu_j(t), and ε_j the
relative model error beyond it: ``model_error`` (ε_0) until a trial has
measured it, then from each kept trial's residual Δy_j − Ĝ_jΔu_j beyond
the noise of two trials (:func:`~.measures.agent_model_error`): 2 ε_obs
at the first, then ε_j ← max(2 ε_obs, 0.7 ε_j).  ε_j holds up to the
amplitude A_j it was measured at (the largest max_t |Δu_j| of the trials
that measured it; δ_j for ε_0) and grows in proportion beyond it,
r_j = max_t |Δu_j| / A_j: a nonlinear plant departs from its
linearisation at second order in the step, so a model confirmed on small
steps is not trusted on a large one.  Each agent's step is scaled by the
largest s_j in [0, 1] with max_t(|ê_j(s_j)(t)| + margin) <= the aim
(:func:`agent_trust`): E less the typical largest noise of a measured
e_j (q χ̂_j, q = sqrt(2 ln 2MN)), or the agent's measured max|e_{a,j}|
where that is higher, never above E.

The trust region is local: agent j's ê_j, margin and s_j need only its
own e_{a,j}, Ĝ_j, Δu_j, χ̂_j and ε_j (agents' outputs do not couple,
eq. 2.1), and E.  :class:`TrustRegion` holds these per agent for the rows
a supervisor holds.
"""

from __future__ import annotations

import math

import numpy as np

from masilc.running.supervision.bands import prediction_spread, standard_error_of
from masilc.running.supervision.measures import model_errors

__all__ = ["MODEL_ERROR_MEMORY", "MODEL_ERROR_SAFETY", "SPREAD", "agent_trust", "trust_factors", "TrustRegion"]

#: Each trial that shows no larger model error keeps this fraction of the model error measured before it.
MODEL_ERROR_MEMORY = 0.7
#: The measured model error is taken this many times over in the trust region's margin.
MODEL_ERROR_SAFETY = 2.0
#: Standard deviations of the identification's error (Ĝ_j − G_j)Δu_j in the trust region's margin.
SPREAD = 1.0


def agent_trust(e_j, predicted_dy_j, margin_j, bound: float, model_error: float = 0.0, ratio: float = 0.0,
                beyond: float | None = None) -> float:
    """Agent j's step factor s_j in [0, 1]: the largest s with U_j(s) <= ``bound``, where

        U_j(s) = max_t ( |e_{a,j}(t) − s (Ĝ_jΔu_j)(t)| + s m_j(t) ) + c s + c' max(0, r s² − s)

    is the predicted max|e_j| after the step s Δu_j from the anchor trial's
    measured error e_{a,j} ``(N,)`` (eq. 3.1: e_{k+1} = e_a − G Δu) plus
    its margin: s m_j (``margin_j``, a number or ``(N,)``: the spread the
    identification's standard error leaves, :func:`prediction_spread`) and
    the model error's part, c = ``model_error`` = ε_j max_t |Ĝ_jΔu_j|: the
    relative error ε_j holds up to the amplitude A_j it was measured at
    and grows in proportion beyond it (a nonlinear plant's departure from
    its linearisation, of second order in the step), r = ``ratio`` =
    max_t |Δu_j| / A_j, at the rate c' = ``beyond`` (c by default).  U_j is convex
    in s, so {s : U_j(s) <= bound} is an interval: 1 when the whole step
    fits, else its upper end by bisection when the anchor itself is within
    the bound, else the largest of 1/2, 1/4, ..., 1/64 that fits, else 0
    (the agent holds its input).
    """
    e = np.asarray(e_j, dtype=float)[None, :]
    return float(trust_factors(e, np.asarray(predicted_dy_j, dtype=float)[None, :],
                               np.broadcast_to(np.asarray(margin_j, dtype=float), e.shape), bound, model_error, ratio,
                               beyond)[0])


def trust_factors(e, predicted_dy, margin, bound, model_error=0.0, ratio=0.0, beyond=None) -> np.ndarray:
    """:func:`agent_trust` of every row at once: ``e``, ``predicted_dy``, ``margin`` ``(R, N)``; ``bound``,
    ``model_error``, ``ratio`` and ``beyond`` numbers or ``(R,)``.  Returns s ``(R,)``; a row's s does not depend
    on the other rows (agent j's trust region is its own, module doc)."""
    e = np.asarray(e, dtype=float)
    g = np.asarray(predicted_dy, dtype=float)
    m = np.asarray(margin, dtype=float)
    R = e.shape[0]
    bound, c, r = (np.broadcast_to(np.asarray(x, dtype=float), (R,)) for x in (bound, model_error, ratio))
    c2 = c if beyond is None else np.broadcast_to(np.asarray(beyond, dtype=float), (R,))

    def U(x, rows):   # U_j(x_j) of agent_trust for the rows ``rows`` (an index array), x (len(rows),)
        xs = x[:, None]
        return (np.max(np.abs(e[rows] - xs * g[rows]) + xs * m[rows], axis=1, initial=0.0) + c[rows] * x
                + c2[rows] * np.maximum(0.0, r[rows] * x * x - x))

    every = np.arange(R)
    s = np.zeros(R)
    fits = U(np.ones(R), every) <= bound
    s[fits] = 1.0
    rows = np.flatnonzero(~fits)
    if rows.size:
        inside = U(np.zeros(rows.size), rows) <= bound[rows]
        inner = rows[inside]
        if inner.size:   # the anchor is within the bound: the upper end of the interval, by bisection
            lo, hi = np.zeros(inner.size), np.ones(inner.size)
            for _ in range(40):
                mid = 0.5 * (lo + hi)
                ok = U(mid, inner) <= bound[inner]
                lo, hi = np.where(ok, mid, lo), np.where(ok, hi, mid)
            s[inner] = lo
        rest = rows[~inside]
        for i in range(1, 7):   # else the largest of 1/2, 1/4, ..., 1/64 that fits
            if not rest.size:
                break
            ok = U(np.full(rest.size, 2.0 ** -i), rest) <= bound[rest]
            s[rest[ok]] = 2.0 ** -i
            rest = rest[~ok]
    return s


class TrustRegion:
    """Each held agent's trust region: its model error ε_j, the amplitude A_j it holds to, and its margins.

    Parameters
    ----------
    model_error : float
        ε_0, the relative model error assumed until a trial measures it.
    identification : IdentificationResult
        Its δ sets A_j of the prior, its standard error σ_id (Theorem 3) the spread.
    noise_std : ndarray, shape (R,)
        χ̂_j of the held rows.
    whole : int
        M, the run's agents (in the union bounds).
    horizon : int
        N.
    false_alarm : float
        α of the bands.

    Attributes
    ----------
    model_error : ndarray, shape (R,)
        ε_j.
    measured_at : ndarray, shape (R,)
        A_j: the largest max_t |Δu_j| ε_j was measured at (δ_j for ε_0; inf without a δ).
    error_bands : ndarray, shape (R,)
        z χ̂_j, z = sqrt(2 ln(2MN/α)): the band of max_t |e_j| (:func:`~.bands.error_band` with P = I).
    aim_margin : ndarray, shape (R,)
        q χ̂_j, q = sqrt(2 ln 2MN): the typical largest noise of a trial's e_j (the expected max of MN
        Gaussians); the trust region aims that far inside the envelope, for the noise of the anchor's e.
    standard_error : ndarray, shape (R, N)
        σ_id (:func:`~.bands.standard_error_of`).
    """

    def __init__(self, model_error: float, identification, noise_std, whole: int, horizon: int,
                 false_alarm: float):
        M, N = noise_std.shape[0], int(horizon)
        z = math.sqrt(2.0 * math.log(2.0 * whole * N / false_alarm))
        self.error_bands = z * noise_std
        self.aim_margin = math.sqrt(2.0 * math.log(2.0 * whole * N)) * noise_std
        self.standard_error = standard_error_of(identification, noise_std, N)
        self.model_error = np.full(M, model_error)
        self._measured = np.zeros(M, dtype=bool)
        delta = identification.delta
        self.measured_at = (np.full(M, np.inf) if delta is None else
                            np.abs(np.broadcast_to(np.asarray(delta, dtype=float), (M, N))).max(axis=1))
        self._observed = None     # ε_obs of the last trial, learnt once the trial is kept

    def aim(self, envelope: float, now, rows=None) -> np.ndarray:
        """The bound each held row's (or ``rows``') predicted max|e_j| is held to: E less the typical noise of a
        measured e_j, or the agent's measured max|e_j| at the anchor (``now``) where that is higher, but never
        above E."""
        return np.maximum(envelope - self.aim_margin[slice(None) if rows is None else rows], np.minimum(envelope, now))

    def steps(self, e, dy_hat, du, envelope: float, rows=None) -> tuple[np.ndarray, np.ndarray]:
        """Each held agent's (or the held rows ``rows``') step factor s_j (:func:`agent_trust`) and its predicted
        max|e_j| plus margin at the full step, both ``(R,)``.

        ``e`` is the anchor's measured e_a, ``dy_hat`` Ĝ Δu, ``du`` Δu, all ``(R, N)`` (the rows ``rows``).
        """
        rows = slice(None) if rows is None else rows
        size = np.max(np.abs(dy_hat), axis=1, initial=0.0)
        margin = SPREAD * prediction_spread(self.standard_error[rows], du)
        # ε_j holds up to the amplitude A_j it was measured at, and grows in proportion beyond it
        ratio = np.max(np.abs(du), axis=1, initial=0.0) / self.measured_at[rows]
        error = self.model_error[rows] * size
        full = np.max(np.abs(e - dy_hat) + margin, axis=1, initial=0.0) + error * np.maximum(1.0, ratio)
        now = np.max(np.abs(e), axis=1, initial=0.0)
        return trust_factors(e, dy_hat, margin, self.aim(envelope, now, rows), error, ratio), full

    def forget(self) -> None:
        """Drop the last trial's measured model error (a trial that measured none)."""
        self._observed = None

    def observe(self, dy_hat, dy, du) -> None:
        """Measure each agent's relative model error on a step (Ĝ Δu ``dy_hat``, measured Δy ``dy``, Δu ``du``,
        all ``(R, N)``): ε_obs,j of :func:`~.measures.agent_model_error`, beyond what the noise of the two
        trials (√2 z χ̂_j) and the identification's standard error (z · :func:`~.bands.prediction_spread`)
        explain; it enters ε_j (:meth:`learn`) once the trial is kept."""
        allowance = math.sqrt(2.0) * self.error_bands[:, None] + SPREAD * prediction_spread(self.standard_error, du)
        observed = model_errors(dy_hat, dy, allowance)
        observed[~np.isfinite(observed)] = np.nan
        self._observed = (observed, np.abs(du).max(axis=1))

    def learn(self) -> None:
        """ε_j ← max(MODEL_ERROR_SAFETY · ε_obs,j, MODEL_ERROR_MEMORY · ε_j) for the agents the kept trial measured,
        and A_j ← max(A_j, the step's max_t |Δu_j|)."""
        observed, self._observed = self._observed, None
        if observed is None:
            return
        observed, size = observed
        known = np.isfinite(observed)
        first = known & ~self._measured    # the first measurement replaces the prior ε_0
        self.model_error[first] = MODEL_ERROR_SAFETY * observed[first]
        again = known & self._measured
        self.model_error[again] = np.maximum(MODEL_ERROR_SAFETY * observed[again],
                                             MODEL_ERROR_MEMORY * self.model_error[again])
        # the first measurement replaces the identification's δ_j (which set the prior's amplitude only)
        self.measured_at[known] = np.where(self._measured[known], np.maximum(self.measured_at[known], size[known]),
                                           size[known])
        self._measured |= known

    def unvalidated(self, model_error: float) -> None:
        """A new model, not validated yet: ε_j at least ``model_error`` (ε_0, or the miss of the old model's
        predictions that made the supervisor identify again, where larger), and what the plant showed so far."""
        self.model_error = np.maximum(self.model_error, model_error)
