"""Convergence analysis of the learning law from (identified) lifted data.

With lifted matrices G_j (eq. 3.1, true or identified Ĝ_j) and diagonal
learning gains H_j = diag(h_j) (h_j = 1/ĝ_j for eq. 3.14), the errors of
successive iterations satisfy e_{k+1} = T e_k (eqs. 3.20-3.21) with

    T = I − blkdiag(G_j H_j) (P ⊗ I_N),

e stacked agent after agent.  Three figures describe learning:

* the paper's ρ = ‖I − P‖₂ (Theorem 2): a sufficient condition only;
* the asymptotic rate ρ(T).  Reordered time-major, T is block lower
  triangular with M×M diagonal blocks I − diag(g_j(t) h_j(t)) P, so
  ρ(T) = max_t ρ(I − diag(g_j(t)/ĝ_j(t)) P).  T itself is defective (a
  repeated eigenvalue with a nilpotent part of order up to N), so a
  general eigenvalue routine on T returns wrong numbers; the block
  structure gives them exactly;
* ‖T‖₂: below 1, the 2-norm of the error falls at every iteration
  (monotonic convergence).  Above 1 while ρ(T) < 1, the error converges
  only after a transient that can grow by orders of magnitude.

From noisy identification, Ĝ_j carries the measurement noise in every
lower-triangular entry (and the base trial's noise is shared along each
row), so ‖T‖₂ computed from Ĝ is biased upwards by roughly
‖ΔG_j‖₂·max|h|·‖P‖₂.  With δ small against the noise and few repeats Q,
a figure just above 1 may be that bias; raise δ or Q to tell.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np
from scipy.sparse.linalg import LinearOperator, svds

from masilc._validation import as_float_array, check_shape, positive_int
from masilc.errors import ConvergenceWarning
from masilc.system.topology import Topology

__all__ = ["ConvergenceAnalysis", "analyze", "asymptotic_rate", "lifted_error_map", "monotonic_norm", "predict_errors"]

#: Up to this many rows (M·N), T is built densely for its 2-norm.
DENSE_MAP_LIMIT = 4000


def _checked(lifted, gains, P):
    G = as_float_array(lifted, "lifted", ndim=3)
    M, N = G.shape[0], G.shape[1]
    check_shape(G, (M, N, N), "lifted")
    h = check_shape(as_float_array(gains, "gains", ndim=2), (M, N), "gains")
    P = check_shape(as_float_array(P, "P", ndim=2), (M, M), "P")
    return G, h, P


def asymptotic_rate(lifted, gains, P) -> float:
    """ρ(T) = max_t ρ(I − diag(g_j(t) h_j(t)) P), from T's block-triangular structure.

    Parameters
    ----------
    lifted : ndarray, shape (M, N, N)
        G_j; only the diagonals g_j(t) = G_j[t, t] are used.
    gains : ndarray, shape (M, N)
        h_j(t).
    P : ndarray, shape (M, M)
    """
    G, h, P = _checked(lifted, gains, P)
    M, N = h.shape
    t = np.arange(N)
    ratio = (G[:, t, t] * h).T  # (N, M): g_j(t) h_j(t)
    unique = np.unique(ratio, axis=0)
    eye = np.eye(M)
    return float(max(np.max(np.abs(np.linalg.eigvals(eye - r[:, None] * P))) for r in unique))


def lifted_error_map(lifted, gains, P) -> np.ndarray:
    """T = I − blkdiag(G_j H_j)(P ⊗ I_N), dense ``(M·N, M·N)``, agent-major."""
    G, h, P = _checked(lifted, gains, P)
    M, N = h.shape
    B = G * h[:, None, :]  # G_j H_j
    T = -np.einsum("jts,ji->jtis", B, P).reshape(M * N, M * N)
    T[np.diag_indices(M * N)] += 1.0
    return T


def monotonic_norm(lifted, gains, P) -> float:
    """‖T‖₂, the largest singular value of the lifted error map."""
    G, h, P = _checked(lifted, gains, P)
    M, N = h.shape
    if M * N <= DENSE_MAP_LIMIT:
        return float(np.linalg.norm(lifted_error_map(G, h, P), 2))

    def matvec(v):
        e = v.reshape(M, N)
        return (e - np.einsum("jts,js->jt", G, h * (P @ e))).ravel()

    def rmatvec(v):
        w = v.reshape(M, N)
        return (w - P.T @ (h * np.einsum("jts,jt->js", G, w))).ravel()

    op = LinearOperator((M * N, M * N), matvec=matvec, rmatvec=rmatvec, dtype=float)
    return float(svds(op, k=1, return_singular_vectors=False, random_state=0)[0])


def predict_errors(lifted, gains, P, initial_error, iterations: int) -> np.ndarray:
    """Predicted noise-free errors e_k = T^k e_0 for k = 0..K, ``(K+1, M, N)``.

    Iterates the error recursion of eq. 3.21 directly (no plant trials), so
    a user can see from identified data how learning will go before
    spending trials on it.

    Parameters
    ----------
    lifted : ndarray, shape (M, N, N)
    gains : ndarray, shape (M, N)
    P : ndarray, shape (M, M)
    initial_error : ndarray, shape (M, N)
        e_0 = y_d − y_0, e.g. from the identification's base trial.
    iterations : int
        K.
    """
    G, h, P = _checked(lifted, gains, P)
    e = check_shape(as_float_array(initial_error, "initial_error", ndim=2), h.shape, "initial_error")
    K = positive_int(iterations, "iterations K", minimum=0)
    out = np.empty((K + 1, *h.shape))
    out[0] = e
    with np.errstate(over="ignore", invalid="ignore"):
        for k in range(1, out.shape[0]):
            e = e - np.einsum("jts,js->jt", G, h * (P @ e))
            out[k] = e
    return out


@dataclass(frozen=True)
class ConvergenceAnalysis:
    """Convergence figures of a learning law on a plant (see the module doc).

    Attributes
    ----------
    rho : float
        ‖I − P‖₂, the paper's condition (Theorem 2).
    spectral_radius : float
        ρ(I − P).
    asymptotic_rate : float
        ρ(T) = max_t ρ(I − diag(g/ĝ) P).
    monotonic_norm : float
        ‖T‖₂.
    warnings : tuple of str
    """

    rho: float
    spectral_radius: float
    asymptotic_rate: float
    monotonic_norm: float
    warnings: tuple[str, ...] = field(default=())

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
        }

    @classmethod
    def from_dict(cls, data: dict) -> "ConvergenceAnalysis":
        return cls(rho=float(data["rho"]), spectral_radius=float(data["spectral_radius"]),
                   asymptotic_rate=float(data["asymptotic_rate"]), monotonic_norm=float(data["monotonic_norm"]),
                   warnings=tuple(data.get("warnings", ())))


def analyze(topology: Topology, lifted, gains, *, warn: bool = True) -> ConvergenceAnalysis:
    """All convergence figures, with warnings where the paper's condition misleads.

    Parameters
    ----------
    topology : Topology
    lifted : ndarray, shape (M, N, N)
        Identified Ĝ_j (data-driven) or true G_j (for checking a simulation).
    gains : ndarray, shape (M, N)
        Learning gains h_j(t) (1/ĝ_j(t) for the paper's law).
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
    P = topology.P
    rho = topology.rho
    srad = topology.spectral_radius
    rate = asymptotic_rate(lifted, gains, P)
    norm = monotonic_norm(lifted, gains, P)
    notes = []
    if rate >= 1:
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
                               warnings=tuple(notes))
