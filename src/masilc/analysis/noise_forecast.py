"""Monte Carlo forecast under measurement noise, on the identified model, before any learning trial.

:func:`~masilc.analysis.forecast.forecast` runs a law on the identified
model ŷ(u) = ŷ_0 + Ĝ(u − u_0) without noise.  Under noise the law sees
ŷ(u) + v with v ~ N(0, χ̂²) white over agents, samples and trials
(Assumption 4, with the χ̂ the identification estimated), and what
matters is the *true* error y_d − ŷ(u) it leaves: the noise floor of a
constant gain, what averaging removes, the rise a noise-driven first step
can cause.  :func:`noisy_forecast` runs the law on a few noise sequences
drawn from a seeded generator and records the model's noise-free error
of every iteration.  With ``model_error`` each sequence also draws the
plant it runs on, G_j = Ĝ_j + E_j with independent N(0, σ_G²) entries E_j
where Ĝ_j is nonzero on and below the diagonal (the identification's
standard error: √(2/Q)·χ̂/δ for the N-step design, Theorem 3), while the
law keeps using Ĝ_j: a law that only works on the exact model (a near
inverse of an ill-conditioned Ĝ_j) shows it here.  With ``gain_factors``
sequence i's plant is also scaled per agent, G_j = f_{i,j}·Ĝ_j (+ E_j): a
gain the model has wrong by a common factor (what a validation trial
measures, and what an actuator's saturation does), which moves every
eigenvalue of G_j K_j together and finds the laws whose steps only suit
the exact gain.  With ``input_map`` the plants are Hammerstein: a static map
ψ_j of the inputs before G_j (a gain that depends on the amplitude, as a
saturating actuator's; fitted on trials by
:func:`~masilc.analysis.input_map.fit_input_map`).  With ``secant`` sequence
i's plant adds c_i·E_j, a causal perturbation measured along one step (a
validation's residual mapped back to the Markov matrices,
:mod:`masilc.identification.secant`).  No plant trial is spent; the cost is a few runs of the
law on the model.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from masilc._batched import matvec
from masilc._csr import RowProduct
from masilc._deferred import deferred
from masilc._threads import blas_threads
from masilc._validation import finite_real, positive_int
from masilc.analysis.forecast import BLOW_UP, model_operands
from masilc.errors import MasilcError

__all__ = ["NoisyForecast", "noisy_forecast", "drawn_plant", "model_standard_error", "secant_operands"]


@dataclass(frozen=True)
class NoisyForecast:
    """The true (model, noise-free) error of a law run on the model with simulated measurement noise.

    Attributes
    ----------
    law : dict
        ``law.to_dict()``.
    noise_std : float
        χ̂ of the simulated noise.
    error_max : ndarray, shape (S, K+1)
        max_{j,t} |ê_k| per noise sequence and iteration (inf after a blow-up).
    input_max : ndarray, shape (S, K+1)
        max_{j,t} |u_k|.
    stopped : bool
        The forecast stopped at its ``stop_above`` bound (:func:`noisy_forecast`): the entries
        after it, and the sequences after its own, were not run (inf).

    ``error_max`` and ``input_max`` may be given as one :class:`masilc._deferred.Deferred`
    each (the forecast run when they are first read).
    """

    law: dict
    noise_std: float
    error_max: np.ndarray = deferred()
    input_max: np.ndarray = deferred()
    stopped: bool = False

    @property
    def initial(self) -> float:
        return float(self.error_max[0, 0])

    @property
    def final(self) -> float:
        """Mean over the noise sequences of the true max|e| after K iterations."""
        return float(np.mean(self.error_max[:, -1]))

    @property
    def final_spread(self) -> float:
        """Standard deviation over the noise sequences of the final true max|e|."""
        return float(np.std(self.error_max[:, -1]))

    @property
    def peak_ratio(self) -> float:
        """Largest true max|e| over all iterations and sequences, relative to the initial one."""
        return float(self.error_max.max() / self.initial) if self.initial > 0 else float(self.error_max.max() > 0)

    @property
    def never_above_initial(self) -> bool:
        """True max|e| never above the initial one, in every sequence (to 1e-9 relative)."""
        return bool(np.all(self.error_max <= self.initial * (1 + 1e-9)))

    def to_dict(self) -> dict:
        return {"law": self.law, "noise_std": self.noise_std, "sequences": int(self.error_max.shape[0]),
                "final_mean": self.final, "final_std": self.final_spread, "peak_ratio": self.peak_ratio,
                "never_above_initial": self.never_above_initial, "input_max": float(self.input_max.max())}


def model_standard_error(model, noise_std: float) -> np.ndarray:
    """σ_G per agent and input time ``(M, N)``: √(2/Q)·χ̂/δ_{j,s}, the standard error of Ĝ_j[:, s] (Theorem 3)."""
    delta = np.asarray(model.delta, dtype=float)
    repeats = int(model.repeats or 1)
    G = np.asarray(model.lifted)
    return np.broadcast_to(np.sqrt(2.0 / repeats) * noise_std / delta, G.shape[:2]).copy()


@blas_threads()
def secant_operands(secant, secant_scales, sequences: int):
    """``(scales (S,), E (M, N, N) or None)``: each sequence's multiple of the secant perturbation and its matrices."""
    if secant is None:
        return np.zeros(sequences), None
    scales = np.asarray(secant_scales, dtype=float) if secant_scales is not None else np.ones(sequences)
    if scales.shape != (sequences,) or not np.all(np.isfinite(scales)):
        raise MasilcError(f"secant_scales: expected {sequences} finite values, got shape {scales.shape}")
    return scales, secant.matrices()


def drawn_plant(G, gain_factor, scale, secant_lifted, causal, model_error, draw):
    """One drawn plant ``(M, N, N)``: Ĝ with its output gains times ``gain_factor`` ``(M,)`` (None: as they are),
    plus ``scale`` times the secant perturbation, plus, where ``causal`` (None: no model error), the model
    error's standard deviations times the standard normal ``draw`` ``(M, N, N)``."""
    plant = G if gain_factor is None else G * gain_factor[:, None, None]
    if scale:
        plant = plant + scale * secant_lifted
    if causal is not None:
        sd = np.asarray(model_error, dtype=float)
        sd = sd if sd.ndim == 3 else np.broadcast_to(sd, G.shape[:2])[:, None, :]
        plant = plant + np.where(causal, sd * draw, 0.0)
    return plant


def noisy_forecast(law, problem, model, iterations: int, noise_std: float, *, sequences: int = 3, seed: int = 0,
                   safeguards=None, model_error=None, gain_factors=None, plant=None,
                   stop_above=None, input_map=None, secant=None, secant_scales=None) -> NoisyForecast:
    """Run ``law`` on the identified model with simulated measurement noise (see the module doc).

    Parameters
    ----------
    law : Law
    problem : ILCProblem
    model : IdentificationResult
        Needs ``lifted`` ``(M, N, N)`` and a base output.
    iterations : int
        K.
    noise_std : float
        χ̂ >= 0.
    sequences : int
        S >= 1 noise sequences.
    seed : int
        Seed of the numpy Generator that draws them (the same seed, the same sequences).
    safeguards : Safeguards, optional
        Handed to ``law.init``.
    model_error : array_like, shape (M, N) or (M, N, N), optional
        σ_G of the entries of column s of Ĝ_j (:func:`model_standard_error`),
        or of each entry; None: the plant is the model itself.
    gain_factors : array_like, shape (S, M), optional
        f_{i,j} > 0: sequence i runs on the plant f_{i,j}·Ĝ_j (+ the drawn
        E_j); None: factor 1.
    plant : array_like, shape (M, N, N), optional
        The lifted matrices the plants are drawn around (Ĝ by default); the
        law still uses the model's Ĝ.
    secant : CausalSecant, optional
        A measured causal perturbation E of the plant's lifted matrices
        (:mod:`masilc.identification.secant`); sequence i's plant adds
        ``secant_scales[i]`` · E (after its gain factor, before the drawn entries).
    secant_scales : array_like, shape (S,), optional
        c_i >= 0 with ``secant`` (0: the sequence runs without it).
    stop_above : (float, float), optional
        ``(a, b)``: stop as soon as a true max|e| of any sequence is above
        a × the initial one + b, or not finite (``stopped``), for a caller
        that only needs to know whether it ever is.  What was run equals
        the full forecast's entries.
    input_map : callable, optional
        ψ, a static map of the inputs ``(M, N) -> (M, N)`` sample by sample
        (:class:`~masilc.analysis.input_map.InputMap`): the plants run on are
        Hammerstein, ŷ(u) = ŷ_0 + G (ψ(u) − ψ(u_0)), an actuator's gain that
        varies with the amplitude (saturation) as a validation trial measured it;
        None: ψ is the identity.

    Returns
    -------
    NoisyForecast
    """
    K = positive_int(iterations, "iterations K", minimum=0)
    S = positive_int(sequences, "sequences", minimum=1)
    chi = finite_real(noise_std, "noise_std", nonnegative=True)
    G, y0, u0, ref = model_operands(problem, model, "noisy forecast")
    if plant is not None:
        plant = np.asarray(plant, dtype=float)
        if plant.shape != G.shape or not np.all(np.isfinite(plant)):
            raise MasilcError(f"noisy forecast: plant of shape {plant.shape} (finite values needed), "
                              f"the model's lifted matrices have {G.shape}")
        G = plant
    P = RowProduct(problem.topology.P_sparse)   # scipy's numbers without its per-product overhead
    rng = np.random.default_rng(seed)
    emax, umax = np.full((S, K + 1), np.inf), np.full((S, K + 1), np.inf)
    first = law.init(problem, model, safeguards=safeguards)
    causal = (np.tril(np.ones(G.shape[1:], dtype=bool))[None] & (G != 0)) if model_error is not None else None
    if gain_factors is not None:
        gain_factors = np.asarray(gain_factors, dtype=float)
        if gain_factors.shape != (S, G.shape[0]) or not np.all(np.isfinite(gain_factors)):
            raise MasilcError(f"gain_factors: expected finite values of shape ({S}, {G.shape[0]}), "
                              f"got {gain_factors.shape}")
    scales, secant_lifted = secant_operands(secant, secant_scales, S)
    stopped = False
    psi0 = None if input_map is None else input_map(u0)
    with np.errstate(over="ignore", invalid="ignore"):
        for i in range(S):
            if stopped:
                break
            state, u = first, u0.copy()
            plant = drawn_plant(G, None if gain_factors is None else gain_factors[i], scales[i], secant_lifted,
                                causal, model_error, None if causal is None else rng.standard_normal(G.shape))
            for k in range(K + 1):
                y = y0 + matvec(plant, u - u0 if input_map is None else input_map(u) - psi0)
                e = ref - y
                emax[i, k], umax[i, k] = np.abs(e).max(), np.abs(u).max()
                if stop_above is not None and not emax[i, k] <= stop_above[0] * emax[0, 0] + stop_above[1]:
                    stopped = True
                    break
                if k == K or not np.isfinite(emax[i, k]) or emax[i, k] > BLOW_UP * max(emax[i, 0], 1e-300):
                    break
                y_meas = y + chi * rng.standard_normal(y.shape)
                u, state = law.step(state, k, u, y_meas, P @ (ref - y_meas))
    return NoisyForecast(law=law.to_dict(), noise_std=chi, error_max=emax, input_max=umax, stopped=stopped)
