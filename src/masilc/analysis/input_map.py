"""A stand-in plant with a static input map fitted on trials: the identified dynamics behind ψ_j(u).

Many plants differ from their linearisation at u_0 mainly through what
happens to the input before the dynamics: an actuator that saturates, a
gain that varies with the amplitude, a dead zone smoothed.  For such a
plant (a Hammerstein system) the trial map is

    y_j(u) = ŷ_{0,j} + Ĝ_j (ψ_j(u_j) − ψ_j(u_{0,j})),

with ψ_j a static function applied sample by sample.  Every trial then
measures ψ_j at N input values at once (its samples), so a few trials
spread over the inputs a run will use determine it.  :func:`fit_input_map`
fits ψ_j as a piecewise-linear function on ``knots`` points spanning the
input values of the trials (and u_0): the least-squares solution of

    Ĝ_j (B(u_{i,j}) − B(u_{0,j})) ψ_j = y_{i,j} − ŷ_{0,j}        (trials i),
    Ĝ_j[:, s] (B(u_{0,j}(s) + δ_{j,s}) − B(u_{0,j}(s))) ψ_j = Ĝ_j[:, s] δ_{j,s}   (the identification's trials, eq. 3.6),

with B the hat-function basis, plus a small penalty on the second
differences of ψ_j (weight :data:`SMOOTHING` relative to the data, which
leaves ψ_j determined between the input values no trial reached) and
ψ_j = identity at the lowest knot (the map is known up to a constant
only).  The identification rows say that the model's own trials are
reproduced: Ĝ_j is the secant of ψ_j over δ at u_0.  Beyond the fitted
range ψ_j continues with its end slopes.  :class:`InputMapPlant` is the
stand-in; on a linear plant ψ_j is the identity and it is the model.
"""

from __future__ import annotations

import numpy as np

from masilc._threads import blas_threads
from masilc._validation import as_float_array, check_shape, finite_real
from masilc.analysis.surrogate import StandInPlant
from masilc.errors import MasilcError

__all__ = ["InputMap", "InputMapPlant", "fit_input_map", "SMOOTHING", "KNOTS"]

#: Weight of the second-difference penalty on ψ_j, relative to the data rows' scale.
SMOOTHING = 1e-3
#: Knots of ψ_j, at most (fewer on short horizons: at most N).
KNOTS = 32


def hat_basis(x: np.ndarray, grid: np.ndarray) -> np.ndarray:
    """``x.shape + (L,)``: the piecewise-linear basis on ``grid`` (L >= 2 increasing points) at ``x``,
    continued linearly beyond both ends."""
    L = grid.size
    idx = np.clip(np.searchsorted(grid, x, side="right") - 1, 0, L - 2)
    f = (x - grid[idx]) / (grid[idx + 1] - grid[idx])
    B = np.zeros(np.shape(x) + (L,))
    np.put_along_axis(B, idx[..., None], (1.0 - f)[..., None], axis=-1)
    np.put_along_axis(B, (idx + 1)[..., None], f[..., None], axis=-1)
    return B


class InputMap:
    """ψ_j for every agent: ``grids`` and ``values`` ``(M, L)``; :meth:`__call__` maps inputs ``(..., M, N)``."""

    def __init__(self, grids, values):
        self.grids = as_float_array(grids, "input map grids", ndim=2)
        self.values = check_shape(as_float_array(values, "input map values", ndim=2), self.grids.shape,
                                  "input map values")
        if self.grids.shape[1] < 2 or not np.all(np.diff(self.grids, axis=1) > 0):
            raise MasilcError("input map grids: expected at least 2 increasing points per agent")

    def __call__(self, inputs) -> np.ndarray:
        U = np.asarray(inputs, dtype=float)
        out = np.empty_like(U)
        for j in range(self.grids.shape[0]):
            out[..., j, :] = hat_basis(U[..., j, :], self.grids[j]) @ self.values[j]
        return out

    def range(self) -> tuple[np.ndarray, np.ndarray]:
        """``(M,)`` lowest and highest input value the fit covers."""
        return self.grids[:, 0], self.grids[:, -1]


@blas_threads()
def fit_input_map(lifted, base_output, base_input, inputs, outputs, *, delta=None, knots: int = KNOTS,
                  smoothing: float = SMOOTHING, spacing: str = "uniform",
                  monotone: bool = False) -> tuple[InputMap, np.ndarray]:
    """Fit ψ_j on trials (see the module doc).

    Parameters
    ----------
    lifted : array_like, shape (M, N, N)
        Ĝ_j.
    base_output, base_input : array_like, shape (M, N)
        ŷ_0 and u_0.
    inputs, outputs : array_like, shape (m, M, N)
        The trials (m >= 1).
    delta : array_like, shape (M, N), optional
        δ_{j,s} of the identification (its rows are left out without it).
    knots : int
        L >= 3.
    smoothing : float
    spacing : str
        ``"uniform"``: the knots evenly spaced over the inputs' range; ``"data"``: at
        quantiles of the input values the rows hold (trials, u_0 and u_0 + δ), dense
        where the data are (a saturating actuator's range is a small part of a
        trial's inputs that went far beyond it).
    monotone : bool
        ψ_j non-decreasing (an actuator whose output does not fall as its
        command rises; the model's own secant, Ĝ_j, has slope 1): the fit
        is then a bounded least-squares problem in the increments of ψ_j.

    Returns
    -------
    InputMap
        The fitted ψ_j.
    misfit : ndarray, shape (M,)
        ‖fit − data‖ / ‖data‖ over the trials' rows (the change from ŷ_0).
    """
    G = as_float_array(lifted, "lifted", ndim=3)
    M, N, _ = G.shape
    y0 = check_shape(as_float_array(base_output, "base_output"), (M, N), "base_output")
    u0 = np.broadcast_to(as_float_array(base_input, "base_input"), (M, N))
    U = check_shape(as_float_array(inputs, "inputs", ndim=3), (None, M, N), "inputs")
    Y = check_shape(as_float_array(outputs, "outputs", ndim=3), U.shape, "outputs")
    lam = finite_real(smoothing, "smoothing", nonnegative=True)
    L = int(max(3, min(int(knots), N)))
    d = None if delta is None else np.broadcast_to(np.asarray(delta, dtype=float), (M, N))
    grids, values, misfit = np.zeros((M, L)), np.zeros((M, L)), np.zeros(M)
    for j in range(M):
        pts = [U[:, j].ravel(), u0[j]]
        if d is not None:
            pts.append(u0[j] + d[j])
        lo, hi = float(min(p.min() for p in pts)), float(max(p.max() for p in pts))
        if not hi > lo:
            hi = lo + 1.0
        grid = (np.linspace(lo, hi, L) if spacing == "uniform" else
                data_grid(np.concatenate(pts), L, lo, hi, 0.0 if d is None else float(np.min(np.abs(d[j])))))
        B0 = hat_basis(u0[j], grid)                                        # (N, L)
        A = np.einsum("ts,msl->mtl", G[j], hat_basis(U[:, j], grid) - B0[None]).reshape(-1, L)
        b = (Y[:, j] - y0[j]).reshape(-1)
        rows, rhs = [A], [b]
        if d is not None:
            col = np.linalg.norm(G[j], axis=0)                              # ‖Ĝ_j[:, s]‖
            rows.append(col[:, None] * (hat_basis(u0[j] + d[j], grid) - B0))
            rhs.append(col * d[j])
        scale = max(float(np.linalg.norm(A)), 1e-300) / np.sqrt(L)
        if spacing == "uniform":
            rows.append(np.sqrt(lam) * scale * np.diff(np.eye(L), 2, axis=0))
        else:   # on uneven knots: the change of the slope, times the mean knot spacing (the same on even ones)
            h = np.diff(grid)
            rows.append(np.sqrt(lam) * scale * float(np.mean(h)) * np.diff(np.diff(np.eye(L), axis=0) / h[:, None],
                                                                              axis=0))
        rhs.append(np.zeros(L - 2))
        pin = np.zeros((1, L))
        pin[0, 0] = scale
        rows.append(pin)
        rhs.append(np.array([scale * grid[0]]))
        if monotone:   # ψ = grid[0] + C d with increments d >= 0 (C: cumulative sums), the pin row then exact
            from scipy.optimize import lsq_linear   # start-up: only a fit of a monotone map needs it

            Amat, bvec = np.vstack(rows[:-1]), np.concatenate(rhs[:-1])
            C = np.tril(np.ones((L, L - 1)), -1)
            d_inc = lsq_linear(Amat @ C, bvec - Amat.sum(axis=1) * grid[0], bounds=(0.0, np.inf)).x
            psi = grid[0] + C @ d_inc
        else:
            psi, *_ = np.linalg.lstsq(np.vstack(rows), np.concatenate(rhs), rcond=None)
        grids[j], values[j] = grid, psi
        misfit[j] = np.linalg.norm(A @ psi - b) / max(float(np.linalg.norm(b)), 1e-300)
    return InputMap(grids, values), misfit


def data_grid(points, knots: int, lo: float, hi: float, gap: float = 0.0) -> np.ndarray:
    """``knots`` increasing points from ``lo`` on, at the distinct values of ``points`` (a quantile of them each,
    when there are more) at least ``gap`` apart; when fewer are left, one more lies below ``lo`` and the rest
    continue beyond ``hi`` at that gap (where no trial measured ψ).  Knots closer than the input steps the model
    itself was identified with (δ) would make the slopes between them a deconvolution of the trials' noise and
    rounding."""
    values = np.unique(np.concatenate([np.asarray(points, dtype=float).ravel(), [lo, hi]]))
    if values.size > knots:
        values = np.unique(np.quantile(values, np.linspace(0.0, 1.0, knots)))
    gap = max(float(gap), (hi - lo) / (4.0 * knots), 1e-12 * max(abs(lo), abs(hi), 1.0))
    kept = [values[0]]
    for v in values[1:]:
        if v - kept[-1] >= gap:
            kept.append(v)
    if kept[-1] < hi:
        kept[-1] = max(hi, kept[-2] + gap) if len(kept) > 1 else hi
    kept = np.asarray(kept, dtype=float)
    extra = knots - kept.size
    if extra <= 0:
        return kept
    return np.concatenate([[kept[0] - gap], kept, kept[-1] + gap * np.arange(1, extra)])


class InputMapPlant(StandInPlant):
    """y_j(u) = ŷ_{0,j} + G_j (ψ_j(u_j) − ψ_j(u_{0,j})) plus white noise (see the module doc).

    Parameters
    ----------
    lifted : array_like, shape (M, N, N)
        G_j (Ĝ_j, or a plant drawn around it).
    base_output, base_input : array_like, shape (M, N)
    input_map : InputMap
    noise_std : float
    seed : int, optional
    """

    def __init__(self, lifted, base_output, base_input, input_map: InputMap, *, noise_std: float = 0.0, seed=None):
        self.G = as_float_array(lifted, "lifted", ndim=3)
        M, N, _ = self.G.shape
        self.shape = (M, N)
        self.y0 = check_shape(as_float_array(base_output, "base_output"), (M, N), "base_output")
        self.u0 = np.broadcast_to(as_float_array(base_input, "base_input"), (M, N)).copy()
        if not isinstance(input_map, InputMap) or input_map.grids.shape[0] != M:
            raise MasilcError(f"input_map: expected an InputMap for {M} agents")
        self.map = input_map
        self.start_noise(noise_std, seed)
        self._psi0 = input_map(self.u0)

    def noise_free_outputs(self, inputs) -> np.ndarray:
        v = self.map(self.checked_inputs(inputs)) - self._psi0
        return self.y0 + np.matmul(self.G[None], v[..., None])[..., 0]
