"""A noise-aware first step: agent j holds its input while its ξ_j is indistinguishable from noise.

Where agents start from the same output (identical agents, the same u_0),
an agent that does not see the leader has a true consensus error
ξ_j = Σ_i a_{j,i}(y_i − y_j) = 0 at k = 0: what it measures is noise
alone, ξ_j = −Σ_i P_{j,i} v_i (eq. 3.18 with the noise of Assumption 4),
and any update from it can only move its error at random, up as often as
down.  :class:`GatedLaw` wraps a law so that agent j learns from the
first trial whose ξ_j is significant, and from every trial after it:

    awake_j ← awake_j or ‖ξ_{j,k}‖² > χ²_{N, 1−α} · χ̂² Σ_i P_{j,i}²,

and the wrapped law is stepped with ξ_j replaced by 0 while agent j is
not awake.  Under the null hypothesis (true ξ_j = 0, white Gaussian
noise of std χ̂ on every agent's outputs) ‖ξ_j‖²/(χ̂² Σ_i P_{j,i}²) is
chi-square with N degrees of freedom, so an agent whose ξ_j is noise only
stays held with probability 1 − α per trial.  Once awake an agent is
never held again, so the gate adds no floor later.  Agent j needs only
its own ξ_j, its own row of P (its weights a_{j,i} and s_j) and the noise
level: the law stays distributed.

With a zero ξ_j every linear law, the projected law and the heavy-ball
law of an agent that has not moved leave u_j unchanged; so a held agent
keeps its input, and with χ̂ = 0 the gate only holds agents whose ξ_j is
exactly zero, which changes nothing.  The law is nonlinear (``operator``
is None); once every agent is awake it equals its base, whose operator
:meth:`GatedLaw.analysis_operator` hands to the analysis.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from masilc._validation import finite_real
from masilc.errors import MasilcError
from masilc.identification.diagnostics import estimated_noise
from masilc.laws.base import Law, register_law
from masilc.laws.reciprocal import ReciprocalIOCPLaw

__all__ = ["GatedLaw", "GatedState", "wake_thresholds"]


def wake_thresholds(P, horizon: int, noise_std: float, level: float) -> np.ndarray:
    """Per agent, the value of ‖ξ_j‖² above which ξ_j is not noise alone at level α.

    Parameters
    ----------
    P : ndarray, shape (M, M)
        L + S.
    horizon : int
        N, the samples of ξ_j (its degrees of freedom).
    noise_std : float
        χ̂ >= 0, the measurement noise std of every agent's outputs.
    level : float
        α in (0, 1), the probability that noise alone passes the threshold.

    Returns
    -------
    ndarray, shape (M,)
        χ²_{N, 1−α} · χ̂² Σ_i P_{j,i}².
    """
    # start-up: scipy.special costs ~0.05 s to import
    from scipy.special import chdtri   # the inverse survival function of chi-square

    P = np.asarray(P, dtype=float)
    return float(chdtri(horizon, level)) * noise_std ** 2 * np.einsum("ji,ji->j", P, P)


@dataclass(frozen=True)
class GatedState:
    """The base law's state, the thresholds and which agents are awake.

    Attributes
    ----------
    base : object
    threshold : ndarray, shape (M,) or ()
        ‖ξ_j‖² above which agent j wakes (:func:`wake_thresholds`).
    awake : ndarray of bool, shape (M,) or (), or None
        None before the first update (no agent awake yet).
    """

    base: object
    threshold: np.ndarray
    awake: np.ndarray | None = None


@register_law
@dataclass(frozen=True)
class GatedLaw(Law):
    """Hold agent j until its ξ_j is significant, then run ``base`` (see the module doc).

    Parameters
    ----------
    base : Law
        The wrapped law (the paper's by default).
    level : float
        α in (0, 1): the false-alarm probability of the test, per agent and trial.
    noise_std : float, optional
        χ̂ >= 0; by default the noise the identification estimated (0 if it estimated none).
    """

    base: Law = field(default_factory=ReciprocalIOCPLaw)
    level: float = 1e-3
    noise_std: float | None = None

    name = "gated"
    linear = False

    def __post_init__(self):
        if not isinstance(self.base, Law):
            raise MasilcError(f"law 'gated': base must be a law, got {type(self.base).__name__}")
        level = finite_real(self.level, "law 'gated' level", positive=True)
        if level >= 1:
            raise MasilcError(f"law 'gated' level: must be in (0, 1), got {level}")
        object.__setattr__(self, "level", level)
        if self.noise_std is not None:
            object.__setattr__(self, "noise_std", finite_real(self.noise_std, "law 'gated' noise_std",
                                                              nonnegative=True))

    @property
    def needs(self) -> str:
        return self.base.needs

    def init(self, problem, model, *, safeguards=None) -> GatedState:
        chi = self.noise_std
        if chi is None:
            chi = (estimated_noise(model) if model is not None else None) or 0.0
        threshold = wake_thresholds(problem.topology.P, problem.horizon, chi, self.level)
        return GatedState(base=self.base.init(problem, model, safeguards=safeguards), threshold=threshold)

    @staticmethod
    def _wake(state: GatedState, xi) -> np.ndarray:
        xi = np.asarray(xi, dtype=float)
        significant = np.sum(xi * xi, axis=-1) > state.threshold
        return significant if state.awake is None else (state.awake | significant)

    def step(self, state: GatedState, k: int, u, y, xi):
        awake = self._wake(state, xi)
        u_next, base = self.base.step(state.base, k, u, y, np.where(awake[:, None], xi, 0.0))
        return u_next, dataclasses.replace(state, base=base, awake=awake)

    def agent_state(self, state: GatedState, j: int) -> GatedState:
        return GatedState(base=self.base.agent_state(state.base, j), threshold=state.threshold[j],
                          awake=None if state.awake is None else state.awake[j])

    def agent_step(self, agent_state: GatedState, k: int, u_j, y_j, xi_j):
        awake = self._wake(agent_state, xi_j)
        xi_used = np.asarray(xi_j, dtype=float) if awake else np.zeros_like(np.asarray(xi_j, dtype=float))
        u_next, base = self.base.agent_step(agent_state.base, k, u_j, y_j, xi_used)
        return u_next, dataclasses.replace(agent_state, base=base, awake=awake)

    def operator(self, state, k: int):
        return None

    def analysis_operator(self, state: GatedState, k: int):
        """The base law's K_j: the gated law equals its base once every agent is awake."""
        return self.base.analysis_operator(state.base, k)
