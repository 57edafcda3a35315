"""A validation trial's prediction error as a causal perturbation of the identified Markov matrices.

The identified model of eq. 3.1 predicts a trial's change Δy_j ≈ Ĝ_j Δu_j.
A validation trial (:func:`~masilc.identification.model_error.validation_error`)
measures the residual r_j = Δy_j − Ĝ_j Δu_j along the step Δu_j that
learning actually took.  The smallest (Frobenius) change E_j of Ĝ_j that
explains it and keeps the plant causal (lower triangular, as the lifted
matrices of eq. 3.1 are) is the row-wise secant (Broyden) update

    E_j(t, s) = r_j(t) Δu_j(s) / Σ_{s' <= t} Δu_j(s')²,     s <= t,

so that (Ĝ_j + E_j) Δu_j = Δy_j exactly, and for any other input change x

    (E_j x)(t) = r_j(t) · Σ_{s <= t} Δu_j(s) x(s) / Σ_{s <= t} Δu_j(s)².

This is the structure of the error a nonlinear plant shows (state-dependent
gains, friction, a saturating actuator): it is the plant's departure from
Ĝ_j *in the direction the law steps*, not a common gain of every direction.
A law whose next steps resemble the validated one meets it in full; a law
that steps elsewhere meets only the projection of its step on Δu_j.
:class:`CausalSecant` applies E_j without forming the ``(M, N, N)`` array
(O(MN) per product).  Rows t where Δu_j has not yet moved (Σ_{s<=t}
Δu_j(s)² at most :data:`RESOLUTION` times its total) get no perturbation: no
input change explains what they show.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["CausalSecant", "RESOLUTION"]

#: Rows whose input energy so far is at most this share of the step's total carry no perturbation.
RESOLUTION = 1e-6


@dataclass(frozen=True)
class CausalSecant:
    """E_j of the module doc, kept as its residual and step: ``(E_j x)(t) = r_j(t) ⟨Δu_j, x⟩_{<=t} / ‖Δu_j‖²_{<=t}``.

    Attributes
    ----------
    residual : ndarray, shape (M, N)
        r_j, the part of the validation's residual the perturbation reproduces.
    step : ndarray, shape (M, N)
        Δu_j, the validated input change.
    """

    residual: np.ndarray
    step: np.ndarray

    def __post_init__(self):
        r = np.asarray(self.residual, dtype=float)
        du = np.asarray(self.step, dtype=float)
        if r.shape != du.shape or r.ndim != 2:
            raise ValueError(f"causal secant: residual {r.shape} and step {du.shape} must both be (M, N)")
        object.__setattr__(self, "residual", r)
        object.__setattr__(self, "step", du)

    def _energy(self) -> np.ndarray:
        """``(M, N)``: Σ_{s<=t} Δu_j(s)², with the rows below :data:`RESOLUTION` of the total set to inf."""
        c = np.cumsum(self.step * self.step, axis=1)
        return np.where(c > RESOLUTION * c[:, -1:], c, np.inf)

    def apply(self, x) -> np.ndarray:
        """``E_j x_j`` for every agent: x ``(M, N)`` -> ``(M, N)``."""
        x = np.asarray(x, dtype=float)
        return self.residual * np.cumsum(self.step * x, axis=1) / self._energy()

    def matrices(self) -> np.ndarray:
        """The ``(M, N, N)`` lower-triangular E_j (for inspection; :meth:`apply` does not form them)."""
        return np.tril((self.residual / self._energy())[:, :, None] * self.step[:, None, :])

    def relative(self, lifted) -> np.ndarray:
        """``(M,)``: ‖E_j Δu_j‖₂ / ‖Ĝ_j Δu_j‖₂, the perturbation along its own step against the model's prediction."""
        G = np.asarray(lifted, dtype=float)
        predicted = np.linalg.norm(np.matmul(G, self.step[:, :, None])[:, :, 0], axis=1)
        own = np.linalg.norm(self.apply(self.step), axis=1)
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(predicted > 0, own / predicted, 0.0)
