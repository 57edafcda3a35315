"""A simulated stand-in for the plant, built from trials alone: the identified model corrected along a probed path.

The identified model of eq. 3.1, ŷ(u) = ŷ_0 + Ĝ (u − u_0), is the plant's
linearisation around the base input u_0.  A nonlinear plant (or one far
from its model) departs from it as the input moves away from u_0, and a
learning run moves it far: towards the input that tracks y_d.  Trials at
inputs along the way measure that departure.  Given trials at
u_0 + s_i D for knots 0 < s_1 < ... < s_m along a direction D (per agent,
``(M, N)``; e.g. from u_0 to the input a forecast of the run ends at), with
measured outputs Y_i, the stand-in answers a trial at u with
Δu_j = u_j − u_{0,j} split into its coordinate along D_j and the rest,

    s_j = ⟨Δu_j, D_j⟩ / ‖D_j‖²,      w_j = Δu_j − s_j D_j,

    y_j(u) = p_j(s_j) + G_j w_j,

where the path p_j interpolates the measured outputs linearly between the
knots (p_j(0) = ŷ_{0,j}, p_j(s_i) = Y_{i,j}), follows the model's tangent
Ĝ_j D_j below s = 0, and continues beyond the last knot with the last
segment's slope plus ``curvature`` times the change of slope the last two
segments showed (0: the slope held; 1: the trend continued at its rate),

    p_j(s_m + d) = Y_{m,j} + d v_m + curvature · (v_m − v_{m−1}) d² / (2 (c_m − c_{m−1})),

with v_i the slope of segment i (v_0 = Ĝ_j D_j, the tangent at s = 0) and
c_i its midpoint (c_0 = 0).  Along D this is exact at every probed trial;
across it (w_j) the model holds.  In the segment between two knots the
response is the secant between them: Broyden's least-change update of Ĝ_j
that makes the model pass through both trials (the update is of rank one,
along D, so w_j keeps Ĝ_j).  Without knots the stand-in is the model
itself; on a linear plant whose model is exact it is the plant.

``G`` may differ from Ĝ (a plant drawn within the identification's
standard error, :mod:`masilc.analysis.noise_forecast`), and measured
outputs carry white noise of ``noise_std`` drawn from a seeded generator,
as the plant's do (Assumption 4).  It is a plant
(:class:`~masilc.system.plant.Plant`, with the noise-free outputs of
:class:`~masilc.system.plant.NoiseFreePlant`): a run on it is the run a
forecast means, with the same law, supervision and trial counting.
"""

from __future__ import annotations

import numpy as np

from masilc._validation import as_float_array, check_shape, finite_real
from masilc.errors import MasilcError

__all__ = ["StandInPlant", "SurrogatePlant", "PerAgentPlant"]


class StandInPlant:
    """What the stand-ins share: ``shape`` (M, N), measured outputs with white noise of ``noise_std`` from a
    seeded generator on top of :meth:`noise_free_outputs` (Assumption 4)."""

    shape: tuple = (0, 0)
    noise_std: float = 0.0

    def start_noise(self, noise_std, seed) -> None:
        """Measurement noise of std ``noise_std`` from a generator seeded with ``seed``."""
        self.noise_std = finite_real(noise_std, "stand-in noise_std", nonnegative=True)
        self._rng = np.random.default_rng(seed)

    @property
    def n_agents(self) -> int:
        return self.shape[0]

    @property
    def horizon(self) -> int:
        return self.shape[1]

    def checked_inputs(self, inputs) -> np.ndarray:
        """``inputs`` as a float array of shape ``(B, M, N)``; a MasilcError naming the shape otherwise."""
        U = np.asarray(inputs, dtype=float)
        if U.ndim != 3 or U.shape[1:] != tuple(self.shape):
            raise MasilcError(f"stand-in inputs: expected shape (B, {self.n_agents}, {self.horizon}), got {U.shape}")
        return U

    def noise_free_outputs(self, inputs) -> np.ndarray:   # pragma: no cover - every stand-in has its own
        raise NotImplementedError

    def run_trials(self, inputs) -> np.ndarray:
        """``(B, M, N)`` measured outputs: the noise-free ones plus white noise of std χ."""
        y = self.noise_free_outputs(inputs)
        if self.noise_std > 0:
            y = y + self.noise_std * self._rng.standard_normal(y.shape)
        return y


class SurrogatePlant(StandInPlant):
    """The identified model corrected along a probed path (see the module doc).

    Parameters
    ----------
    lifted : array_like, shape (M, N, N)
        G_j: the model across the path (Ĝ_j, or a plant drawn around it).
    base_output : array_like, shape (M, N)
        ŷ_0, the output at u_0.
    base_input : array_like, shape (M, N)
        u_0.
    direction : array_like, shape (M, N), optional
        D; None (or no knots): the stand-in is the linear model.
    knots : array_like, shape (m,), optional
        0 < s_1 < ... < s_m.
    outputs : array_like, shape (m, M, N), optional
        Y_i, the measured outputs at u_0 + s_i D.
    tangent : array_like, shape (M, N, N), optional
        The matrix whose product with D is the slope at s = 0 and below
        (default ``lifted``): the identified Ĝ_j when ``lifted`` is drawn around it.
    curvature : float
        In [0, 1]: how much of the last change of slope continues beyond the last knot.
    noise_std : float
        χ >= 0 of the white measurement noise.
    seed : int, optional
        Of the noise.
    """

    def __init__(self, lifted, base_output, base_input, direction=None, knots=(), outputs=None, *, tangent=None,
                 curvature: float = 0.0, noise_std: float = 0.0, seed=None):
        G = as_float_array(lifted, "surrogate lifted", ndim=3)
        M, N, _ = G.shape
        if G.shape[2] != N:
            raise MasilcError(f"surrogate lifted: expected shape (M, N, N), got {G.shape}")
        self.G, self.shape = G, (M, N)
        self.y0 = check_shape(as_float_array(base_output, "surrogate base_output"), (M, N), "surrogate base_output")
        self.u0 = check_shape(np.broadcast_to(as_float_array(base_input, "surrogate base_input"), (M, N)).copy(),
                              (M, N), "surrogate base_input")
        self.start_noise(noise_std, seed)
        self.curvature = finite_real(curvature, "surrogate curvature", nonnegative=True)
        T = G if tangent is None else check_shape(as_float_array(tangent, "surrogate tangent", ndim=3), G.shape,
                                                  "surrogate tangent")
        s = np.asarray(knots, dtype=float).reshape(-1)
        if direction is None or s.size == 0:
            self.D = None
            return
        D = check_shape(as_float_array(direction, "surrogate direction"), (M, N), "surrogate direction")
        if not (np.all(np.isfinite(s)) and s[0] > 0 and np.all(np.diff(s) > 0)):
            raise MasilcError(f"surrogate knots: expected finite 0 < s_1 < ... < s_m, got {s.tolist()}")
        Y = check_shape(as_float_array(outputs, "surrogate outputs"), (s.size, M, N), "surrogate outputs")
        self.D = D
        self._DD = np.sum(D * D, axis=1)
        self.knots = np.concatenate([[0.0], s])                    # (m+1,)
        self.path = np.concatenate([self.y0[None], Y])              # (m+1, M, N)
        self.slopes = np.diff(self.path, axis=0) / np.diff(self.knots)[:, None, None]   # (m, M, N)
        self.tangent = np.matmul(T, D[:, :, None])[:, :, 0]         # Ĝ_j D_j, the slope at s = 0
        v = np.concatenate([self.tangent[None], self.slopes])       # v_0..v_m
        c = np.concatenate([[0.0], 0.5 * (self.knots[1:] + self.knots[:-1])])
        self._bend = (v[-1] - v[-2]) / (c[-1] - c[-2])              # change of slope per unit s, (M, N)

    def noise_free_outputs(self, inputs) -> np.ndarray:
        """``(B, M, N)`` outputs without noise for inputs ``(B, M, N)``."""
        du = self.checked_inputs(inputs) - self.u0
        if self.D is None:
            return self.y0 + _apply(self.G, du)
        with np.errstate(divide="ignore", invalid="ignore"):
            s = np.where(self._DD > 0, np.einsum("bjt,jt->bj", du, self.D) / self._DD, 0.0)   # (B, M)
        w = du - s[..., None] * self.D
        return self._path(s) + _apply(self.G, w)

    def _path(self, s: np.ndarray) -> np.ndarray:
        """p_j(s_j) ``(B, M, N)`` for coordinates ``s`` ``(B, M)``."""
        k, m = self.knots, self.knots.size - 1
        seg = np.clip(np.searchsorted(k, s, side="right") - 1, 0, m - 1)        # (B, M)
        agents = np.arange(s.shape[1])[None, :]
        start = self.path[seg, agents]                                          # (B, M, N)
        d = (s - k[seg])[..., None]
        p = start + d * self.slopes[seg, agents]
        below = s < 0
        if below.any():
            p = np.where(below[..., None], self.y0 + s[..., None] * self.tangent, p)
        beyond = s > k[-1]
        if beyond.any() and self.curvature > 0:
            e = np.maximum(s - k[-1], 0.0)[..., None]
            p = p + np.where(beyond[..., None], self.curvature * self._bend * e * e / 2.0, 0.0)
        return p


def _apply(G: np.ndarray, x: np.ndarray) -> np.ndarray:
    """``G_j x_{b,j}`` for every trial b: G ``(M, N, N)``, x ``(B, M, N)`` -> ``(B, M, N)``."""
    return np.matmul(G[None], x[..., None])[..., 0]


class PerAgentPlant(StandInPlant):
    """Agent j answered by ``plants[which[j]]`` (each noise-free), plus white noise of ``noise_std``.

    The agents of a multi-agent plant are decoupled in their dynamics (they
    meet only in the consensus error, eq. 3.18), so a stand-in can take each
    agent from the model class that explained that agent's trials best.
    """

    def __init__(self, plants, which, *, noise_std: float = 0.0, seed=None):
        self.plants = list(plants)
        self.which = np.asarray(which, dtype=int)
        M = self.plants[0].n_agents
        if self.which.shape != (M,) or self.which.min() < 0 or self.which.max() >= len(self.plants):
            raise MasilcError(f"per-agent stand-in: expected {M} indices into {len(self.plants)} plants")
        self.shape = (M, self.plants[0].horizon)
        self.start_noise(noise_std, seed)

    def noise_free_outputs(self, inputs) -> np.ndarray:
        U = self.checked_inputs(inputs)
        outs = [p.noise_free_outputs(U) if np.any(self.which == i) else None for i, p in enumerate(self.plants)]
        y = np.empty(U.shape, dtype=float)
        for j, i in enumerate(self.which):
            y[:, j] = outs[i][:, j]
        return y
