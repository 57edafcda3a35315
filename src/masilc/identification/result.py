"""Results of the identification designs other than the paper's N-step method.

:class:`DesignResult` is an :class:`~masilc.identification.nstep.IdentificationResult`
(every consumer of one accepts it) with the design's name, its band and the
residual noise estimate; :class:`NoIdentification` is what ``method =
"none"`` gives: no trials, no model.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from masilc.identification.nstep import IdentificationResult

__all__ = ["DesignResult", "NoIdentification", "method_of"]


@dataclass(frozen=True)
class DesignResult(IdentificationResult):
    """An identification by least squares on a perturbation design.

    Attributes (besides those of IdentificationResult)
    ----------
    method : str
        "comb", "random", "auto" (what ran).
    bandwidth : int
        w: Markov parameters identified per row (``lifted`` is zero below the band).
    noise_std : float or None
        Residual standard deviation of the fit (an estimate of χ), None
        without spare trials.
    base_estimate : ndarray, shape (M, N), or None
        The least-squares estimate of the noise-free output of u0
        (``base_outputs`` holds the measured base trial, as for N-step).
    details : dict
        JSON-able facts of the design (spacing, trials, what auto chose and why).
    """

    method: str = "comb"
    bandwidth: int = 1
    noise_std: float | None = None
    base_estimate: np.ndarray | None = None
    details: dict | None = None


@dataclass(frozen=True)
class NoIdentification:
    """``method = "none"``: no identification trials and no model.

    Only laws with ``needs = "none"`` (model-free ones) can learn with it.
    """

    n_agents: int
    horizon: int
    method: str = "none"
    trials: int = 0
    iocp: None = None
    lifted: None = None
    variance: None = None
    repeats: int = 0
    details: dict | None = None


def method_of(identification) -> str:
    """The design name of any identification result ("n-step" for the paper's)."""
    if identification is None:
        return "none"
    return getattr(identification, "method", "n-step")


def _as_result(est, *, method: str, trials: int, delta: np.ndarray, base_output: np.ndarray,
               details: dict) -> DesignResult:
    """A DesignResult from a solved :class:`BandedLeastSquares` (used by the designs)."""
    theta = est.solve(what=f"{method} identification")
    lifted, base = est.unpack(theta)
    var = est.residual_variance(theta)
    noise = None
    if var is not None and np.any(np.isfinite(var)):
        noise = float(np.sqrt(np.nanmean(var)))
    iocp = lifted[:, np.arange(lifted.shape[1]), np.arange(lifted.shape[1])].copy()
    return DesignResult(iocp=iocp, variance=None, experiments=iocp[None].copy(), lifted=lifted,
                        base_outputs=np.asarray(base_output, dtype=float)[None], delta=delta, repeats=1,
                        trials=trials, method=method, bandwidth=est.bandwidth, noise_std=noise,
                        base_estimate=base, details=details)
