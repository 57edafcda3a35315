"""Forecast of any law's learning on the identified model, before any learning trial.

The identified lifted matrices Ĝ_j and the base trial's output ŷ_0 give a
model of the plant's trials: ŷ(u) = ŷ_0 + Ĝ (u − u_0) (eq. 3.1; the base
estimate of a least-squares design replaces ŷ_0 when there is one).
:func:`forecast` runs the law itself on that model, with the consensus
error ξ = P(y_d − ŷ) of eq. 3.18, so the same code path serves linear laws
(where it equals e_{k+1} = T_k e_k of :func:`~masilc.analysis.convergence.predict_errors`),
projected laws and laws with memory (the gate and the iterate averaging of
:mod:`masilc.laws.gated` and :mod:`masilc.laws.averaged` included).  No
plant trial is spent.  Under measurement noise,
:func:`masilc.analysis.noise_forecast.noisy_forecast` runs the law on the
same model with simulated noise.  The text of ``masilc check --predict``
is :func:`masilc.tuning.prediction.prediction_lines`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from masilc._batched import matvec
from masilc._threads import blas_threads
from masilc._validation import positive_int
from masilc.errors import MasilcError

__all__ = ["Forecast", "forecast", "model_base_output"]

#: A forecast stops once max|e| exceeds this multiple of the initial error (it has blown up).
BLOW_UP = 1e6
#: Up to this many agents a forecast multiplies by P dense.
DENSE_P_LIMIT = 64


@dataclass(frozen=True)
class Forecast:
    """Predicted noise-free learning of one law on the identified model.

    Attributes
    ----------
    law : dict
        The law's parameters (``law.to_dict()``).
    error_max : ndarray, shape (K+1,)
        max_{j,t} |ê_k| for k = 0..K (inf after a blow-up).
    error_norm : ndarray, shape (K+1,)
        ‖ê_k‖₂.
    input_max : ndarray, shape (K+1,)
        max_{j,t} |u_k|.
    """

    law: dict
    error_max: np.ndarray
    error_norm: np.ndarray
    input_max: np.ndarray

    @property
    def initial(self) -> float:
        return float(self.error_max[0])

    @property
    def final(self) -> float:
        return float(self.error_max[-1])

    @property
    def peak(self) -> float:
        return float(self.error_max.max())

    @property
    def peak_ratio(self) -> float:
        """peak / initial max |e|."""
        return self.peak / self.initial if self.initial > 0 else float(self.peak > 0)

    @property
    def never_above_initial(self) -> bool:
        """max |ê_k| <= max |ê_0| at every k (to 1e-9 relative)."""
        return bool(np.all(self.error_max <= self.initial * (1 + 1e-9)))

    @property
    def monotone(self) -> bool:
        """‖ê_k‖₂ never increases."""
        return bool(np.all(np.diff(self.error_norm) <= 1e-12 * max(self.error_norm[0], 1e-300)))

    @property
    def blown_up_at(self) -> int | None:
        """The k at which the forecast stopped because max |ê_k| passed :data:`BLOW_UP` times
        the initial error (or stopped being finite), else None; entries after it are inf."""
        finite = np.isfinite(self.error_max)
        if finite.all():
            return None
        last = int(np.argmin(finite)) - 1          # the last finite entry, where the loop broke
        return max(last, 0)

    def trials_to(self, tolerance: float) -> int | None:
        """First k with max |ê_k| <= tolerance (learning trials after iteration 0), or None."""
        hit = np.flatnonzero(self.error_max <= tolerance)
        return int(hit[0]) if hit.size else None

    def to_dict(self, tolerance: float | None = None) -> dict:
        out = {"law": self.law, "initial": self.initial, "final": self.final, "peak": self.peak,
               "never_above_initial": self.never_above_initial, "monotone": self.monotone,
               "input_max": float(self.input_max.max())}
        if tolerance is not None:
            out["trials_to_tolerance"] = self.trials_to(tolerance)
        return out


def model_operands(problem, model, what: str):
    """What a forecast iterates on: Ĝ ``(M, N, N)``, ŷ_0, u_0 ``(M, N)`` and y_d ``(1, N)``.

    ``what`` names the caller in the error raised when the identification kept no Ĝ.
    """
    G = None if model is None else model.lifted
    if G is None:
        raise MasilcError(f"{what}: needs the identified lifted matrices")
    return (np.asarray(G, dtype=float), model_base_output(model), np.asarray(problem.u0, dtype=float),
            problem.reference[None, :])


def model_base_output(model) -> np.ndarray:
    """ŷ_0: the base estimate of a least-squares design, else the mean measured base output."""
    base = model.base_estimate
    if base is None:
        base = np.asarray(model.base_outputs, dtype=float).mean(axis=0)
    return np.asarray(base, dtype=float)


@blas_threads()
def forecast(law, problem, model, iterations: int, *, safeguards=None, state=None) -> Forecast:
    """Run ``law`` on the identified model for K iterations (no plant trial).

    Parameters
    ----------
    law : Law
    problem : ILCProblem
    model : IdentificationResult
        Needs ``lifted`` (M, N, N) and a base output.
    iterations : int
        K.
    safeguards : Safeguards, optional
        Handed to ``law.init`` (the input limit of a projected law).
    state : optional
        A state from ``law.init`` to reuse.
    """
    K = positive_int(iterations, "iterations K", minimum=0)
    G, y0, u0, ref = model_operands(problem, model, "forecast")
    # small graphs: a dense P (a sparse product's overhead dominates a forecast's iteration there)
    P = problem.topology.P if problem.n_agents <= DENSE_P_LIMIT else problem.topology.P_sparse
    if state is None:
        state = law.init(problem, model, safeguards=safeguards)
    emax, enorm, umax = (np.full(K + 1, np.inf) for _ in range(3))
    u = u0.copy()
    with np.errstate(over="ignore", invalid="ignore"):
        for k in range(K + 1):
            y = y0 + matvec(G, u - u0)
            e = ref - y
            emax[k], enorm[k], umax[k] = np.abs(e).max(), np.linalg.norm(e), np.abs(u).max()
            if k == K or not np.isfinite(emax[k]) or emax[k] > BLOW_UP * max(emax[0], 1e-300):
                break
            u, state = law.step(state, k, u, y, P @ e)
    return Forecast(law=law.to_dict(), error_max=emax, error_norm=enorm, input_max=umax)
