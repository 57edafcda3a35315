"""Noise bands: how far noise alone moves what the supervisor measures.

The bands come from the noise the identification measured (χ̂_j of
:mod:`masilc.identification.diagnostics`, or the residual noise of a
least-squares design; 0 when the trials could not show any,
:func:`noise_std_of`):

* β = z · max_j χ̂_{ξ,j}, with χ̂_{ξ,j}² = Σ_i P_ji² χ̂_i² the variance of
  ξ_j(t) and z = sqrt(2 ln(2MN/α)): by the union (max-of-Gaussians) bound
  P(max over the MN samples of |noise| > zχ) <= α, so a measured m_k lies
  within β of its noise-free value with probability >= 1 − α, and two
  measurements within 2β (:func:`error_band`);
* b_j = χ̂_j · sqrt(2 · q), q = N + 2 sqrt(N x) + 2x, x = ln(M/α): the
  2-norm of the noise of a difference of two trials (variance 2χ̂_j² per
  sample) stays below b_j with probability >= 1 − α/M per agent (the
  Laurent–Massart bound on a χ²_N quantile, :func:`prediction_band`);
* σ_id, the standard error √(2/Q)·χ̂_j/δ of the identified Ĝ_j's columns
  (Theorem 3, :func:`standard_error_of`), and the spread it leaves in a
  predicted output change Ĝ_jΔu_j (:func:`prediction_spread`).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["error_band", "prediction_band", "noise_std_of", "standard_error_of", "prediction_spread"]


def error_band(P, noise_std, horizon: int, false_alarm: float, n_agents: int | None = None) -> np.ndarray:
    """β_j = z · χ̂_{ξ,j} per row of ``P`` ``(R,)``: the noise band of max_t |ξ_j(t)|.

    χ̂_{ξ,j}² = Σ_i P_ji² χ̂_i² (row j of P = L + S and the neighbours' noise),
    z = sqrt(2 ln(2MN/α)) (union bound over the M·N samples; M is ``n_agents``,
    by default P's number of rows: a deployed agent passes its own row of P
    and the run's M).  The band of the shared measure is β = max_j β_j.
    """
    squares = P.multiply(P) if hasattr(P, "multiply") else np.asarray(P, dtype=float) ** 2   # sparse or dense
    M = P.shape[0] if n_agents is None else int(n_agents)
    sigma = np.asarray(noise_std, dtype=float)
    z = math.sqrt(2.0 * math.log(2.0 * M * horizon / false_alarm))
    return z * np.sqrt(squares @ sigma ** 2)


def prediction_band(noise_std, horizon: int, false_alarm: float, n_agents: int | None = None) -> np.ndarray:
    """b_j per agent given ``(R,)``: a bound on ‖ω_{j,k} − ω_{j,a}‖₂, the noise of a difference of two trials.

    b_j = χ̂_j sqrt(2q) with q = N + 2 sqrt(N x) + 2x, x = ln(M/α) (Laurent and
    Massart's bound on the χ²_N quantile at 1 − α/M; M is ``n_agents``, by
    default the number of χ̂_j given).
    """
    sigma = np.asarray(noise_std, dtype=float)
    x = math.log((sigma.shape[0] if n_agents is None else int(n_agents)) / false_alarm)
    q = horizon + 2.0 * math.sqrt(horizon * x) + 2.0 * x
    return sigma * math.sqrt(2.0 * q)


def noise_std_of(identification, n_agents: int) -> tuple[np.ndarray, str]:
    """χ̂_j per agent ``(M,)`` as the identification measured it, and where it came from.

    The N-step design's pre-perturbation samples (``diagnostics["noise_std"]``),
    a least-squares design's residual noise (``noise_std``), or zeros when the
    trials could not show the noise (said in the second value).
    """
    diag = identification.diagnostics or {}
    chi = diag.get("noise_std") if isinstance(diag, dict) else None
    if chi is not None:
        return np.broadcast_to(np.asarray(chi, dtype=float), (n_agents,)).copy(), "identification trials"
    chi = identification.noise_std
    if chi is not None and np.all(np.isfinite(chi)):
        return np.broadcast_to(np.asarray(chi, dtype=float), (n_agents,)).copy(), "identification residuals"
    return np.zeros(n_agents), "none measured (bands 0)"


def standard_error_of(identification, noise_std, horizon: int) -> np.ndarray:
    """σ_id ``(M, N)``: the standard error √(2/Q)·χ̂_j/δ_{j,s} of column s of Ĝ_j (Theorem 3, Remark 4).

    Zeros where the identification has no δ (no perturbation design) or no noise was measured.
    """
    sigma = np.asarray(noise_std, dtype=float)
    delta = identification.delta
    M, N = sigma.shape[0], int(horizon)
    if delta is None or not np.any(sigma > 0):
        return np.zeros((M, N))
    delta = np.broadcast_to(np.abs(np.asarray(delta, dtype=float)), (M, N))
    repeats = max(int(identification.repeats or 1), 1)
    with np.errstate(divide="ignore", invalid="ignore"):
        se = np.sqrt(2.0 / repeats) * sigma[:, None] / delta
    return np.where(np.isfinite(se), se, 0.0)



def prediction_spread(standard_error_j, du_j) -> np.ndarray:
    """``(N,)`` (``(R, N)`` for rows of both): a bound on the standard deviation at each t of the error (Ĝ_j − G_j)Δu_j that the
    identification's standard error σ_id ``(N,)`` (Theorem 3) leaves in a predicted output change, for the
    input change Δu_j ``(N,)`` (causal entries s <= t of eq. 3.1):

        sqrt( Σ_{s<=t} σ_id(j, s)² Δu_j(s)²  +  ½ (Σ_{s<=t} σ_id(j, s) Δu_j(s))² ).

    The first term is the spread of independent entries; the second that of
    the N-step design, whose columns share one base trial: column s is
    (y_s − y_0)/δ, so the base trial's noise enters every column alike and
    (Ĝ_j − G_j)Δu_j(t) holds −ω_0(t) Σ_{s<=t} Δu_j(s)/δ (each of the two
    parts has half the variance σ_id²).  The sum bounds both designs.
    """
    w = np.asarray(standard_error_j, dtype=float) * np.asarray(du_j, dtype=float)
    return np.sqrt(np.cumsum(w ** 2, axis=-1) + 0.5 * np.cumsum(w, axis=-1) ** 2)

