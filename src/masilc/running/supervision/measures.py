"""Each agent's measures of a trial, from its own data only (eq. 3.1, 3.12).

* :func:`agent_error`: max_t |ξ_j(t)|, the error measure whose max-consensus
  over the agents is the shared m_k;
* :func:`agent_miss`: how far the measured output change Δy_j missed the
  model's Ĝ_jΔu_j beyond the noise band b_j (relative, in the 2-norm), whose
  max-consensus is μ_k;
* :func:`agent_model_error`: the relative model error ε_obs,j in the
  max-norm, beyond what noise and the identification's standard error
  explain (the trust region's ε_j, :mod:`.envelope`).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["agent_error", "agent_miss", "agent_model_error", "model_errors"]


def agent_error(xi_j) -> float:
    """Agent j's error measure: max_t |ξ_j(t)| of its consensus error ``(N,)`` (eq. 3.12)."""
    return float(np.max(np.abs(xi_j), initial=0.0))


def agent_miss(predicted_dy_j, dy_j, band_j: float) -> float:
    """Agent j's prediction miss: max(0, ‖Δy_j − Ĝ_jΔu_j‖₂ − b_j) / ‖Ĝ_jΔu_j‖₂.

    ``predicted_dy_j`` is Ĝ_j Δu_j ``(N,)``, ``dy_j`` the measured change of
    its output between the anchor trial and this one ``(N,)``.  0 when the
    step predicted no change and none beyond the band was measured; inf when
    it predicted none and one was measured.
    """
    resid = float(np.linalg.norm(np.asarray(dy_j) - np.asarray(predicted_dy_j)))
    excess = max(0.0, resid - band_j)
    scale = float(np.linalg.norm(predicted_dy_j))
    if excess == 0.0:
        return 0.0
    return excess / scale if scale > 0 else math.inf



def agent_model_error(predicted_dy_j, dy_j, allowance_j) -> float | None:
    """Agent j's measured relative model error in the max-norm: max_t max(0, |Δy_j − Ĝ_jΔu_j| − a_j)(t) / max_t|Ĝ_jΔu_j|.

    ``allowance_j`` a_j (a number or ``(N,)``) is what noise and the
    identification's standard error explain (the supervisor: √2·z·χ̂_j for
    the noise of two trials plus the standard error's spread,
    :func:`prediction_spread`).  None when the step predicted no change
    (nothing to compare with).
    """
    predicted = np.asarray(predicted_dy_j, dtype=float)[None, :]
    value = model_errors(predicted, np.asarray(dy_j, dtype=float)[None, :],
                         np.broadcast_to(np.asarray(allowance_j, dtype=float), predicted.shape))[0]
    return None if math.isnan(value) else float(value)


def model_errors(predicted_dy, dy, allowance) -> np.ndarray:
    """:func:`agent_model_error` of every row at once (all ``(R, N)``): ``(R,)``, NaN where a row's step predicted
    no change."""
    size = np.max(np.abs(predicted_dy), axis=1, initial=0.0)
    excess = np.max(np.abs(dy - predicted_dy) - allowance, axis=1, initial=0.0)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        return np.where(size > 0, excess / np.where(size > 0, size, 1.0), np.nan)
