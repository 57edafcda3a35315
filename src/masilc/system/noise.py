"""Measurement noise models ω_{j,k}(t) of eq. 4.1 under Assumption 4.

Each model is i.i.d. with zero mean; ``variance`` is the χ² of Assumption 4
and ``bound`` its ϖ (``inf`` where the model is unbounded, as the paper's
own Gaussian example is).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from masilc._validation import finite_real
from masilc.errors import MasilcError

__all__ = ["NoiseModel", "NoNoise", "GaussianNoise", "UniformNoise", "TruncatedGaussianNoise", "make_noise"]


class NoiseModel:
    """Base class: zero-mean i.i.d. measurement noise."""

    kind: str = ""

    # Every model provides ``variance`` (χ² = E{ω²}) and ``bound``
    # (ϖ with |ω| <= ϖ, ``inf`` if unbounded).

    def sample(self, rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
        """Draw noise of ``shape`` from ``rng``."""
        raise NotImplementedError

    def params(self) -> dict:
        """The model as plain data, for metadata and scenario files."""
        return {"kind": self.kind}


@dataclass(frozen=True)
class NoNoise(NoiseModel):
    """Noise-free measurement (Section 3)."""

    kind = "none"

    @property
    def variance(self) -> float:
        return 0.0

    @property
    def bound(self) -> float:
        return 0.0

    def sample(self, rng, shape):
        return np.zeros(shape)


@dataclass(frozen=True)
class GaussianNoise(NoiseModel):
    """ω ~ N(0, std²), the model of Examples 2 and 3."""

    std: float
    kind = "gaussian"

    def __post_init__(self):
        finite_real(self.std, "noise std", nonnegative=True)

    @property
    def variance(self) -> float:
        return float(self.std) ** 2

    @property
    def bound(self) -> float:
        return math.inf if self.std > 0 else 0.0

    def sample(self, rng, shape):
        return rng.normal(0.0, float(self.std), size=shape)

    def params(self):
        return {"kind": self.kind, "std": float(self.std)}


@dataclass(frozen=True)
class UniformNoise(NoiseModel):
    """ω ~ U(-bound, bound); χ² = bound² / 3."""

    bound: float
    kind = "uniform"

    def __post_init__(self):
        finite_real(self.bound, "noise bound", nonnegative=True)

    @property
    def variance(self) -> float:
        return float(self.bound) ** 2 / 3.0

    def sample(self, rng, shape):
        return rng.uniform(-float(self.bound), float(self.bound), size=shape)

    def params(self):
        return {"kind": self.kind, "bound": float(self.bound)}


@dataclass(frozen=True)
class TruncatedGaussianNoise(NoiseModel):
    """N(0, std²) truncated to [-bound, bound]: Gaussian-like and bounded (Assumption 4)."""

    std: float
    bound: float
    kind = "truncated-gaussian"

    def __post_init__(self):
        finite_real(self.std, "noise std", positive=True)
        finite_real(self.bound, "noise bound", positive=True)

    @property
    def _dist(self):
        z = float(self.bound) / float(self.std)
        from scipy.stats import truncnorm  # start-up: scipy.stats is slow to import

        return truncnorm(-z, z, loc=0.0, scale=float(self.std))

    @property
    def variance(self) -> float:
        return float(self._dist.var())

    def sample(self, rng, shape):
        std, bound = float(self.std), float(self.bound)
        accept = math.erf(bound / std / math.sqrt(2.0))   # P(|N(0, std²)| <= bound)
        if accept < 0.05:                                  # narrow window: inverse-CDF sampling
            return self._dist.rvs(size=shape, random_state=rng)
        out = np.empty(int(np.prod(shape)))
        filled = 0
        while filled < out.size:                           # rejection sampling from N(0, std²)
            need = out.size - filled
            draw = rng.normal(0.0, std, size=int(need / accept * 1.05) + 16)
            keep = draw[np.abs(draw) <= bound][:need]
            out[filled:filled + keep.size] = keep
            filled += keep.size
        return out.reshape(shape)

    def params(self):
        return {"kind": self.kind, "std": float(self.std), "bound": float(self.bound)}


def make_noise(kind: str = "none", *, std: float | None = None, bound: float | None = None) -> NoiseModel:
    """Build a noise model by name: "none", "gaussian", "uniform" or "truncated-gaussian"."""
    needs = {"none": (), "gaussian": ("std",), "uniform": ("bound",), "truncated-gaussian": ("std", "bound")}
    if not isinstance(kind, str) or kind not in needs:
        raise MasilcError(f"noise kind: expected one of {', '.join(needs)}, got {kind!r}")
    given = {"std": std, "bound": bound}
    for key in ("std", "bound"):
        if key in needs[kind] and given[key] is None:
            raise MasilcError(f"noise {key}: required for kind {kind!r}")
        if key not in needs[kind] and given[key] is not None:
            raise MasilcError(f"noise {key}: not used by kind {kind!r}")
    if kind == "none":
        return NoNoise()
    if kind == "gaussian":
        return GaussianNoise(std)
    if kind == "uniform":
        return UniformNoise(bound)
    return TruncatedGaussianNoise(std, bound)
