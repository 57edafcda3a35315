"""How far the plant may be from the identified model: noise, the estimate's standard error, a validation trial.

The identified model of eq. 3.1 predicts a trial's output
ŷ(u) = ŷ_0 + Ĝ_j (u − u_0).  Three things make the plant differ from it,
and each is measured here from trials, never from A, b, c:

* **measurement noise** χ̂ (Assumption 4): from the repeated experiments
  (Theorem 3), a design's residual, or the pre-perturbation samples of the
  N-step trials (:func:`~masilc.identification.diagnostics.estimated_noise`);
* **the estimate's standard error**: entry (t, s) of Ĝ_j has standard
  error σ_id = √(2/Q)·χ̂/δ_{j,s} (Theorem 3 and Remark 4; one experiment,
  Q = 1, leaves √2·χ̂/δ);
* **a validation trial**: a trial at an input u that the identification did
  not use, measured against the prediction from a reference trial
  (u_r, y_r).  The residual r_j = (y_j − y_{r,j}) − Ĝ_j (u_j − u_{r,j})
  holds the noise of both trials (variance 2χ̂²), the model's error along
  the step Δu_j = u_j − u_{r,j} and, for a nonlinear plant, the part of its
  response that is not linear in Δu_j at that amplitude.  Beyond what the
  noise and the identification's standard error explain, v_j = 2χ̂² +
  mean_t Σ_{s<=t} σ_id(j, s)² Δu_j(s)², times the factor
  χ²_{N, 1−α}/N (:func:`chi_square_factor`: the mean of N squared normal
  samples passes it with probability α = :data:`FALSE_ALARM`), with x_j
  that excess,

      ε_j = sqrt(x_j) / rms_t (Ĝ_j Δu_j)(t)

  is the relative prediction error of agent j, and
  σ_val,j² = x_j / mean_t Σ_{s<=t} Δu_j(s)² is the
  standard deviation of independent entries E_j(t, s), s <= t, that would
  explain it (E‖E_j Δu_j‖² = σ² Σ_t Σ_{s<=t} Δu_j(s)²).

:class:`ModelError` carries them.  The Monte Carlo forecasts
(:func:`masilc.analysis.noise_forecast.noisy_forecast`) draw plants within
it as G_j = f_j·Ĝ_j + E_j: independent entries E_j of the identification's
standard error (:attr:`ModelError.sigma`) and a gain factor f_j around 1
of the validated relative error ε_j (the structure of a gain the model has
wrong); σ_val is reported, not drawn.  Where the residual is more model
error than noise, its shape is kept as well (:attr:`ModelError.secant`,
:mod:`masilc.identification.secant`): the causal perturbation E_j of Ĝ_j
that reproduces the measured change, which a robust scoring can draw its
plants from (:func:`masilc.tuning.robust.robust_choice`'s ``secant``).  The validation also fits that gain,
f̂_j = ⟨Δy_j, Ĝ_jΔu_j⟩/‖Ĝ_jΔu_j‖² (:attr:`ModelError.gain`), and what is
left beyond it (:attr:`ModelError.gain_spread`): the forecast band of
``check --predict`` is centred there.  A validation trial can be a learning
trial (the law ``auto`` uses its first one): it then costs no extra trial.

**The plant the forecasts run on.**  Under noise Ĝ_j = G_j + η_j, with η_j
of the standard error σ_id on every causal entry: where the plant's Markov
parameters have died out, Ĝ_j holds only noise, and with a long horizon
that noise dominates the product Ĝ_jK_j a law is scored on (the error of a
lower-triangular N x N matrix of independent entries grows as √N·σ_id).  A
law that suits the plant (e.g. the paper's diagonal K_j = 1/ĝ_j) then looks
unsafe on Ĝ_j itself.  :func:`plausible_plant` gives the empirical-Bayes
estimate of G_j given Ĝ_j: per agent and lag l = t − s, the entries
ĝ_l(t) = Ĝ_j(t, t−l) over t share a prior of mean m_l and variance τ_l²,
both estimated from them (m_l their mean, itself shrunk towards 0 where it
is within the noise of a mean of n_l = N − l entries; τ_l² = their
variance beyond the noise, at least 0), and each entry is replaced by its
posterior mean m̃_l + w_l (ĝ_l(t) − m̃_l), w_l = τ_l² / (τ_l² + σ²), with
posterior standard deviation σ·√(w_l + (1 − w_l)/n_l).  A lag of pure
noise (τ_l = 0, m_l within the noise) is so set to nearly 0 with a small
spread; a lag the trials measured well (τ_l or m_l far above the noise) is
kept as identified.  The long lags hold few entries each, too few for a
lag alone to tell; they are judged together: from the first lag L_j from
which every tail of lags (all entries of lag >= l, for each l >= L_j) has
Σ ĝ² within :data:`Z_TAIL` standard deviations √(2 Σ σ⁴) of its noise
Σ σ², the entries are set to 0, with the spread per entry that such a tail
can still hide (at most σ).  The law still uses Ĝ_j: only the plant its forecast
runs on is the plausible one.  Without noise, or when Ĝ is not a dense
array of every lag (a banded design), the plant is Ĝ itself.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from masilc.errors import MasilcError
from masilc.identification.diagnostics import estimated_noise
from masilc.identification.secant import CausalSecant

__all__ = ["ModelError", "PlausiblePlant", "identification_error", "validation_error", "plausible_plant",
           "chi_square_factor", "LARGE", "FALSE_ALARM", "Z_TAIL", "STRUCTURE"]

#: Probability that a validation of a model without error (pure noise) counts as an error, per agent and trial.
FALSE_ALARM = 1e-4
#: The share of a validation residual's energy beyond the noise from which its shape is taken as the error's
#: structure (:attr:`ModelError.secant`): below it the residual is mostly noise, and its shape would be the noise's.
STRUCTURE = 0.5
#: A relative prediction error beyond the noise above this is large: the choice is then made on plants
#: drawn within it rather than on the model alone.
LARGE = 0.05


@dataclass(frozen=True)
class ModelError:
    """What is known of the plant's distance from the identified model (see the module doc).

    Attributes
    ----------
    noise_std : float or None
        χ̂.
    standard_error : ndarray, shape (M, N)
        σ_id of the entries of column s of Ĝ_j (0 when the noise is unknown).
    validation : ndarray, shape (M,), or None
        ε_j, the relative prediction error beyond the noise at the validation trial.
    validation_sigma : ndarray, shape (M,), or None
        σ_val,j.
    validated_at : int or None
        The trial (learning iteration) that served as validation.
    gain : ndarray, shape (M,), or None
        f̂_j = ⟨Δy_j, Ĝ_jΔu_j⟩ / ‖Ĝ_jΔu_j‖²: the factor by which the measured change
        followed the predicted one (1 for an agent not judged); the systematic
        part of the error, e.g. a saturating actuator's lower gain.
    gain_spread : ndarray, shape (M,), or None
        The relative prediction error beyond the noise that remains once the
        prediction is scaled by f̂_j (as ε_j, of the predicted change).
    input_map : object, or None
        ψ, a static map of the inputs (:class:`~masilc.analysis.input_map.InputMap`)
        that explains the validation trials: the plant as Ĝ behind ψ (a gain that
        depends on the input's amplitude, e.g. a saturating actuator).
    map_misfit : ndarray, shape (M,), or None
        The relative error of the prediction through ψ on those trials (of the change).
    secant : CausalSecant or None
        The validation's residual beyond the noise as a causal perturbation
        E_j of Ĝ_j along the validated step (:mod:`masilc.identification.secant`):
        the structure of the error, where :attr:`validation` is its size.  The
        residual r_j is scaled to the part beyond the noise, sqrt(x_j / mean_t r_j²),
        and kept only where that part holds at least :data:`STRUCTURE` of its
        energy (0 elsewhere: a residual that is mostly noise has the noise's shape).
    """

    noise_std: float | None
    standard_error: np.ndarray
    validation: np.ndarray | None = None
    validation_sigma: np.ndarray | None = None
    validated_at: int | None = None
    gain: np.ndarray | None = None
    gain_spread: np.ndarray | None = None
    input_map: object = None
    map_misfit: np.ndarray | None = None
    secant: CausalSecant | None = None

    @property
    def sigma(self) -> np.ndarray:
        """``(M, N)``: σ_id, the spread of the independent entries of the plants drawn within the error.

        The validated error enters those plants as a gain factor per agent
        (ε_j, :attr:`validation`), the structure a gain the model has wrong
        (or an actuator's saturation) has; spreading it over independent
        entries as well (σ_val) would count it twice and, across the many
        entries of a long horizon, overstate it.
        """
        return self.standard_error

    @property
    def relative(self) -> float:
        """max_j ε_j (0 without a validation trial)."""
        return 0.0 if self.validation is None else float(np.max(self.validation))

    @property
    def large(self) -> bool:
        """A validated relative error above :data:`LARGE`."""
        return self.relative > LARGE

    def expected_relative(self, model, step) -> np.ndarray:
        """``(M,)``: the relative prediction error the identification's standard error alone implies along ``step``.

        sqrt(Σ_t Σ_{s<=t} σ_id(j, s)² Δu_j(s)²) / ‖Ĝ_j Δu_j‖₂ for the input change Δu = ``step`` ``(M, N)``
        (e.g. a law's first step): large when the noise in Ĝ_j is large against what the step is predicted to do.
        """
        G = _lifted(model)
        du = np.asarray(step, dtype=float)
        spread = np.sqrt(np.sum(np.cumsum((self.standard_error * du) ** 2, axis=1), axis=1))
        size = np.linalg.norm(np.einsum("jts,js->jt", G, du), axis=1)
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(size > 0, spread / size, 0.0)

    def describe(self) -> str:
        """One line with the numbers."""
        parts = ["noise std " + ("unknown" if self.noise_std is None else f"{self.noise_std:.3g}"),
                 f"identification standard error of G up to {float(np.max(self.standard_error)):.3g}"]
        if self.validation is not None:
            j = int(np.argmax(self.validation))
            gain = "" if self.gain is None else f", its measured change {float(self.gain[j]):.3g} x the predicted one"
            parts.append(f"validation at trial {self.validated_at}: prediction error {self.relative:.3g} of the "
                         f"predicted change beyond the noise (agent {j + 1}{gain})")
        if self.input_map is not None:
            parts.append(self.describe_map())
        return "; ".join(parts)

    def _mapped(self) -> np.ndarray:
        """The agents whose input map is not the identity."""
        return np.flatnonzero(np.any(self.input_map.values != self.input_map.grids, axis=1))

    def describe_map(self) -> str:
        """What the static input map explains (empty without one)."""
        if self.input_map is None:
            return ""
        used = self._mapped()
        misfit = np.asarray(self.map_misfit, dtype=float)[used]
        return (f"a static input map (Hammerstein: the model behind psi(u)) explains the trials of agent(s) "
                f"{', '.join(str(j + 1) for j in used[:8])}{' ...' if used.size > 8 else ''} to within "
                f"{float(np.max(misfit, initial=0.0)):.3g} of the change; the choice's plants take their inputs "
                f"through it")

    def to_dict(self) -> dict:
        return {"noise_std": self.noise_std, "standard_error_max": float(np.max(self.standard_error)),
                "validation": None if self.validation is None else [float(v) for v in self.validation],
                "validation_sigma": None if self.validation_sigma is None else [float(v) for v in self.validation_sigma],
                "validated_at": self.validated_at, "relative": self.relative, "large": self.large,
                "gain": None if self.gain is None else [float(v) for v in self.gain],
                "gain_spread": None if self.gain_spread is None else [float(v) for v in self.gain_spread],
                "input_map": None if self.input_map is None else {
                    "agents": [int(j) + 1 for j in self._mapped()], "misfit": [float(v) for v in self.map_misfit]}}


def chi_square_factor(samples: int, false_alarm: float = FALSE_ALARM) -> float:
    """χ²_{N, 1−α} / N: the mean of N squared standard normal samples exceeds it with probability α."""
    # start-up: scipy.special costs ~0.05 s to import
    from scipy.special import chdtri   # the inverse survival function of chi-square; here: ~0.05 s to import

    return float(chdtri(samples, false_alarm)) / samples


def _lifted(model) -> np.ndarray:
    G = None if model is None else model.lifted
    if G is None:
        raise MasilcError("model error: needs the identified lifted matrices G_j")
    return np.asarray(G, dtype=float)


def identification_error(model, noise_std: float | None = None) -> ModelError:
    """The model error the identification trials alone reveal: χ̂ and σ_id = √(2/Q)·χ̂/δ (Theorem 3).

    Parameters
    ----------
    model : IdentificationResult or DesignResult
        Needs ``lifted``; ``delta`` and ``repeats`` where the design has them.
    noise_std : float, optional
        χ̂; by default :func:`~masilc.identification.diagnostics.estimated_noise`.

    Returns
    -------
    ModelError
    """
    G = _lifted(model)
    chi = estimated_noise(model) if noise_std is None else float(noise_std)
    if chi is None or not chi > 0:
        return ModelError(noise_std=chi, standard_error=np.zeros(G.shape[:2]))
    delta = np.asarray(model.delta, dtype=float)
    repeats = int(model.repeats or 1)
    se = np.broadcast_to(np.sqrt(2.0 / repeats) * chi / delta, G.shape[:2]).copy()
    return ModelError(noise_std=chi, standard_error=se)


def validation_error(model, reference_input, reference_output, inputs, outputs, *, base: ModelError | None = None,
                     trial: int | None = None) -> ModelError:
    """The model error with a validation trial: measured against predicted from a reference trial.

    Parameters
    ----------
    model : IdentificationResult or DesignResult
        Needs ``lifted`` ``(M, N, N)``.
    reference_input, reference_output : array_like, shape (M, N)
        u_r, y_r: a measured trial (e.g. learning iteration 0, at u_0).
    inputs, outputs : array_like, shape (M, N)
        u, y: the validation trial.
    base : ModelError, optional
        The identification's error (:func:`identification_error` by default).
    trial : int, optional
        Which trial served as validation (for the record).

    Returns
    -------
    ModelError
        ``base`` with ``validation`` (ε_j) and ``validation_sigma`` (σ_val,j).
    """
    G = _lifted(model)
    base = identification_error(model) if base is None else base
    excess, predicted, du = _excess(G, base, reference_input, reference_output, inputs, outputs)
    scale = np.sqrt(np.mean(predicted * predicted, axis=1))
    dy = np.asarray(outputs, dtype=float) - np.asarray(reference_output, dtype=float)
    r = dy - predicted
    with np.errstate(divide="ignore", invalid="ignore"):   # the share of r beyond the noise: sqrt(x_j / mean_t r²)
        beyond = np.where(excess > 0, np.sqrt(excess / np.mean(r * r, axis=1)), 0.0)
    beyond = np.where(beyond * beyond >= STRUCTURE, beyond, 0.0)   # a residual mostly noise has no shape to take
    power = np.sum(predicted * predicted, axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        eps = np.where(scale > 0, np.sqrt(excess) / scale, 0.0)
        reach = np.mean(np.cumsum(du * du, axis=1), axis=1)   # mean_t Σ_{s<=t} Δu(s)²
        sigma = np.where(reach > 0, np.sqrt(excess / reach), 0.0)
        gain = np.where(power > 0, np.sum(dy * predicted, axis=1) / power, 1.0)
    # what is left once the prediction is scaled by the fitted gain, beyond the noise (as for eps)
    scaled = predicted * gain[:, None]
    rest, _, _ = _excess(G, base, reference_input, reference_output, inputs,
                         np.asarray(outputs, dtype=float) - (scaled - predicted))
    with np.errstate(divide="ignore", invalid="ignore"):
        spread = np.where(scale > 0, np.sqrt(rest) / scale, 0.0)
    return ModelError(noise_std=base.noise_std, standard_error=base.standard_error, validation=eps,
                      validation_sigma=sigma, validated_at=trial, gain=gain, gain_spread=spread,
                      secant=CausalSecant(residual=r * beyond[:, None], step=du))


def _excess(G, base, reference_input, reference_output, inputs, outputs):
    """mean_t r_j² beyond the noise's χ² quantile ``(M,)``, the predicted change Ĝ_j Δu_j and Δu ``(M, N)``."""
    du = np.asarray(inputs, dtype=float) - np.asarray(reference_input, dtype=float)
    dy = np.asarray(outputs, dtype=float) - np.asarray(reference_output, dtype=float)
    if du.shape != G.shape[:2] or dy.shape != G.shape[:2]:
        raise MasilcError(f"validation trial: expected inputs and outputs of shape {G.shape[:2]}, "
                          f"got {du.shape} and {dy.shape}")
    predicted = np.einsum("jts,js->jt", G, du)
    r = dy - predicted
    chi = base.noise_std or 0.0
    N = r.shape[1]
    # beyond the noise and the identification's own standard error along Δu (mean_t Σ_{s<=t} σ_id(s)² Δu(s)²),
    # by more than a χ²_N quantile allows (false alarm FALSE_ALARM per agent and trial)
    expected = 2.0 * chi * chi + np.mean(np.cumsum((base.standard_error * du) ** 2, axis=1), axis=1)
    excess = np.maximum(np.mean(r * r, axis=1) - expected * chi_square_factor(N), 0.0)
    return excess, predicted, du


@dataclass(frozen=True)
class PlausiblePlant:
    """The empirical-Bayes estimate of the plant's lifted matrices given Ĝ (see the module doc).

    Attributes
    ----------
    lifted : ndarray, shape (M, N, N)
        G̃_j, the posterior mean (lower triangular, as Ĝ_j).
    spread : ndarray, shape (M, N, N)
        The posterior standard deviation of each entry (0 above the diagonal and without noise).
    kept : ndarray, shape (M, N)
        w_l per agent and lag: the share of Ĝ_j's deviation from the lag's mean kept (1: as identified).
    """

    lifted: np.ndarray
    spread: np.ndarray
    kept: np.ndarray

    def distance(self, model) -> float:
        """max_j ‖Ĝ_j − G̃_j‖₂ / ‖Ĝ_j‖₂: how much of the identified model was taken for noise."""
        G = _lifted(model)
        num = np.linalg.norm(G - self.lifted, 2, axis=(1, 2))
        den = np.linalg.norm(G, 2, axis=(1, 2))
        with np.errstate(divide="ignore", invalid="ignore"):
            return float(np.max(np.where(den > 0, num / den, 0.0)))


def plausible_plant(model, error: ModelError) -> PlausiblePlant:
    """The plant the forecasts run on: Ĝ shrunk towards what its standard error cannot explain (module doc).

    Parameters
    ----------
    model : IdentificationResult or DesignResult
        Needs a dense ``lifted`` ``(M, N, N)``.
    error : ModelError
        Its ``standard_error`` σ_id ``(M, N)`` (per column s) is the noise of the entries.

    Returns
    -------
    PlausiblePlant or None
        None when the plant is Ĝ itself: σ_id is 0 everywhere (no noise measured), or ``model.lifted`` is
        not a dense array or the design estimated fewer lags than N (``model.bandwidth``): a banded
        estimate, whose lags beyond its band are 0 already, and whose entries' standard error is its least
        squares', not Theorem 3's.

    Examples
    --------
    A lag of pure noise is set to nearly 0, a well-measured one is kept:

    >>> import numpy as np
    >>> from types import SimpleNamespace
    >>> rng = np.random.default_rng(0)
    >>> N = 50
    >>> G = np.eye(N)[None] + np.tril(0.01 * rng.standard_normal((1, N, N)), -1)
    >>> p = plausible_plant(SimpleNamespace(lifted=G, bandwidth=None), ModelError(noise_std=0.01, standard_error=np.full((1, N), 0.01)))
    >>> bool(np.allclose(np.diagonal(p.lifted[0]), 1.0, atol=0.01)), bool(np.abs(np.tril(p.lifted[0], -1)).max() < 0.01)
    (True, True)
    """
    raw = None if model is None else model.lifted
    if raw is None:
        raise MasilcError("model error: needs the identified lifted matrices G_j")
    se = np.asarray(error.standard_error, dtype=float)
    band = model.bandwidth
    if not isinstance(raw, np.ndarray) or not np.any(se > 0) or (band is not None and band < raw.shape[1]):
        return None
    G = np.asarray(raw, dtype=float)
    M, N, _ = G.shape
    if se.shape != (M, N):
        raise MasilcError(f"model error: standard error of shape {se.shape}, the model needs {(M, N)}")
    post, spread, kept = np.zeros_like(G), np.zeros_like(G), np.ones((M, N))
    dead = _dead_tail(G, se)
    for lag in range(N):
        n = N - lag
        t = np.arange(lag, N)
        g = G[:, t, t - lag]                   # (M, n): ĝ_l(t)
        s2 = se[:, t - lag] ** 2               # their noise variance (column s = t − l)
        noise = np.mean(s2, axis=1)            # (M,)
        m = np.mean(g, axis=1)
        # the lag's mean: kept where far above the noise of a mean of n entries, shrunk towards 0 within it
        with np.errstate(divide="ignore", invalid="ignore"):
            keep_mean = np.where(m * m > 0, np.maximum(0.0, 1.0 - noise / (n * m * m)), 0.0)
        m = m * keep_mean
        tau2 = np.maximum(np.mean((g - np.mean(g, axis=1, keepdims=True)) ** 2, axis=1) * n / max(n - 1, 1)
                          - noise, 0.0) if n > 1 else np.zeros(M)
        with np.errstate(divide="ignore", invalid="ignore"):
            w = np.where(tau2[:, None] + s2 > 0, tau2[:, None] / (tau2[:, None] + s2), 1.0)   # (M, n)
        value = m[:, None] + w * (g - m[:, None])
        sd = np.sqrt(s2 * (w + (1.0 - w) / n))
        off = lag >= dead[0]                   # agents whose lags from here on hold noise alone
        post[:, t, t - lag] = np.where(off[:, None], 0.0, value)
        spread[:, t, t - lag] = np.where(off[:, None], dead[1][:, None], sd)
        kept[:, lag] = np.where(off, 0.0, np.mean(w, axis=1))
    return PlausiblePlant(lifted=post, spread=spread, kept=kept)


#: A tail of lags whose summed squares exceed their noise by less than Z_TAIL of its standard deviations is noise.
Z_TAIL = 3.0


def _dead_tail(G, se):
    """Per agent, the first lag L from which every entry of Ĝ_j is indistinguishable from its noise, and the spread
    per entry of what such a tail can still hide: ``((M,) int, (M,) float)``.

    The tail of lags >= l holds n_l entries with Σ ĝ² against Σ σ² and, for noise alone, a standard deviation
    √(2 Σ σ⁴) of that sum; it is noise when Σ ĝ² <= Σ σ² + Z_TAIL √(2 Σ σ⁴), and L is the first l from which every
    tail is.  What it can hide: sqrt((max(Σ ĝ² − Σ σ², 0) + Z_TAIL √(2 Σ σ⁴)) / n_L) per entry.
    """
    M, N, _ = G.shape
    sq = np.zeros((M, N))
    var = np.zeros((M, N))
    var2 = np.zeros((M, N))
    count = np.zeros(N)
    s2 = np.broadcast_to((se ** 2)[:, None, :], G.shape)
    for lag in range(N):   # per-lag sums of ĝ², σ², σ⁴
        t = np.arange(lag, N)
        sq[:, lag] = np.sum(G[:, t, t - lag] ** 2, axis=1)
        v = s2[:, t, t - lag]
        var[:, lag], var2[:, lag] = np.sum(v, axis=1), np.sum(v * v, axis=1)
        count[lag] = N - lag
    tail = lambda a: np.cumsum(a[..., ::-1], axis=-1)[..., ::-1]   # noqa: E731  sums over lags >= l
    S, V, V2, n = tail(sq), tail(var), tail(var2), tail(count)
    allowed = Z_TAIL * np.sqrt(2.0 * V2)
    noise = S <= V + allowed                                          # (M, N)
    # the first l with every tail from l on noise (N where the last lag alone is not)
    ok_from = np.cumprod(noise[:, ::-1], axis=1)[:, ::-1].astype(bool)
    first = np.where(ok_from.any(axis=1), np.argmax(ok_from, axis=1), N)
    idx = np.minimum(first, N - 1)
    rows = np.arange(M)
    hide = np.sqrt((np.maximum(S[rows, idx] - V[rows, idx], 0.0) + allowed[rows, idx]) / n[idx])
    hide = np.minimum(hide, np.sqrt(V[rows, idx] / n[idx]))   # never wider than the noise of Ĝ itself
    return first, np.where(first < N, hide, 0.0)
