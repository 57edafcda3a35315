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
wrong); σ_val is reported, not drawn.  The validation also fits that gain,
f̂_j = ⟨Δy_j, Ĝ_jΔu_j⟩/‖Ĝ_jΔu_j‖² (:attr:`ModelError.gain`), and what is
left beyond it (:attr:`ModelError.gain_spread`): the forecast band of
``check --predict`` is centred there.  A validation trial can be a learning
trial (the law ``auto`` uses its first one): it then costs no extra trial.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from masilc.errors import MasilcError
from masilc.identification.diagnostics import estimated_noise

__all__ = ["ModelError", "identification_error", "validation_error", "chi_square_factor", "LARGE", "FALSE_ALARM"]

#: Probability that a validation of a model without error (pure noise) counts as an error, per agent and trial.
FALSE_ALARM = 1e-4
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
    """

    noise_std: float | None
    standard_error: np.ndarray
    validation: np.ndarray | None = None
    validation_sigma: np.ndarray | None = None
    validated_at: int | None = None
    gain: np.ndarray | None = None
    gain_spread: np.ndarray | None = None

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
        return "; ".join(parts)

    def to_dict(self) -> dict:
        return {"noise_std": self.noise_std, "standard_error_max": float(np.max(self.standard_error)),
                "validation": None if self.validation is None else [float(v) for v in self.validation],
                "validation_sigma": None if self.validation_sigma is None else [float(v) for v in self.validation_sigma],
                "validated_at": self.validated_at, "relative": self.relative, "large": self.large,
                "gain": None if self.gain is None else [float(v) for v in self.gain],
                "gain_spread": None if self.gain_spread is None else [float(v) for v in self.gain_spread]}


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
                      validation_sigma=sigma, validated_at=trial, gain=gain, gain_spread=spread)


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
