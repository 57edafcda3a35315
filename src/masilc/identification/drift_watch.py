"""Drift that the learning trials show: a trend test that a trial-to-trial disturbance does not pass.

The N-step identification tells drift from noise by comparing differences
between trials far apart with differences between consecutive ones
(:mod:`masilc.identification.diagnostics`).  During learning the input
changes from trial to trial, so the model's prediction is taken off
first: with the lifted model (eq. 3.1, eq. 4.2 with noise) the output of
trial i that Ĝ_j does not explain,

    z_{j,i} = y_{j,i} − Ĝ_j u_{j,i},

is the same at every trial for a plant that stays, but for what differs
independently from trial to trial (measurement noise, a random initial
state, an iteration-varying disturbance), and it moves along the trials
for a plant that drifts.  A drift of agent j's output gain by r_j per
trial (as :meth:`~masilc.identification.diagnostics.NoiseProbe.drift_rate`
measures it in the identification) moves z_{j,i} by r_j y_{j,i}, so the
test projects z on the current output's direction,
L_{j,i} = ⟨z_{j,i}, y_{j,k}⟩ / ‖y_{j,k}‖, and fits a straight line over the
last m trials, i = k − m + 1..k:

    L_{j,i} = α_j + β_j i + a_{j,i},     t_j = β̂_j / se(β̂_j),

with se(β̂_j) from the fit's own residuals (m − 2 degrees of freedom).  A
disturbance that is independent from trial to trial has no trend: t_j is
Student-t under that hypothesis whatever its size or shape (a random
initial state moves a few directions of the output by a lot: a ratio of
mean squares over samples would take it for drift, a trend over trials
does not).  The plant drifts when |t_j| exceeds the t quantile at the
false-alarm level :data:`FALSE_ALARM` for some agent whose trend the model's
own error cannot explain: the model error ε (relative, what the
validations measured) times the largest predicted change of the output
over the window, ε max_i ‖Ĝ_j (u_{j,i} − u_{j,k})‖, must stay below
:data:`MODEL_SHARE` times the trend's size |β̂_j| (m − 1) (an input still
converging moves (G_j − Ĝ_j) u_{j,i} steadily too).  The rate is
r̂_j = β̂_j / ‖y_{j,k}‖.

Each agent needs its own u_j, y_j, Ĝ_j and the last m trials' z_j (one
product Ĝ_j u_j per trial); the decision that the plant drifts is an OR
over agents (one max-consensus).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from masilc._batched import matvec
from masilc._validation import positive_int
from masilc.errors import MasilcError

__all__ = ["DriftWatch", "WINDOW", "FALSE_ALARM", "MODEL_SHARE"]

#: m, the learning trials the trend is fitted over.
WINDOW = 20
#: Probability that a plant that stays passes the test at one trial and agent (two-sided).
FALSE_ALARM = 1e-6
#: The model error may explain at most this share of an agent's trend for the agent to be judged.
MODEL_SHARE = 0.5


def _threshold(window: int) -> float:
    # start-up: scipy.special costs ~0.05 s to import
    from scipy.special import stdtrit   # the inverse CDF of Student's t

    return float(stdtrit(window - 2, 1.0 - FALSE_ALARM / 2.0))


@dataclass(frozen=True)
class DriftWatch:
    """The last m learning trials' outputs and unexplained outputs (immutable: :meth:`add` returns a new one).

    Attributes
    ----------
    window : int
        m.
    outputs : tuple of ndarray
        y_i ``(M, N)``, oldest first.
    unexplained : tuple of ndarray
        z_i = y_i − Ĝ u_i ``(M, N)``.
    threshold : float
        The |t| above which an agent's trend is drift.
    """

    window: int
    outputs: tuple
    unexplained: tuple
    threshold: float

    @classmethod
    def start(cls, window: int = WINDOW) -> "DriftWatch":
        m = positive_int(window, "drift window", minimum=4)
        return cls(window=m, outputs=(), unexplained=(), threshold=_threshold(m))

    def add(self, lifted, u, y) -> "DriftWatch":
        """The watch after trial (u, y) ``(M, N)`` with the model Ĝ ``(M, N, N)``."""
        y = np.array(y, dtype=float)
        z = y - matvec(lifted, np.asarray(u, dtype=float))
        m = self.window
        return DriftWatch(window=m, outputs=(*self.outputs, y)[-m:], unexplained=(*self.unexplained, z)[-m:],
                          threshold=self.threshold)

    def test(self, model_error: float) -> dict | None:
        """The drift the window shows (JSON-able: t, threshold, rate per agent, agents judged), or None.

        Parameters
        ----------
        model_error : float
            ε >= 0, the relative error of Ĝ's predictions the validations measured.
        """
        m = self.window
        if len(self.outputs) < m:
            return None
        if not model_error >= 0:
            raise MasilcError(f"drift watch: model_error must be >= 0, got {model_error}")
        Y, Z = np.stack(self.outputs), np.stack(self.unexplained)          # (m, M, N)
        y = Y[-1]
        norm = np.sqrt(np.sum(y * y, axis=1))                             # (M,)
        unit = np.divide(y, norm[:, None], out=np.zeros_like(y), where=norm[:, None] > 0)
        L = np.einsum("imn,mn->im", Z, unit)                               # (m, M)
        i = np.arange(m) - (m - 1) / 2.0
        sii = float(np.sum(i * i))
        beta = np.einsum("i,im->m", i, L) / sii
        resid = L - L.mean(axis=0) - np.outer(i, beta)
        se = np.sqrt(np.sum(resid * resid, axis=0) / (m - 2) / sii)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(se > 0, beta / se, np.where(beta != 0, np.inf, 0.0))
        predicted = (Y - Z) - (Y[-1] - Z[-1])[None]                         # Ĝ (u_i − u_k)
        change = np.sqrt(np.sum(predicted * predicted, axis=2)).max(axis=0)
        judged = (norm > 0) & (model_error * change <= MODEL_SHARE * np.abs(beta) * (m - 1))
        moving = judged & (np.abs(t) > self.threshold)
        if not np.any(moving):
            return None
        rate = np.divide(beta, norm, out=np.zeros_like(beta), where=norm > 0)
        j = int(np.argmax(np.where(moving, np.abs(t), -np.inf)))
        return {"t": [float(x) for x in t], "threshold": self.threshold, "rate": [float(x) for x in rate],
                "judged": [bool(x) for x in judged], "window": m,
                "note": (f"over the last {m} learning trials agent {j + 1}'s output, beyond the model's prediction, "
                         f"moved steadily along its own direction (trend {float(rate[j]):.3g} of it per trial, "
                         f"t = {float(t[j]):.3g}, |t| > {self.threshold:.3g}): the plant drifts from trial to trial")}
