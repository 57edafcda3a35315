"""Least squares for a banded lifted matrix, from any set of trials.

Every trial i of agent j obeys the lifted model of eq. 3.1 (eq. 4.2 with
noise)::

    y_i[t] = a[t] + Σ_{s ≤ t} G[t, s] (u_i[s] − u0[s]) + ω_i[t],

where ``a = G u0 + (free response)`` is the noise-free output of the base
input u0.  When the Markov parameters vanish beyond a lag, ``G[t, s] = 0``
for ``t − s ≥ w``, each row t holds only p = w + 1 unknowns

    θ_t = [a[t], G[t, t], G[t, t−1], ..., G[t, t−w+1]]

and every trial adds one equation ``y_i[t] = x_i[t]·θ_t`` with regressor
``x_i[t] = [1, Δu_i[t], Δu_i[t−1], ..., Δu_i[t−w+1]]``.  This module keeps
the normal equations ``A_t = Σ_i x xᵀ``, ``b_t = Σ_i x y`` of every agent
and row (the information form of recursive least squares), so trials can
be added one at a time — identification experiments and learning trials
alike — and the estimate is always the batch least-squares solution of all
trials seen so far.

With w = N every lower-triangular entry is a parameter and nothing is
assumed.  With w < N and a plant whose Markov parameters do not vanish
beyond the lag, the inputs outside the window act on y_i[t] unmodelled;
what that does to an estimate depends on the design
(:mod:`masilc.identification.comb`).
"""

from __future__ import annotations

import numpy as np

from masilc._threads import blas_threads
from masilc._validation import as_float_array, check_shape, positive_int
from masilc.errors import IdentificationError, MasilcError
from masilc.identification.model import DesignResult

__all__ = ["BandedLeastSquares"]


class BandedLeastSquares:
    """Normal equations of the banded lifted model, per agent and row.

    Parameters
    ----------
    u0 : ndarray, shape (M, N)
        The base input; regressors are ``u − u0``.
    bandwidth : int
        w, 1 <= w <= N: the number of Markov parameters per row.
    prior : tuple (lifted, base, weight), optional
        Start from a previous estimate: ``lifted (M, N, N)`` and ``base (M, N)``
        with information ``weight`` (a scalar: as many equivalent trials per
        parameter).  Without it the estimator starts empty.
    fixed : ndarray, shape (M, N, N), optional
        A known part of G outside the band (e.g. a modelled tail of Markov
        parameters): its contribution ``fixed @ Δu`` is taken off every
        output before the fit and added back by :meth:`unpack`.

    Notes
    -----
    Memory is ``M·N·(w+1)²`` floats for the normal equations; the trials
    themselves are not kept.
    """

    def __init__(self, u0, bandwidth: int, *, prior=None, fixed=None):
        self.u0 = as_float_array(u0, "u0", ndim=2)
        M, N = self.u0.shape
        self.bandwidth = positive_int(bandwidth, "bandwidth w")
        if self.bandwidth > N:
            raise MasilcError(f"bandwidth w: must be <= N = {N}, got {self.bandwidth}")
        p = self.bandwidth + 1
        self.A = np.zeros((M, N, p, p))
        self.b = np.zeros((M, N, p))
        self.yy = np.zeros((M, N))
        self.count = 0
        # lag l is a parameter of row t only if t - l >= 0
        t = np.arange(N)[:, None]
        lags = np.arange(self.bandwidth)[None, :]
        self._valid = np.concatenate([np.ones((N, 1), bool), t - lags >= 0], axis=1)  # (N, p)
        self.fixed = None
        if fixed is not None:
            F = check_shape(as_float_array(fixed, "fixed", ndim=3), (M, N, N), "fixed")
            t, s = np.indices((N, N))
            self.fixed = np.where((t - s >= self.bandwidth)[None], F, 0.0)
        if prior is not None:
            lifted, base, weight = prior
            self.add_prior(lifted, base, weight)

    @property
    def valid(self) -> np.ndarray:
        """``(N, w+1)``: which of [a, G[t, t], ..., G[t, t−w+1]] row t has (lags before t = 0 it has not)."""
        return self._valid

    @property
    def shape(self) -> tuple[int, int]:
        return self.u0.shape

    def copy(self) -> "BandedLeastSquares":
        new = object.__new__(BandedLeastSquares)
        new.u0, new.bandwidth, new._valid, new.count = self.u0, self.bandwidth, self._valid, self.count
        new.fixed = self.fixed
        new.A, new.b, new.yy = self.A.copy(), self.b.copy(), self.yy.copy()
        return new

    def regressors(self, inputs) -> np.ndarray:
        """``x_i[t]`` for trials ``(B, M, N)``: ``(B, M, N, w+1)``."""
        du = np.asarray(inputs, dtype=float) - self.u0[None]
        B, M, N = du.shape
        X = np.zeros((B, M, N, self.bandwidth + 1))
        X[..., 0] = 1.0
        for lag in range(self.bandwidth):
            X[:, :, lag:, 1 + lag] = du[:, :, :N - lag]
        return X

    def add(self, inputs, outputs, *, weight: float = 1.0) -> None:
        """Add trials: inputs and measured outputs ``(B, M, N)`` (or ``(M, N)`` for one)."""
        U = np.asarray(inputs, dtype=float)
        Y = np.asarray(outputs, dtype=float)
        if U.ndim == 2:
            U, Y = U[None], Y[None]
        check_shape(U, (None, *self.shape), "inputs")
        check_shape(Y, U.shape, "outputs")
        X = self.regressors(U)
        if self.fixed is not None:
            Y = Y - np.einsum("jts,bjs->bjt", self.fixed, U - self.u0[None])
        self.A += weight * np.einsum("bjtp,bjtq->jtpq", X, X)
        self.b += weight * np.einsum("bjtp,bjt->jtp", X, Y)
        self.yy += weight * np.einsum("bjt,bjt->jt", Y, Y)
        self.count += U.shape[0]

    def forget(self, factor: float) -> None:
        """Exponential forgetting: scale the information by ``factor`` in (0, 1]."""
        self.A *= factor
        self.b *= factor
        self.yy *= factor

    def forget_toward(self, factor: float, floor: np.ndarray, theta: np.ndarray) -> None:
        """Stabilised exponential forgetting: A ← λA + (1 − λ)F, b ← λb + (1 − λ)Fθ (F diagonal).

        The information that λ forgets is replaced by a floor F centred on the
        current estimate θ (stabilised forgetting, Kulhavý & Zarrop 1993, with
        the current estimate as the alternative): after k trials the
        information is at least λ^k A_0 + (1 − λ^k) F, so with A_0 ⪰ F it never
        falls below F and the covariance A⁻¹ stays below F⁻¹ in every direction,
        excited or not (no wind-up), while the estimate of a direction that no
        trial excites stays where it is.  Plain exponential forgetting, A ← λA
        (:meth:`forget`), lets that information decay to zero.

        Parameters
        ----------
        factor : float
            λ in (0, 1].
        floor : ndarray, shape (M, N, w+1)
            The diagonal of F per agent and row (>= 0).
        theta : ndarray, shape (M, N, w+1)
            The current estimate θ.
        """
        lam = float(factor)
        self.forget(lam)
        idx = np.arange(self.bandwidth + 1)
        self.A[..., idx, idx] += (1.0 - lam) * floor
        self.b += (1.0 - lam) * floor * theta
        self.yy += (1.0 - lam) * np.einsum("jtp,jtp,jtp->jt", theta, floor, theta)

    def information_floor(self) -> np.ndarray:
        """diag(A)/count ``(M, N, w+1)``: the information of one average trial so far, per parameter."""
        return np.einsum("jtpp->jtp", self.A) / max(self.count, 1)

    @blas_threads()
    def solve_regular(self) -> np.ndarray:
        """θ ``(M, N, w+1)`` for normal equations known to be positive definite (e.g. kept above a floor):
        one Cholesky solve per row, without :meth:`solve`'s rank test."""
        A = self.A.copy()
        b = self.b.copy()
        idx = np.nonzero(~self._valid)
        A[:, idx[0], idx[1], :] = 0.0
        A[:, idx[0], :, idx[1]] = 0.0
        A[:, idx[0], idx[1], idx[1]] = 1.0
        b[:, idx[0], idx[1]] = 0.0
        return np.linalg.solve(A, b[..., None])[..., 0]

    def add_prior(self, lifted, base, weight: float) -> None:
        """Information ``weight`` per parameter centred on a previous estimate."""
        G = check_shape(as_float_array(lifted, "lifted", ndim=3), (*self.shape, self.shape[1]), "lifted")
        a = check_shape(as_float_array(base, "base", ndim=2), self.shape, "base")
        theta = self.pack(G, a)
        p = self.bandwidth + 1
        eye = np.eye(p)[None, None] * self._valid[None, :, :, None]
        self.A += weight * eye
        self.b += weight * theta
        self.yy += weight * np.einsum("jtp,jtp->jt", theta, theta)

    def pack(self, lifted: np.ndarray, base: np.ndarray) -> np.ndarray:
        """θ ``(M, N, w+1)`` from a lifted matrix and a base output."""
        M, N = self.shape
        theta = np.zeros((M, N, self.bandwidth + 1))
        theta[..., 0] = base
        t = np.arange(N)
        for lag in range(self.bandwidth):
            rows = t[lag:]
            theta[:, rows, 1 + lag] = lifted[:, rows, rows - lag]
        return theta

    def unpack(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(lifted ``(M, N, N)`` banded lower triangular, base ``(M, N)``) from θ."""
        M, N = self.shape
        G = np.zeros((M, N, N))
        t = np.arange(N)
        for lag in range(self.bandwidth):
            rows = t[lag:]
            G[:, rows, rows - lag] = theta[:, rows, 1 + lag]
        if self.fixed is not None:
            G = G + self.fixed
        return G, theta[..., 0].copy()

    @blas_threads()
    def solve(self, *, what: str = "identification") -> np.ndarray:
        """θ of every agent and row, ``(M, N, w+1)``.

        Raises
        ------
        IdentificationError
            If some row's parameters are not determined by the trials so far
            (too few trials, or perturbations that do not separate the lags).
        """
        A = self.A.copy()
        b = self.b.copy()
        invalid = ~self._valid
        idx = np.nonzero(invalid)
        A[:, idx[0], idx[1], :] = 0.0
        A[:, idx[0], :, idx[1]] = 0.0
        A[:, idx[0], idx[1], idx[1]] = 1.0
        b[:, idx[0], idx[1]] = 0.0
        # scale-free rank test on the normalised normal equations
        d = np.sqrt(np.maximum(np.einsum("jtpp->jtp", A), 1e-300))
        An = A / (d[..., :, None] * d[..., None, :])
        try:  # a Cholesky factor with a tiny pivot is the cheap sign of a (near) rank deficiency
            L = np.linalg.cholesky(An)
            pivots = np.einsum("jtpp->jtp", L) ** 2
            bad = pivots.min(axis=-1) <= 1e-10 * pivots.max(axis=-1)
        except np.linalg.LinAlgError:
            ev = np.linalg.eigvalsh(An)
            bad = ev[..., 0] <= 1e-10 * ev[..., -1]
        if np.any(bad):
            j, t = np.argwhere(bad)[0]
            raise IdentificationError(
                f"{what}: agent {j + 1}, t = {t}: the {self.count} trials so far do not determine the "
                f"{int(self._valid[t].sum()) - 1} Markov parameters of the band w = {self.bandwidth} "
                "(add trials or narrow the band)")
        return np.linalg.solve(A, b[..., None])[..., 0]

    def residual_variance(self, theta: np.ndarray) -> np.ndarray | None:
        """Residual variance per agent and row, ``(M, N)``, or None without spare trials."""
        dof = self.count - self._valid.sum(axis=1)[None, :]
        rss = self.yy - 2 * np.einsum("jtp,jtp->jt", theta, self.b) + np.einsum("jtp,jtpq,jtq->jt", theta, self.A, theta)
        if np.all(dof <= 0):
            return None
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(dof > 0, np.maximum(rss, 0.0) / np.maximum(dof, 1), np.nan)

    def design_result(self, *, method: str, trials: int, delta: np.ndarray, base_output: np.ndarray,
                      details: dict) -> DesignResult:
        """The :class:`~masilc.identification.model.DesignResult` of the solved band.

        Parameters
        ----------
        method : str
            The design's name ("comb", "random", "auto").
        trials : int
            Plant trials the design used.
        delta : ndarray, shape (M, N)
        base_output : ndarray, shape (M, N)
            The measured output of the base trial.
        details : dict
            JSON-able facts of the design.
        """
        theta = self.solve(what=f"{method} identification")
        lifted, base = self.unpack(theta)
        var = self.residual_variance(theta)
        noise = None
        if var is not None and np.any(np.isfinite(var)):
            noise = float(np.sqrt(np.nanmean(var)))
        iocp = lifted[:, np.arange(lifted.shape[1]), np.arange(lifted.shape[1])].copy()
        return DesignResult(iocp=iocp, variance=None, experiments=iocp[None].copy(), lifted=lifted,
                            base_outputs=np.asarray(base_output, dtype=float)[None], delta=delta, repeats=1,
                            trials=trials, method=method, bandwidth=self.bandwidth, noise_std=noise,
                            base_estimate=base, details=details)
