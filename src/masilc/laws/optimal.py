"""Model-based laws on the identified lifted matrices: gradient and norm-optimal ILC.

Gradient ILC (steepest descent of ½‖ξ_j − Ĝ_j Δu_j‖² at Δu_j = 0)::

    Δu_j = γ_k Ĝ_jᵀ ξ_j / ‖Ĝ_j‖₂²

The gain is taken relative to 1/‖Ĝ_j‖₂², so that γ is dimensionless:
for one agent alone (P = I) 0 < γ < 2 gives a monotone decrease.

Norm-optimal ILC (Amann, Owens and Rogers): the update minimises
‖ξ_j − Ĝ_j Δu_j‖² + r ‖Δu_j‖², i.e.::

    Δu_j = γ_k (Ĝ_jᵀ Ĝ_j + r I)⁻¹ Ĝ_jᵀ ξ_j

with γ = 1 the optimiser itself.  (Ĝ_jᵀĜ_j + rI) is Cholesky-factored
once per agent in ``init`` and K_j = (Ĝ_jᵀĜ_j + rI)⁻¹Ĝ_jᵀ is kept; each
update is then one matrix-vector product per agent.  Both laws need the
whole identified Ĝ_j (``needs = "lifted"``) and give dense, non-causal
K_j, whose convergence :mod:`masilc.analysis.convergence` decides by an
eigenvalue computation rather than the block-triangular shortcut.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.linalg import LinAlgError   # the class scipy.linalg raises

from masilc._threads import blas_threads
from masilc._validation import finite_real
from masilc.errors import MasilcError
from masilc.laws.base import register_law
from masilc.laws.linear import LinearLaw

__all__ = ["GradientLaw", "NormOptimalLaw"]


@register_law
@dataclass(frozen=True)
class GradientLaw(LinearLaw):
    """Gradient ILC: Δu_j = γ_k Ĝ_jᵀ ξ_j / ‖Ĝ_j‖₂² (see the module doc).

    Parameters
    ----------
    gain : float
        γ > 0, relative to 1/‖Ĝ_j‖₂².
    schedule : Schedule
    """

    name = "gradient"
    needs = "lifted"

    def build(self, problem, part) -> np.ndarray:
        G = part
        with blas_threads():   # one SVD per agent
            norms = np.linalg.norm(G, 2, axis=(1, 2))
        if np.any(norms == 0):
            raise MasilcError(f"lifted: agent {int(np.argmax(norms == 0)) + 1} has an all-zero identified G_j")
        return np.transpose(G, (0, 2, 1)) / norms[:, None, None] ** 2


@register_law
@dataclass(frozen=True)
class NormOptimalLaw(LinearLaw):
    """Norm-optimal ILC: Δu_j = γ_k (Ĝ_jᵀĜ_j + rI)⁻¹Ĝ_jᵀ ξ_j (see the module doc).

    Parameters
    ----------
    weight : float
        r >= 0, the input-change weight; r = 0 needs every Ĝ_j invertible.
    gain : float
        γ > 0 (1: the optimiser).
    schedule : Schedule
    """

    weight: float = 0.01

    name = "norm-optimal"
    needs = "lifted"

    def __post_init__(self):
        super().__post_init__()
        object.__setattr__(self, "weight", finite_real(self.weight, f"law {self.name!r} weight", nonnegative=True))

    def build(self, problem, part) -> np.ndarray:
        from scipy.linalg import cho_factor, cho_solve   # start-up: not needed to load a scenario

        G = part
        M, N, _ = G.shape
        K = np.empty_like(G)
        eye = np.eye(N)
        with blas_threads():   # one product, Cholesky factorisation and solve per agent
            for j in range(M):
                try:
                    factor = cho_factor(G[j].T @ G[j] + self.weight * eye, lower=True)
                except LinAlgError:
                    raise MasilcError(f"law 'norm-optimal': G_j'G_j + r I is singular for agent {j + 1} "
                                      f"(r = {self.weight:g}); use a weight r > 0") from None
                K[j] = cho_solve(factor, G[j].T)
        return K
