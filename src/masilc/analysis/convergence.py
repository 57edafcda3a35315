"""Convergence analysis of any linear learning law from (identified) lifted data.

A linear distributed law updates Δu_j = K_j ξ_j with agent j's own
learning operator K_j (diagonal 1/ĝ_j for eq. 3.14, γI for P-type,
(Ĝ_jᵀĜ_j + rI)⁻¹Ĝ_jᵀ for norm-optimal; :meth:`masilc.laws.base.Law.operator`).
With lifted matrices G_j (eq. 3.1, true or identified Ĝ_j) the errors of
successive iterations satisfy e_{k+1} = T e_k (eqs. 3.20-3.21) with

    T = I − blkdiag(G_j K_j) (P ⊗ I_N),

e stacked agent after agent.  Operators are given as ``(M, N)`` (the
diagonals of diagonal K_j) or ``(M, N, N)`` (dense K_j).  Three figures
describe learning:

* the paper's ρ = ‖I − P‖₂ (Theorem 2): a sufficient condition only;
* the asymptotic rate ρ(T).  When every G_j K_j is lower triangular
  (G_j causal and K_j causal, e.g. diagonal), T reordered time-major is
  block lower triangular with M×M diagonal blocks
  I − diag(G_j[t,t] K_j[t,t]) P, so ρ(T) = max_t ρ(I − diag(d(t)) P)
  exactly.  T is then defective (a repeated eigenvalue with a nilpotent
  part of order up to N), and a general eigenvalue routine on T would
  return eigenvalues perturbed by about ε^(1/N), i.e. wrong numbers; the
  block structure gives them exactly.  For a non-causal K_j (gradient,
  norm-optimal, zero-phase Q-filters) there is no such structure: ρ(T) is
  computed by a dense eigenvalue routine and checked against the
  Gelfand upper bound ρ(T) <= ‖T^(2^m)‖₂^(1/2^m) (repeated squaring,
  m <= 10), which holds for defective T as well; the smaller of the two
  is reported (both are upper bounds up to rounding only where T is far
  from defective; near a nilpotent part the eigenvalue estimate may be
  too large by ε^(1/m), never too small beyond that, and the Gelfand
  bound then caps it);
* ‖T‖₂: below 1, the 2-norm of the error falls at every iteration
  (monotonic convergence).  Above 1 while ρ(T) < 1, the error converges
  only after a transient that can grow by orders of magnitude.

From noisy identification, Ĝ_j carries the measurement noise in every
lower-triangular entry (and the base trial's noise is shared along each
row), so ‖T‖₂ computed from Ĝ is biased upwards by roughly
‖ΔG_j‖₂·‖K_j‖₂·‖P‖₂.  With δ small against the noise and few repeats Q,
a figure just above 1 may be that bias; raise δ or Q to tell.

Time-varying gains (a decreasing schedule) make T depend on k:
:func:`predict_errors` then iterates e_{k+1} = T_k e_k with the operator
of each k.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
import scipy.sparse as sp

from masilc._batched import matvec
from masilc._html import html_table
from masilc._threads import blas_threads
from masilc._validation import as_float_array, check_shape, positive_int
from masilc.analysis import spectral
from masilc.errors import ConvergenceWarning, MasilcError
from masilc.numerics.radius import Bounds
from masilc.system.topology import Topology

__all__ = ["ConvergenceAnalysis", "analyze", "asymptotic_rate", "asymptotic_rate_bounds", "monotonic_norm_bounds",
           "lifted_error_map", "monotonic_norm", "predict_errors",
           "is_causal", "momentum_rate", "trials_to_tolerance", "periodic_error_map", "periodic_rate",
           "predict_periodic_errors"]

#: Up to this many rows (M·N), T is built densely for its 2-norm (beyond: Lanczos on the operator).
DENSE_MAP_LIMIT = spectral.DENSE_NORM_LIMIT
#: Squarings of T for the Gelfand bound of a non-causal law.
GELFAND_SQUARINGS = 10
#: Up to this many rows (M·N), a dense eigenvalue computation of T (or of a
#: period map) is affordable: 2000 rows are a 32 MB matrix and a few seconds.
#: Beyond it the rate of a non-causal law is bounded by ρ(T) <= ‖T‖₂ (Lanczos
#: on the operator), and heavy-ball's rate is not computed.
DENSE_EIG_LIMIT = 2000


def _checked(lifted, gains, P):
    G = as_float_array(lifted, "lifted", ndim=3)
    M, N = G.shape[0], G.shape[1]
    check_shape(G, (M, N, N), "lifted")
    K = as_float_array(gains, "gains", ndim=(2, 3))
    check_shape(K, (M, N) if K.ndim == 2 else (M, N, N), "gains")
    P = check_shape(as_float_array(P, "P", ndim=2), (M, M), "P")
    return G, K, P


def _products(G, K):
    """G_j K_j, ``(M, N, N)``."""
    return G * K[:, None, :] if K.ndim == 2 else G @ K


def is_causal(lifted, gains) -> bool:
    """Whether every G_j K_j is lower triangular (T block-triangular time-major)."""
    G, K = np.asarray(lifted), np.asarray(gains)
    if np.any(np.triu(G, 1)):
        return False
    return K.ndim == 2 or not np.any(np.triu(K, 1))


def _gelfand_bound(T: np.ndarray, squarings: int = GELFAND_SQUARINGS) -> float:
    """min_m ‖T^(2^m)‖₂^(1/2^m), m = 0..squarings: an upper bound on ρ(T)."""
    best = np.inf
    log_scale = 0.0  # T^(2^m) = exp(log_scale) · A
    A = T.copy()
    for m in range(squarings + 1):
        nrm = np.linalg.norm(A, 2)
        if nrm == 0:
            return 0.0
        best = min(best, np.exp((log_scale + np.log(nrm)) / 2 ** m))
        A = A / nrm
        log_scale = 2.0 * (log_scale + np.log(nrm))
        A = A @ A
    return float(best)


def asymptotic_rate(lifted, gains, P) -> float:
    """ρ(T), the asymptotic rate of e_{k+1} = T e_k: the upper end of :func:`asymptotic_rate_bounds`.

    Parameters
    ----------
    lifted : ndarray, shape (M, N, N)
        G_j.
    gains : ndarray, shape (M, N) or (M, N, N)
        K_j: diagonals, or dense operators.
    P : ndarray or scipy.sparse matrix, shape (M, M)
    """
    return asymptotic_rate_bounds(lifted, gains, P).upper


@blas_threads()
def asymptotic_rate_bounds(lifted, gains, P, *, norm=None):
    """``lower <= ρ(T) <= upper`` (see the module doc for the method).

    Causal laws: :func:`masilc.analysis.spectral.causal_rate_bounds` (certain
    intervals, tight for nonnegative blocks).  Non-causal laws: the dense
    eigenvalue estimate capped by the Gelfand bound, ``[v, v]``; beyond
    :data:`DENSE_EIG_LIMIT` rows, ``[0, ‖T‖₂]``.

    Parameters
    ----------
    lifted, gains, P
        As for :func:`asymptotic_rate`.
    norm : masilc.numerics.radius.Bounds, optional
        :func:`monotonic_norm_bounds` of the same T, if already computed (the
        bound beyond :data:`DENSE_EIG_LIMIT` then costs no second Lanczos run).

    Returns
    -------
    masilc.numerics.radius.Bounds
    """
    if spectral.is_band(lifted) or sp.issparse(P):   # a band of Ĝ, or a sparse graph: the scalable kernels
        if np.ndim(gains) == 2 or not np.any(np.triu(gains, 1)):
            return spectral.causal_rate_bounds(spectral.diagonal_products(lifted, gains), P)
        lifted = lifted.to_dense() if spectral.is_band(lifted) else lifted
        P = P.toarray() if sp.issparse(P) else P
    G, K, P = _checked(lifted, gains, P)
    if is_causal(G, K):
        # max_t ρ(I − diag(G_j[t,t] K_j[t,t]) P): equal times grouped, strong components of P
        return spectral.causal_rate_bounds(spectral.diagonal_products(G, K), P)
    if G.shape[0] * G.shape[1] > DENSE_EIG_LIMIT:
        # no dense (M·N)² map: every induced norm bounds the spectral radius
        norm = monotonic_norm_bounds(G, K, P) if norm is None else norm
        return Bounds(0.0, norm.upper, "norm2 bound")
    T = lifted_error_map(G, K, P)
    eig = float(np.max(np.abs(np.linalg.eigvals(T))))
    v = min(eig, _gelfand_bound(T))
    return Bounds(v, v, "dense+gelfand")


@blas_threads()
def momentum_rate(lifted, gains, P, momentum: float) -> float:
    """ρ of the heavy-ball recursion e_{k+1} = ((1+μ)I − W) e_k − μ e_{k−1}, W = I − T.

    The companion matrix C = [[T + μI, −μI], [I, 0]] has commuting blocks,
    so det(zI − C) = det(z²I − z(T + μI) + μI): its eigenvalues are the
    roots of z² − (t + μ)z + μ for each eigenvalue t of T, and one dense
    eigenvalue computation of T (half the size of C) gives them.  Where
    that estimate is >= 1 (a defective T perturbs computed eigenvalues
    upwards), it is capped by the Gelfand bound of C, as for a non-causal T.

    Raises
    ------
    MasilcError
        When M·N exceeds :data:`DENSE_EIG_LIMIT` (the dense T would not fit
        the time and memory of an analysis).
    """
    G = np.asarray(lifted)
    if G.ndim == 3 and G.shape[0] * G.shape[1] > DENSE_EIG_LIMIT:
        raise MasilcError(f"momentum_rate: M*N = {G.shape[0] * G.shape[1]} exceeds {DENSE_EIG_LIMIT}, "
                          "the size of a dense eigenvalue computation of T")
    T = lifted_error_map(lifted, gains, P)
    mu = float(momentum)
    b = np.linalg.eigvals(T) + mu
    disc = np.sqrt(b * b - 4.0 * mu + 0j)
    eig = float(max(np.abs((b + disc) / 2).max(), np.abs((b - disc) / 2).max()))
    if eig < 1:
        return eig
    n = T.shape[0]
    C = np.zeros((2 * n, 2 * n))
    C[:n, :n] = T + mu * np.eye(n)
    C[:n, n:] = -mu * np.eye(n)
    C[n:, :n] = np.eye(n)
    return min(eig, _gelfand_bound(C))


@blas_threads()
def lifted_error_map(lifted, gains, P) -> np.ndarray:
    """T = I − blkdiag(G_j K_j)(P ⊗ I_N), dense ``(M·N, M·N)``, agent-major."""
    G, K, P = _checked(lifted, gains, P)
    M, N = G.shape[0], G.shape[1]
    B = _products(G, K)
    T = -np.einsum("jts,ji->jtis", B, P).reshape(M * N, M * N)
    T[np.diag_indices(M * N)] += 1.0
    return T


def monotonic_norm(lifted, gains, P) -> float:
    """‖T‖₂, the largest singular value of the lifted error map: the upper end of
    :func:`monotonic_norm_bounds`."""
    return monotonic_norm_bounds(lifted, gains, P).upper


def monotonic_norm_bounds(lifted, gains, P, *, stop_above: float | None = None):
    """``lower <= ‖T‖₂ <= upper`` (:func:`masilc.analysis.spectral.norm2_bounds`: one dense SVD for
    small maps, Lanczos on TᵀT beyond; Ĝ dense or a band, P dense or sparse).  ``stop_above``:
    Lanczos may stop as soon as ‖T‖₂ > stop_above is certain."""
    return spectral.norm2_bounds(lifted, gains, P, dense_limit=DENSE_MAP_LIMIT, stop_above=stop_above)


@blas_threads()
def predict_errors(lifted, gains, P, initial_error, iterations: int) -> np.ndarray:
    """Predicted noise-free errors e_{k+1} = T_k e_k for k = 0..K, ``(K+1, M, N)``.

    Iterates the error recursion of eq. 3.21 directly (no plant trials), so
    a user can see from identified data how learning will go before
    spending trials on it.

    Parameters
    ----------
    lifted : ndarray, shape (M, N, N)
    gains : ndarray, shape (M, N) or (M, N, N), or callable
        K_j, or ``k -> K_j at update k`` for a time-varying schedule
        (e.g. ``lambda k: law.operator(state, k)``).
    P : ndarray, shape (M, M)
    initial_error : ndarray, shape (M, N)
        e_0 = y_d − y_0, e.g. from the identification's base trial.
    iterations : int
        K.
    """
    G = lifted if spectral.is_band(lifted) else as_float_array(lifted, "lifted", ndim=3)
    M, N = G.shape[0], G.shape[1]
    if callable(gains):
        op: Callable = gains
    else:
        Kc = as_float_array(gains, "gains", ndim=(2, 3))
        check_shape(Kc, (M, N) if Kc.ndim == 2 else (M, N, N), "gains")
        op = lambda k: Kc  # noqa: E731
    P = P.tocsr() if sp.issparse(P) else check_shape(as_float_array(P, "P", ndim=2), (M, M), "P")
    e = check_shape(as_float_array(initial_error, "initial_error", ndim=2), (M, N), "initial_error")
    K = positive_int(iterations, "iterations K", minimum=0)
    out = np.empty((K + 1, M, N))
    out[0] = e
    with np.errstate(over="ignore", invalid="ignore"):
        for k in range(1, out.shape[0]):
            Kk = np.asarray(op(k - 1), dtype=float)
            if Kk.shape not in ((M, N), (M, N, N)):
                raise MasilcError(f"gains: the operator of update {k - 1} has shape {Kk.shape}")
            e = e - spectral.lifted_apply(G, matvec(Kk, P @ e))
            out[k] = e
    return out


def trials_to_tolerance(error_max, tolerance: float) -> int | None:
    """First k with max |e_k| <= tolerance in a sequence of ``(K+1,)`` maxima, or None."""
    hit = np.flatnonzero(np.asarray(error_max) <= tolerance)
    return int(hit[0]) if hit.size else None


@dataclass(frozen=True, repr=False)
class ConvergenceAnalysis:
    """Convergence figures of a learning law on a plant (see the module doc).

    Attributes
    ----------
    rho : float
        ‖I − P‖₂, the paper's condition (Theorem 2).
    spectral_radius : float
        ρ(I − P).
    asymptotic_rate : float
        ρ(T) (max_t ρ(I − diag(g/ĝ) P) for the paper's law).
    monotonic_norm : float
        ‖T‖₂.
    warnings : tuple of str
    bounds : dict
        ``name -> (lower, upper)`` of each figure that carries an interval
        (:mod:`masilc.numerics.radius`); the figures above are the upper ends,
        and the decisions below use them.
    """

    rho: float
    spectral_radius: float
    asymptotic_rate: float
    monotonic_norm: float
    warnings: tuple[str, ...] = field(default=())
    bounds: dict = field(default_factory=dict, compare=False)

    def _rows(self) -> list[tuple[str, object]]:
        def verdict(value: float, yes: str, no: str) -> str:
            return f"{value:.4g} ({yes if value < 1 else no})"

        rows: list[tuple[str, object]] = [
            ("rho = ||I - P||_2 (paper, Theorem 2)", verdict(self.rho, "< 1: holds", ">= 1: fails")),
            ("spectral radius of I - P", self.spectral_radius),
            ("asymptotic rate rho(T)", verdict(self.asymptotic_rate, "converges", "does not converge")),
            ("||T||_2", verdict(self.monotonic_norm, "monotone", "not monotone")),
        ]
        rows += [("warning", w) for w in self.warnings]
        return rows

    def __repr__(self) -> str:
        return (f"<ConvergenceAnalysis: rho {self.rho:.4g}, spectral radius {self.spectral_radius:.4g}, "
                f"rate {self.asymptotic_rate:.4g} ({'converges' if self.converges else 'does not converge'}), "
                f"||T||_2 {self.monotonic_norm:.4g} ({'monotone' if self.monotone else 'not monotone'})"
                + (f", {len(self.warnings)} warning{'s' if len(self.warnings) > 1 else ''}" if self.warnings else "")
                + ">")

    def _repr_html_(self) -> str:
        return html_table("masilc ConvergenceAnalysis", self._rows())

    @property
    def paper_condition(self) -> bool:
        """‖I − P‖₂ < 1."""
        return self.rho < 1

    @property
    def converges(self) -> bool:
        """ρ(T) < 1: the error converges for every initial error."""
        return self.asymptotic_rate < 1

    @property
    def monotone(self) -> bool:
        """‖T‖₂ < 1: the 2-norm of the error decreases at every iteration."""
        return self.monotonic_norm < 1

    def to_dict(self) -> dict:
        return {
            "rho": self.rho,
            "spectral_radius": self.spectral_radius,
            "asymptotic_rate": self.asymptotic_rate,
            "monotonic_norm": self.monotonic_norm,
            "paper_condition": self.paper_condition,
            "converges": self.converges,
            "monotone": self.monotone,
            "warnings": list(self.warnings),
            "bounds": {k: [float(v[0]), float(v[1])] for k, v in self.bounds.items()},
        }

    @classmethod
    def from_dict(cls, data: dict) -> "ConvergenceAnalysis":
        return cls(rho=float(data["rho"]), spectral_radius=float(data["spectral_radius"]),
                   asymptotic_rate=float(data["asymptotic_rate"]), monotonic_norm=float(data["monotonic_norm"]),
                   warnings=tuple(data.get("warnings", ())),
                   bounds={k: (float(v[0]), float(v[1])) for k, v in data.get("bounds", {}).items()})


def analyze(topology: Topology, lifted, gains, *, warn: bool = True) -> ConvergenceAnalysis:
    """All convergence figures, with warnings where the paper's condition misleads.

    Parameters
    ----------
    topology : Topology
    lifted : ndarray, shape (M, N, N)
        Identified Ĝ_j (data-driven) or true G_j (for checking a simulation).
    gains : ndarray, shape (M, N) or (M, N, N)
        Learning operators K_j: diagonals h_j(t) (1/ĝ_j(t) for the paper's
        law) or dense matrices (:meth:`masilc.laws.base.Law.operator`).
    warn : bool
        Also emit each warning as a :class:`ConvergenceWarning`.

    Examples
    --------
    >>> import numpy as np
    >>> topo = Topology([[0.0]], [0.5])
    >>> G = np.array([[[1.0, 0.0], [0.5, 1.0]]])
    >>> a = analyze(topo, G, np.ones((1, 2)))
    >>> a.asymptotic_rate, a.monotone
    (0.5, True)
    """
    P = topology.P_sparse   # the kernels take P sparse (a dense M x M P is never needed for causal laws)
    with blas_threads():
        norm = monotonic_norm_bounds(lifted, gains, P)   # once: the rate of a large non-causal T is bounded by it
        intervals = {"rho": topology.rho_bounds(), "spectral_radius": topology.spectral_radius_bounds(),
                     "asymptotic_rate": asymptotic_rate_bounds(lifted, gains, P, norm=norm),
                     "monotonic_norm": norm}
    rho, srad, rate, norm = (intervals[k].upper for k in ("rho", "spectral_radius", "asymptotic_rate",
                                                          "monotonic_norm"))
    notes = []
    for name, label in (("asymptotic_rate", "rho(T)"), ("monotonic_norm", "||T||_2"), ("rho", "||I - P||")):
        b = intervals[name]
        if b.lower < 1 <= b.upper:
            notes.append(f"{label} is only known to lie in [{b.lower:.6g}, {b.upper:.6g}] ({b.method}); "
                         f"the decision uses the upper end")
    if rate >= 1 and intervals["asymptotic_rate"].lower < 1:
        notes.append(
            f"convergence is not shown: the upper bound {rate:.4g} of the asymptotic rate rho(T) is >= 1"
            + (f" although the paper's condition ||I - P|| = {rho:.6g} < 1 holds" if rho < 1 else "")
        )
    elif rate >= 1:
        notes.append(
            f"the learning does not converge: the asymptotic rate rho(T) = {rate:.4g} >= 1"
            + (f" although the paper's condition ||I - P|| = {rho:.6g} < 1 holds" if rho < 1 else "")
        )
    elif norm >= 1:
        notes.append(
            f"learning will not be monotone: ||T||_2 = {norm:.4g} >= 1"
            + (f" although the paper's condition ||I - P|| = {rho:.6g} < 1 holds" if rho < 1 else "")
            + f"; the error converges at rate {rate:.4g} per iteration only after a transient that may grow"
        )
    if rho >= 1 and rate < 1:
        notes.append(
            f"the paper's sufficient condition fails (||I - P|| = {rho:.6g} >= 1) but the learning "
            f"converges (rho(T) = {rate:.4g} < 1)"
        )
    if warn:
        for note in notes:
            warnings.warn(note, ConvergenceWarning, stacklevel=2)
    return ConvergenceAnalysis(rho=rho, spectral_radius=srad, asymptotic_rate=rate, monotonic_norm=norm,
                               warnings=tuple(notes),
                               bounds={k: (b.lower, b.upper) for k, b in intervals.items()})


# --------------------------------------------------------------------------- periodic schedules with memory
#
# A law whose update i of a repeating period is
#     Δu_k = K_i ξ_k + K'_i ξ_{k−1}      (K'_i = 0 for most steps)
# (the polynomial law, :mod:`masilc.laws.polynomial`) gives
#     e_{k+1} = e_k − B_i (P ⊗ I) e_k − B'_i (P ⊗ I) e_{k−1},   B_i = blkdiag(G_j K_{i,j}),
# and, when the first step of the period uses no ξ_{k−1}, one period maps e
# at its start to e at its end by a single matrix Φ = Φ_p ... Φ_1 (of the
# error alone).  The asymptotic rate per trial is ρ(Φ)^(1/p).

#: Up to this many rows (M·N) the period map Φ is built densely; beyond it the rate is a power-method estimate.
PERIODIC_DENSE_LIMIT = DENSE_MAP_LIMIT
#: Periods of the power method beyond PERIODIC_DENSE_LIMIT.
PERIODIC_POWER_PERIODS = 60


def _periodic_steps(steps):
    steps = [(np.asarray(c, dtype=float), None if p is None else np.asarray(p, dtype=float)) for c, p in steps]
    if not steps:
        raise MasilcError("periodic schedule: needs at least one step")
    if steps[0][1] is not None:
        raise MasilcError("periodic schedule: the first step of the period must not use the previous trial")
    return steps


def _periodic_step(G, step, P, e, e_prev):
    Kc, Kp = step
    d = matvec(Kc, P @ e)
    if Kp is not None:
        d = d + matvec(Kp, P @ e_prev)
    return e - spectral.lifted_apply(G, d)


@blas_threads()
def predict_periodic_errors(lifted, steps, P, initial_error, iterations: int) -> np.ndarray:
    """Predicted noise-free errors of a periodic law with memory, ``(K+1, M, N)``.

    Iterates e_{k+1} = e_k − G(K_i P e_k + K'_i P e_{k−1}), i = k mod p
    (see the comment above), without a plant trial.

    Parameters
    ----------
    lifted : ndarray, shape (M, N, N)
    steps : sequence of (K_i, K'_i or None)
        One period; each operator ``(M, N)`` (diagonal) or ``(M, N, N)``
        (e.g. :meth:`masilc.laws.polynomial.PolynomialLaw.period_steps`).
    P : ndarray, shape (M, M)
    initial_error : ndarray, shape (M, N)
    iterations : int
    """
    G = lifted if spectral.is_band(lifted) else as_float_array(lifted, "lifted", ndim=3)
    steps = _periodic_steps(steps)
    P = P.tocsr() if sp.issparse(P) else np.asarray(P, dtype=float)
    e = np.asarray(initial_error, dtype=float)
    K = positive_int(iterations, "iterations K", minimum=0)
    out = np.empty((K + 1, *e.shape))
    out[0] = e
    prev = e
    with np.errstate(over="ignore", invalid="ignore"):
        for k in range(K):
            nxt = _periodic_step(G, steps[k % len(steps)], P, e, prev)
            prev, e = e, nxt
            out[k + 1] = e
    return out


@blas_threads()
def periodic_error_map(lifted, steps, P) -> np.ndarray:
    """Φ, the dense ``(M·N, M·N)`` map of one period (agent-major), e_{k+p} = Φ e_k at a period start."""
    steps = _periodic_steps(steps)
    G = np.asarray(lifted, dtype=float)
    M, N = G.shape[0], G.shape[1]
    n = M * N
    eye = np.eye(n)
    E_prev = E = eye
    for Kc, Kp in steps:
        nxt = lifted_error_map(G, Kc, P) @ E
        if Kp is not None:
            nxt = nxt - (eye - lifted_error_map(G, Kp, P)) @ E_prev
        E_prev, E = E, nxt
    return E


@blas_threads()
def periodic_rate(lifted, steps, P) -> float:
    """ρ(Φ)^(1/p): the asymptotic rate per trial of a periodic schedule.

    Up to :data:`PERIODIC_DENSE_LIMIT` rows, Φ is built densely and ρ(Φ)
    is its largest eigenvalue modulus, capped by the Gelfand bound where
    that is >= 1 (as for a non-causal T, :func:`asymptotic_rate`; below 1
    the figure is an estimate that a defective Φ can only make too large,
    by about ε^(1/n)); beyond it, a power
    method: ‖Φ^m x‖^(1/m) for a random x (seeded) after m =
    :data:`PERIODIC_POWER_PERIODS` periods, an estimate from below for
    most x (it converges to ρ(Φ) as m grows).
    """
    steps = _periodic_steps(steps)
    G = lifted if spectral.is_band(lifted) else np.asarray(lifted, dtype=float)
    M, N = G.shape[0], G.shape[1]
    p = len(steps)
    if M * N <= PERIODIC_DENSE_LIMIT and not spectral.is_band(G):
        Pd = P.toarray() if sp.issparse(P) else P
        Phi = periodic_error_map(G, steps, Pd)
        eig = float(np.max(np.abs(np.linalg.eigvals(Phi))))
        if eig >= 1:   # where a defective Φ may have pushed the estimate up, the Gelfand bound caps it
            eig = min(eig, _gelfand_bound(Phi))
        return float(eig ** (1.0 / p))
    Ps = P.tocsr() if sp.issparse(P) else np.asarray(P, dtype=float)
    x = np.random.default_rng(0).normal(size=(M, N))
    x /= np.linalg.norm(x)
    log_growth = 0.0
    with np.errstate(over="ignore", invalid="ignore"):
        for _ in range(PERIODIC_POWER_PERIODS):
            e, prev = x, x
            for i in range(p):
                e, prev = _periodic_step(G, steps[i], Ps, e, prev), e
            nrm = float(np.linalg.norm(e))
            if nrm == 0 or not np.isfinite(nrm):
                return 0.0 if nrm == 0 else float("inf")
            log_growth += np.log(nrm)
            x = e / nrm
    return float(np.exp(log_growth / (PERIODIC_POWER_PERIODS * p)))
