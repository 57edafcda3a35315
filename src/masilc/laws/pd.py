"""Model-free P-type and PD-type ILC on the consensus error, with a zero-phase Q-filter.

P-type (Arimoto's law on ξ)::

    Δu_j(t) = γ_k ξ_j(t+1)

PD-type, with the difference of ξ over time (ξ_j(0) taken as 0)::

    Δu_j(t) = γ_k [ξ_j(t+1) + d (ξ_j(t+1) − ξ_j(t))]

Both need no identification trials at all (``needs = "none"``).  With
``filter_pole`` = a in (0, 1) the correction is passed through a
zero-phase low-pass Q-filter before it is added: Q = Fᵀ F with F the
lifted first-order low-pass y(t) = a y(t−1) + (1 − a) x(t) (lower
triangular Toeplitz), i.e. the filter run forward and then backward in
time (as ``filtfilt`` does), so Q is symmetric with no phase lag.  The
filter acts on the increment, Δu_j = Q(γ_k ξ_j): the lifted error map
keeps the form T = I − blkdiag(G_j K_j)(P ⊗ I) with the dense,
non-causal K_j = γ_k Q (or γ_k Q D for PD), and the learning still drives
the error to zero where it converges.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from masilc._threads import blas_threads
from masilc._validation import finite_real
from masilc.errors import MasilcError
from masilc.laws.base import register_law
from masilc.laws.linear import LinearLaw

__all__ = ["PTypeLaw", "PDTypeLaw", "zero_phase_filter"]


def zero_phase_filter(horizon: int, pole: float) -> np.ndarray:
    """Q = Fᵀ F, the forward-backward first-order low-pass, ``(N, N)``.

    Parameters
    ----------
    horizon : int
        N.
    pole : float
        a in [0, 1): 0 gives Q = I; larger a filters more.

    Examples
    --------
    >>> Q = zero_phase_filter(4, 0.5)
    >>> bool(np.allclose(Q, Q.T))
    True
    """
    t = np.arange(horizon)
    lag = t[:, None] - t[None, :]
    F = np.where(lag >= 0, (1.0 - pole) * pole ** np.clip(lag, 0, None), 0.0)
    return F.T @ F


def _pole(value, name) -> float:
    a = finite_real(value, name, nonnegative=True)
    if a >= 1:
        raise MasilcError(f"{name}: must be in [0, 1), got {a}")
    return a


@register_law
@dataclass(frozen=True)
class PTypeLaw(LinearLaw):
    """P-type ILC on ξ: Δu_j = γ_k Q ξ_j (model-free; see the module doc).

    Parameters
    ----------
    gain : float
        γ > 0.
    schedule : Schedule
    filter_pole : float
        Pole a of the zero-phase Q-filter, in [0, 1); 0 (default) = no filter.
    """

    filter_pole: float = 0.0

    name = "p-type"
    needs = "none"

    def __post_init__(self):
        super().__post_init__()
        object.__setattr__(self, "filter_pole", _pole(self.filter_pole, f"law {self.name!r} filter_pole"))

    def _difference(self, N: int) -> np.ndarray | None:
        return None

    def build(self, problem, part) -> np.ndarray:
        M, N = problem.n_agents, problem.horizon
        D = self._difference(N)
        if self.filter_pole == 0 and D is None:
            return np.ones((M, N))
        K = np.eye(N) if D is None else D
        if self.filter_pole > 0:
            with blas_threads():   # two N x N products
                K = zero_phase_filter(N, self.filter_pole) @ K
        return np.broadcast_to(K, (M, N, N)).copy()


@register_law
@dataclass(frozen=True)
class PDTypeLaw(PTypeLaw):
    """PD-type ILC on ξ: Δu_j(t) = γ_k Q[ξ_j(t+1) + d (ξ_j(t+1) − ξ_j(t))] (model-free).

    Parameters
    ----------
    gain : float
        γ > 0 (the P gain).
    d_gain : float
        d >= 0, the D gain relative to the P gain.
    schedule : Schedule
    filter_pole : float
    """

    d_gain: float = 0.5

    name = "pd-type"
    needs = "none"

    def __post_init__(self):
        super().__post_init__()
        object.__setattr__(self, "d_gain", finite_real(self.d_gain, f"law {self.name!r} d_gain", nonnegative=True))

    def _difference(self, N: int) -> np.ndarray:
        # (1 + d) ξ(t+1) − d ξ(t): lower bidiagonal, causal
        return (1.0 + self.d_gain) * np.eye(N) - self.d_gain * np.eye(N, k=-1)
