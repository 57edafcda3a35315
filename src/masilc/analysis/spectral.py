"""Spectral kernels of the lifted error map that scale with M and N.

The error map of a linear law Δu_j = K_j ξ_j (eqs. 3.20-3.21) is

    T = I − blkdiag(G_j K_j) (P ⊗ I_N),     e stacked agent-major (M·N).

Its two figures are computed from the block structure, never from a
dense M·N × M·N matrix beyond a small size:

* ‖T‖₂ (:func:`norm2`): one largest singular value by Lanczos
  bidiagonalisation (ARPACK through :func:`scipy.sparse.linalg.svds`) on
  the operator ``e -> e − G_j K_j (P e)_j`` and its transpose; each product
  costs M·N² (dense Ĝ) or M·N·(w+1) (a band of lag w), and P is applied
  sparse.  Dense SVD only up to :data:`DENSE_NORM_LIMIT` rows.
* ρ(T) for a causal law (every G_j K_j lower triangular, e.g. diagonal
  K_j) (:func:`causal_rate`): reordered time-major T is block lower
  triangular with diagonal blocks A_t = I − diag(d(t)) P, d_j(t) =
  G_j[t,t] K_j[t,t], so ρ(T) = max_t ρ(A_t).  Two reductions make this
  cheap and keep it exact:

  1. times t whose d(t) agree to ``rtol`` (relative) share one
     eigenvalue problem.  With exact or noise-free identification
     d ≡ 1 up to rounding, so one problem serves all N;
  2. eigenvalues of A_t are those of its diagonal blocks on the strongly
     connected components of the graph of P (a permutation makes A_t
     block triangular, the Frobenius normal form).  A component of one
     agent gives 1 − d_j P_jj exactly; only cyclic components need an
     eigenvalue routine (dense up to :data:`DENSE_EIG_LIMIT` agents, on one
     BLAS thread; beyond it ARPACK's largest-magnitude eigenvalue of the
     sparse block).

  The grouping's error is stated: rows of d within ``rtol`` of their
  representative (default 1e-12, far below identification noise) move
  the eigenvalues by at most κ·rtol·max|d|·‖P‖₂ (Bauer–Fike, κ the
  condition number of the representative's eigenvectors).
"""

from __future__ import annotations

import numpy as np

from masilc._threads import blas_threads
from masilc._validation import as_float_array, check_shape
from masilc.errors import MasilcError

__all__ = ["DENSE_NORM_LIMIT", "DENSE_EIG_LIMIT", "is_band", "lifted_apply", "lifted_diagonal",
           "error_map_operator", "norm2", "causal_rate", "diagonal_products"]

#: Up to this many rows M·N, ‖T‖₂ is one dense SVD.
DENSE_NORM_LIMIT = 400
#: Strongly connected components up to this many agents get a dense eigenvalue routine.
DENSE_EIG_LIMIT = 2000


def _band_type():
    from masilc.identification.nstep import LiftedBand

    return LiftedBand


def _lifted(lifted):
    """A dense ``(M, N, N)`` array or a LiftedBand, validated."""
    if isinstance(lifted, _band_type()):
        return lifted
    G = as_float_array(lifted, "lifted", ndim=3)
    check_shape(G, (G.shape[0], G.shape[1], G.shape[1]), "lifted")
    return G


def _sparse_P(P):
    import scipy.sparse as sp

    if sp.issparse(P):
        return sp.csr_array(P, dtype=float)
    return sp.csr_array(as_float_array(P, "P", ndim=2))


def is_band(lifted) -> bool:
    """Whether ``lifted`` is a :class:`~masilc.identification.nstep.LiftedBand`."""
    return isinstance(lifted, _band_type())


def lifted_apply(lifted, x: np.ndarray) -> np.ndarray:
    """``G_j x_j`` for every agent, ``(M, N)``, of a dense lifted stack or a band."""
    return _G_apply(lifted, x)


def lifted_diagonal(lifted) -> np.ndarray:
    """ĝ_j(t) = G_j[t, t], ``(M, N)``, of a dense lifted stack or a band."""
    G = _lifted(lifted)
    if isinstance(G, np.ndarray):
        return np.diagonal(G, axis1=1, axis2=2).copy()
    return G.diagonal().copy()


def diagonal_products(lifted, gains) -> np.ndarray:
    """d_j(t) = G_j[t, t] K_j[t, t], ``(M, N)``."""
    g = lifted_diagonal(lifted)
    K = np.asarray(gains, dtype=float)
    kd = K if K.ndim == 2 else np.diagonal(K, axis1=1, axis2=2)
    return g * kd


def _G_apply(G, x):
    if isinstance(G, np.ndarray):
        return np.matmul(G, x[:, :, None])[:, :, 0]
    return G.matvec(x)


def _G_apply_T(G, x):
    if isinstance(G, np.ndarray):
        return np.matmul(x[:, None, :], G)[:, 0, :]
    return G.rmatvec(x)


def _K_apply(K, x):
    return K * x if K.ndim == 2 else np.matmul(K, x[:, :, None])[:, :, 0]


def _K_apply_T(K, x):
    return K * x if K.ndim == 2 else np.matmul(x[:, None, :], K)[:, 0, :]


def error_map_operator(lifted, gains, P):
    """T as a :class:`scipy.sparse.linalg.LinearOperator` on agent-major vectors of length M·N.

    Parameters
    ----------
    lifted : ndarray (M, N, N) or LiftedBand
    gains : ndarray, shape (M, N) or (M, N, N)
        K_j: diagonals or dense operators.
    P : ndarray or scipy.sparse matrix, shape (M, M)
    """
    from scipy.sparse.linalg import LinearOperator

    G = _lifted(lifted)
    M, N = G.shape[0], G.shape[1]
    K = as_float_array(gains, "gains", ndim=(2, 3))
    check_shape(K, (M, N) if K.ndim == 2 else (M, N, N), "gains")
    Ps = _sparse_P(P)
    check_shape(Ps, (M, M), "P")
    PT = Ps.T.tocsr()

    def matvec(v):
        e = np.asarray(v, dtype=float).reshape(M, N)
        return (e - _G_apply(G, _K_apply(K, Ps @ e))).ravel()

    def rmatvec(v):
        w = np.asarray(v, dtype=float).reshape(M, N)
        return (w - PT @ _K_apply_T(K, _G_apply_T(G, w))).ravel()

    return LinearOperator((M * N, M * N), matvec=matvec, rmatvec=rmatvec, dtype=float)


def norm2(lifted, gains, P, *, tol: float = 1e-10, dense_limit: int | None = None) -> float:
    """‖T‖₂: one dense SVD up to ``dense_limit`` rows (:data:`DENSE_NORM_LIMIT`), else Lanczos
    on the operator.

    ``tol`` is ARPACK's relative accuracy of the singular value.
    """
    op = error_map_operator(lifted, gains, P)
    n = op.shape[0]
    with blas_threads():
        if n <= (DENSE_NORM_LIMIT if dense_limit is None else dense_limit):
            T = op.matmat(np.eye(n))
            return float(np.linalg.norm(T, 2))
        from scipy.sparse.linalg import svds

        v0 = np.random.default_rng(0).standard_normal(n)
        s = svds(op, k=1, tol=tol, v0=v0, return_singular_vectors=False)
        return float(s[0])


def _group_rows(d: np.ndarray, rtol: float) -> list[int]:
    """Representatives of the rows of ``d (N, M)``: each row is within rtol·max|d| of one."""
    scale = max(float(np.abs(d).max()), np.finfo(float).tiny)
    reps: list[int] = []
    stack = np.empty((0, d.shape[1]))
    for t in range(d.shape[0]):
        if stack.shape[0] and np.min(np.abs(stack - d[t]).max(axis=1)) <= rtol * scale:
            continue
        reps.append(t)
        stack = np.vstack([stack, d[t]])
    return reps


def _components(Ps):
    """Strongly connected components of the graph of P: list of index arrays."""
    from scipy.sparse.csgraph import connected_components

    n, labels = connected_components(Ps, directed=True, connection="strong")
    order = np.argsort(labels, kind="stable")
    bounds = np.searchsorted(labels[order], np.arange(n + 1))
    return [order[bounds[i]:bounds[i + 1]] for i in range(n)]


def _block_radius(Ps_block, r_block) -> float:
    """ρ(I − diag(r) P_C) of one strongly connected block."""
    m = r_block.shape[0]
    if m <= DENSE_EIG_LIMIT:
        A = np.eye(m) - r_block[:, None] * Ps_block.toarray()
        return float(np.max(np.abs(np.linalg.eigvals(A))))
    import scipy.sparse as sp
    from scipy.sparse.linalg import eigs

    A = sp.eye_array(m) - sp.diags_array(r_block) @ Ps_block
    v0 = np.random.default_rng(0).standard_normal(m)
    return float(np.max(np.abs(eigs(A, k=1, which="LM", v0=v0, return_eigenvectors=False))))


def causal_rate(d, P, *, rtol: float = 1e-12) -> float:
    """ρ(T) = max_t ρ(I − diag(d(t)) P) for a causal law (see the module doc).

    Parameters
    ----------
    d : ndarray, shape (M, N)
        d_j(t) = G_j[t, t] K_j[t, t] (:func:`diagonal_products`).
    P : ndarray or scipy.sparse matrix, shape (M, M)
    rtol : float
        Times whose d(t) agree to rtol·max|d| share one eigenvalue problem.
    """
    d = as_float_array(d, "d", ndim=2)
    M, N = d.shape
    Ps = _sparse_P(P)
    check_shape(Ps, (M, M), "P")
    if rtol < 0:
        raise MasilcError(f"rtol: expected >= 0, got {rtol}")
    rows = d.T                                        # (N, M)
    reps = _group_rows(rows, rtol)
    comps = _components(Ps)
    single = np.array([c[0] for c in comps if c.size == 1], dtype=int)
    cyclic = [c for c in comps if c.size > 1]
    pdiag = Ps.diagonal()
    best = 0.0
    with blas_threads():
        for t in reps:
            r = rows[t]
            if single.size:
                best = max(best, float(np.max(np.abs(1.0 - r[single] * pdiag[single]))))
            for c in cyclic:
                best = max(best, _block_radius(Ps[c][:, c], r[c]))
    return best
