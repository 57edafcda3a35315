"""Monte Carlo forecast on the identified model when the plant drifts from trial to trial.

:func:`~masilc.analysis.noise_forecast.noisy_forecast` runs a law on the
identified model ŷ(u) = ŷ_0 + Ĝ(u − u_0) (eq. 3.1) under simulated
measurement noise, a plant that stays.  A plant whose parameters drift
makes every trial's plant a little different; the drift the N-step
identification measures (:meth:`~masilc.identification.diagnostics.NoiseProbe.drift_rate`)
is that of a common gain on each agent's output, r_j per trial, so here
trial k of learning runs on

    y_{j,k} = f_{j,k} (ŷ_{j,0} + Ĝ_j (u_{j,k} − u_{j,0})) + v_{j,k},   f_{j,k} = 1 + r_j (k_0 + k)  (k >= 1),

with v white of std χ̂ (Assumption 4) and k_0 the trials the
identification spent (iteration 0 reuses its base trial: f = 1 there);
Ĝ_j may be replaced by another plant's lifted matrix (the plausible plant
of a noisy identification) while the law keeps Ĝ_j.
What a law leaves on such a plant is its *tracking floor*: the noise it
lets through at its gain plus the error the drift adds between trials and
the law has not yet learnt away.  Averaging and decreasing gains lower
the first and raise the second (they learn slowly once the plant has
moved), which is why they are scored here and not assumed.  No plant
trial is spent.
"""

from __future__ import annotations

import numpy as np

from masilc._batched import matvec
from masilc._threads import blas_threads
from masilc._validation import as_float_array, check_shape, finite_real, positive_int
from masilc.analysis.forecast import BLOW_UP, model_operands
from masilc.analysis.noise_forecast import NoisyForecast
from masilc.errors import MasilcError

__all__ = ["drifting_forecast", "tracking_floor"]


def tracking_floor(forecast: NoisyForecast, window: int) -> float:
    """Mean true max|e| over the last ``window`` iterations and every sequence (inf after a blow-up).

    Parameters
    ----------
    forecast : NoisyForecast
    window : int
        W >= 1 iterations (at most K + 1).
    """
    W = positive_int(window, "window", minimum=1)
    tail = forecast.error_max[:, -min(W, forecast.error_max.shape[1]):]
    return float(np.mean(tail)) if np.all(np.isfinite(tail)) else float("inf")


@blas_threads()
def drifting_forecast(law, problem, model, iterations: int, noise_std: float, rate, *, offset: int = 0,
                      sequences: int = 3, seed: int = 0, safeguards=None, plant=None) -> NoisyForecast:
    """Run ``law`` on the identified model whose output gain drifts by ``rate`` per trial (see the module doc).

    Parameters
    ----------
    law : Law
    problem : ILCProblem
    model : IdentificationResult
        Needs ``lifted`` ``(M, N, N)`` and a base output.
    iterations : int
        K >= 0 learning iterations.
    noise_std : float
        χ̂ >= 0 of the simulated measurement noise.
    rate : float or array_like, shape (M,)
        r_j, the relative change of agent j's output gain per trial (finite).
    offset : int
        k_0 >= 0, the trials between the model's base trial and the first learning trial.
    sequences : int
        S >= 1 noise sequences.
    seed : int
        Seed of the numpy Generator that draws them.
    safeguards : Safeguards, optional
        Handed to ``law.init``.
    plant : ndarray, shape (M, N, N), optional
        The lifted matrices the simulated plant has in place of Ĝ (e.g. the plausible plant,
        :func:`~masilc.identification.model_error.plausible_plant`); the law is initialised on ``model``.

    Returns
    -------
    NoisyForecast
        ``error_max`` ``(S, K+1)``: max_{j,t} of the drifting plant's noise-free error at every iteration.
    """
    K = positive_int(iterations, "iterations K", minimum=0)
    S = positive_int(sequences, "sequences", minimum=1)
    k0 = positive_int(offset, "offset", minimum=0)
    chi = finite_real(noise_std, "noise_std", nonnegative=True)
    G, y0, u0, ref = model_operands(problem, model, "drifting forecast")
    if plant is not None:
        G = check_shape(as_float_array(plant, "plant", ndim=3), G.shape, "plant")
    M = G.shape[0]
    r = as_float_array(np.broadcast_to(np.asarray(rate, dtype=float), (M,)), "rate", ndim=1)
    if not np.all(np.isfinite(r)):
        raise MasilcError(f"drifting forecast: rate must be finite, got {r.tolist()}")
    P = problem.topology.P_sparse
    rng = np.random.default_rng(seed)
    emax, umax = np.full((S, K + 1), np.inf), np.full((S, K + 1), np.inf)
    first = law.init(problem, model, safeguards=safeguards)
    with np.errstate(over="ignore", invalid="ignore"):
        for i in range(S):
            state, u = first, u0.copy()
            for k in range(K + 1):
                gain = 1.0 if k == 0 else 1.0 + r * (k0 + k)
                y = np.asarray(gain, dtype=float).reshape(-1, 1) * (y0 + matvec(G, u - u0))
                e = ref - y
                emax[i, k], umax[i, k] = np.abs(e).max(), np.abs(u).max()
                if k == K or not np.isfinite(emax[i, k]) or emax[i, k] > BLOW_UP * max(emax[i, 0], 1e-300):
                    break
                y_meas = y + chi * rng.standard_normal(y.shape)
                u, state = law.step(state, k, u, y_meas, P @ (ref - y_meas))
    return NoisyForecast(law=law.to_dict(), noise_std=chi, error_max=emax, input_max=umax)
