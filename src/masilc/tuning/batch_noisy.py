"""Noisy forecasts of many candidate laws in one loop: the numbers of :func:`~masilc.analysis.noise_forecast.noisy_forecast`, faster.

The robust scoring (:func:`~masilc.tuning.robust.robust_choice`) runs each
candidate law on S plants drawn within the model error, with simulated
measurement noise, for K iterations, and stops a candidate at the first
true max|e| above its bound.  On the shipped scenarios (M = 4, N <= 100)
an iteration is microseconds of arithmetic and a hundred of Python, so
the time goes into the loop.  :func:`noisy_forecast_many` runs every
(candidate, drawn plant) pair as one row of the signals ``(R, M, N)``:

* the drawn plants and the noise are the ones ``noisy_forecast`` draws:
  one seeded generator per candidate, sequence after sequence (the plant's
  E_j, then the noise of each of its K trials), so the same numbers drawn
  in one block per sequence;
* the plant's response ŷ_0 + G_i (u − u_0) (eq. 3.1) is one matrix-vector
  product per row and agent, ξ = P(y_d − ŷ − v) (eq. 3.18) scipy's CSR
  product made elementwise on every row (:class:`~masilc._csr.RowProduct`);
* the laws' updates are those of :func:`~masilc.tuning.batch_forecast.forecast_many`
  (a linear law, the polynomial law and heavy-ball momentum around one).

Every operation is the one ``noisy_forecast`` makes, on the same operands
in the same order, so each :class:`~masilc.analysis.noise_forecast.NoisyForecast`
equals ``noisy_forecast(law, ...)`` bit for bit.  The bound is applied as
the sequential forecast applies it: the first sequence of a candidate that
passes it ends the candidate there, and its later sequences are not run
(inf).  A candidate whose sequence stops below the bound at the blow-up
test (its later sequences would then draw other numbers) and the laws of
any other kind (projections, gates, averaging) run through
``noisy_forecast`` itself.  No plant trial is spent.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from masilc._csr import RowProduct
from masilc._threads import blas_threads
from masilc.analysis.forecast import BLOW_UP, model_operands
from masilc.analysis.noise_forecast import NoisyForecast, drawn_plant, noisy_forecast, secant_operands
from masilc.laws.base import Schedule
from masilc.laws.linear import LinearLaw
from masilc.tuning.batch_forecast import BATCH_BYTES, batchable, candidate_groups

__all__ = ["noisy_forecast_many"]


def _plants(G, S, rng_draws, model_error, gain_factors, scales, secant_lifted):
    """The S drawn plants ``(S, M, N, N)`` as ``noisy_forecast`` forms them, from each sequence's drawn E."""
    causal = (np.tril(np.ones(G.shape[1:], dtype=bool))[None] & (G != 0)) if model_error is not None else None
    return [drawn_plant(G, None if gain_factors is None else gain_factors[i], scales[i], secant_lifted, causal,
                        model_error, None if causal is None else rng_draws[i]) for i in range(S)]


def _draws(seed, S, K, shape, plant_draw: bool):
    """Each sequence's E (or None) and its K noise samples ``(K, M, N)``: one generator, in ``noisy_forecast``'s order."""
    rng = np.random.default_rng(seed)
    E, V = [], []
    for _ in range(S):
        E.append(rng.standard_normal(shape) if plant_draw else None)
        V.append(rng.standard_normal((K, *shape[:2])))
    return E, V


@blas_threads()
def noisy_forecast_many(laws, problem, model, iterations: int, noise_std: float, *, stop_above, sequences: int = 3,
                        seed: int = 0, safeguards=None, model_error=None, gain_factors=None, plant=None,
                        secant=None, secant_scales=None, max_bytes: int = BATCH_BYTES,
                        input_map=None) -> list[NoisyForecast]:
    """``noisy_forecast(law, ..., stop_above=stop_above)`` of every law in ``laws`` (see the module doc).

    The parameters are :func:`~masilc.analysis.noise_forecast.noisy_forecast`'s; ``stop_above`` is needed
    (it is what makes the sequences of a candidate independent of each other's length).  ``max_bytes``
    bounds the batch's signals, drawn numbers and plants; beyond it the laws run one at a time.  With an
    ``input_map`` (Hammerstein plants) every row's inputs go through it, in one call per iteration.
    """
    laws = list(laws)

    def alone(law):
        return noisy_forecast(law, problem, model, iterations, noise_std, sequences=sequences, seed=seed,
                              safeguards=safeguards, model_error=model_error, gain_factors=gain_factors,
                              plant=plant, stop_above=stop_above, input_map=input_map, secant=secant,
                              secant_scales=secant_scales)

    K, S = int(iterations), int(sequences)
    G, y0, u0, ref = model_operands(problem, model, "noisy forecast")
    M, N = G.shape[:2]
    fixed = S * (K + 1) * M * N * 8 + S * G.nbytes * (2 if model_error is not None else 1)
    if stop_above is None or K < 1 or S < 1 or fixed > max_bytes or (plant is not None and np.shape(plant) != G.shape):
        return [alone(law) for law in laws]
    entries, out, states = [], [None] * len(laws), {}
    for c, law in enumerate(laws):
        if isinstance(law, LinearLaw):    # K_j is built at γ = 1: the laws of one family and operator share it
            key = dataclasses.replace(law, gain=1.0, schedule=Schedule())
            state = states[key] = states.get(key) or law.init(problem, model, safeguards=safeguards)
        else:
            state = law.init(problem, model, safeguards=safeguards)
        if batchable(law, state):
            entries.append((c, law, state))
        else:
            out[c] = alone(law)
    if not entries:
        return out
    if plant is not None:
        G = np.asarray(plant, dtype=float)
        if not np.all(np.isfinite(G)):
            return [alone(law) for law in laws]
    factors = None if gain_factors is None else np.asarray(gain_factors, dtype=float)
    if factors is not None and (factors.shape != (S, M) or not np.all(np.isfinite(factors))):
        return [alone(law) for law in laws]
    E, V = _draws(seed, S, K, G.shape, model_error is not None)
    scales, secant_lifted = secant_operands(secant, secant_scales, S)
    plants = _plants(G, S, E, model_error, factors, scales, secant_lifted)
    per = S * M * N * 8 * 10                                    # a candidate's rows in one iteration
    size = max(1, int((max_bytes - fixed) // per))
    for start in range(0, len(entries), size):
        chunk = entries[start:start + size]
        for (c, law, _), f in zip(chunk, _run(chunk, problem, y0, u0, ref, plants, V, K, S, float(noise_std),
                                              stop_above, input_map)):
            out[c] = f if f is not None else alone(law)
    return out


def _run(chunk, problem, y0, u0, ref, plants, V, K, S, chi, stop_above, input_map=None):
    """One batch of batchable candidates: a NoisyForecast each, or None for one to run alone."""
    C = len(chunk)
    groups, index = candidate_groups([(law, state) for _, law, state in chunk], K, repeat=S)
    R = len(index)
    seq = np.array([i % S for i in index])                      # row -> its sequence
    cand = np.array([i // S for i in index])                    # row -> its candidate
    by_seq = [np.flatnonzero(seq == i) for i in range(S)]
    P = RowProduct(problem.topology.P_sparse)
    emax, umax = np.full((R, K + 1), np.inf), np.full((R, K + 1), np.inf)
    u = np.broadcast_to(u0, (R, *u0.shape)).copy()
    alive = np.ones(R, dtype=bool)
    stopped_at = np.full(C, S)                                   # the first sequence that passed the bound
    alone = np.zeros(C, dtype=bool)
    a, b = stop_above
    psi0 = None if input_map is None else input_map(u0)
    y = np.empty_like(u)
    with np.errstate(over="ignore", invalid="ignore"):
        for k in range(K + 1):
            psi = None if input_map is None else input_map(u)             # ψ sample by sample: row by row
            for i, rows in enumerate(by_seq):
                v = u[rows] - u0 if psi is None else psi[rows] - psi0
                y[rows] = y0 + np.matmul(plants[i], v[..., None])[..., 0]
            e = ref - y
            em = np.abs(e).max(axis=(1, 2))
            um = np.abs(u).max(axis=(1, 2))
            emax[alive, k], umax[alive, k] = em[alive], um[alive]
            if k == 0:
                initial = np.full(C, np.inf)
                first = seq == 0
                initial[cand[first]] = em[first]
                bound = a * initial + b
            over = alive & ~(em <= bound[cand])
            for r in np.flatnonzero(over):
                c = cand[r]
                if seq[r] < stopped_at[c]:
                    stopped_at[c] = seq[r]
            alive &= ~over
            alive &= seq < stopped_at[cand]                      # a later sequence than a stopped one: not run
            if k == K:
                break
            blown = alive & (~np.isfinite(em) | (em > BLOW_UP * np.maximum(initial[cand], 1e-300)))
            alone[cand[blown & (seq < S - 1)]] = True            # its next sequence would draw other numbers
            alive &= ~blown & ~alone[cand]
            if not alive.any():
                break
            noisy = y + chi * _noise_at(V, seq, k)
            xi = np.ascontiguousarray(np.moveaxis(P @ np.moveaxis(ref - noisy, 1, 0), 0, 1))
            nxt, start = [], 0
            for g in groups:
                nxt.append(g.step(k, u[start:start + g.size], xi[start:start + g.size]))
                start += g.size
            u = np.concatenate(nxt) if len(nxt) > 1 else nxt[0]
    out = []
    for c, (_, law, _) in enumerate(chunk):
        if alone[c]:
            out.append(None)
            continue
        rows = np.flatnonzero(cand == c)
        order = rows[np.argsort(seq[rows])]
        em, um = emax[order].copy(), umax[order].copy()
        stop = int(stopped_at[c])
        em[stop + 1:], um[stop + 1:] = np.inf, np.inf            # not run after the sequence that stopped
        out.append(NoisyForecast(law=law.to_dict(), noise_std=chi, error_max=em, input_max=um, stopped=stop < S))
    return out


def _noise_at(V, seq, k):
    """The noise samples of iteration k of every row ``(R, M, N)``."""
    return np.stack([V[i][k] for i in seq])
