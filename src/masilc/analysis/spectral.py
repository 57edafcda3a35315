"""Spectral kernels of the lifted error map that scale with M and N.

The error map of a linear law Δu_j = K_j ξ_j (eqs. 3.20-3.21) is

    T = I − blkdiag(G_j K_j) (P ⊗ I_N),     e stacked agent-major (M·N).

Its two figures are computed from the block structure, never from a
dense M·N × M·N matrix beyond a small size:

* ‖T‖₂ (:func:`norm2`, :func:`norm2_bounds`): Lanczos on TᵀT
  (:mod:`masilc.analysis.normest`), each product one pass over Ĝ: M·N²
  (dense Ĝ) or M·N·(w+1) (a band of lag w), P applied sparse; an interval
  of stated relative width (default 1e-8 on ‖T‖₂²).  Dense SVD only up to
  :data:`DENSE_NORM_LIMIT` rows.
* ρ(T) for a causal law (every G_j K_j lower triangular, e.g. diagonal
  K_j) (:func:`causal_rate`): reordered time-major T is block lower
  triangular with diagonal blocks A_t = I − diag(d(t)) P, d_j(t) =
  G_j[t,t] K_j[t,t], so ρ(T) = max_t ρ(A_t).  Three reductions make this
  cheap and keep it certain:

  1. times t whose d(t) agree to ``rtol`` (relative) share one
     eigenvalue problem.  With exact or noise-free identification
     d ≡ 1 up to rounding, so one problem serves all N;
  2. eigenvalues of A_t are those of its diagonal blocks on the strongly
     connected components of the graph of P (a permutation makes A_t
     block triangular, the Frobenius normal form).  A component of one
     agent gives 1 − d_j P_jj exactly; a cyclic component gets a certain
     interval from :mod:`masilc.numerics.radius` (Collatz–Wielandt bounds
     of a Perron vector found by power or Noda iteration when the block is
     nonnegative, the usual case; a dense eigenvalue routine on one BLAS
     thread up to :data:`DENSE_EIG_LIMIT` agents, and certain bounds beyond
     it, otherwise);
  3. the times are not all solved: the Perron vector of one time gives every
     other time a certain upper bound from one sparse product; times are
     solved in decreasing order of that bound until it falls within the
     current interval's width of the upper end, and the rest enter by it.

  :func:`causal_rate_bounds` returns ``lower <= ρ(T) <= upper``;
  :func:`causal_rate` (and every decision on convergence) uses ``upper``.
  The grouping's error is stated: rows of d within ``rtol`` of their
  representative (default 1e-12, far below identification noise) move
  the eigenvalues by at most κ·rtol·max|d|·‖P‖₂ (Bauer–Fike, κ the
  condition number of the representative's eigenvectors).
"""

from __future__ import annotations

import numpy as np

from masilc._batched import matvec, rmatvec
from masilc._threads import blas_threads
from masilc._validation import as_float_array, check_shape
from masilc.analysis.normest import norm_bounds
from masilc.errors import MasilcError
from masilc.identification.model import LiftedBand
from masilc.numerics.radius import Bounds, block_bounds, quick_upper, strong_components

__all__ = ["DENSE_NORM_LIMIT", "DENSE_EIG_LIMIT", "is_band", "lifted_apply", "lifted_diagonal",
           "error_map_operator", "norm2", "norm2_bounds", "causal_rate", "causal_rate_bounds", "diagonal_products"]

#: Up to this many rows M·N, ‖T‖₂ is one dense SVD.
DENSE_NORM_LIMIT = 400
#: Strongly connected components up to this many agents get a dense eigenvalue routine.
DENSE_EIG_LIMIT = 2000


def _lifted(lifted):
    """A dense ``(M, N, N)`` array or a LiftedBand, validated."""
    if isinstance(lifted, LiftedBand):
        return lifted
    G = _float_array(lifted, "lifted", 3)
    check_shape(G, (G.shape[0], G.shape[1], G.shape[1]), "lifted")
    return G


def _float_array(x, name: str, ndim):
    """A float64 ndarray validated in place (no copy of a possibly large array), else converted."""
    allowed = (ndim,) if isinstance(ndim, int) else ndim
    if isinstance(x, np.ndarray) and type(x) is np.ndarray and x.dtype == np.float64 and x.ndim in allowed:
        flat = x.reshape(x.shape[0], -1) if x.ndim > 1 else x[None]
        step = max(1, (1 << 24) // max(1, flat[0].nbytes))
        for j0 in range(0, flat.shape[0], step):
            if not np.isfinite(flat[j0:j0 + step]).all():
                raise MasilcError(f"{name}: has non-finite entries")
        return x
    return as_float_array(x, name, ndim=ndim)


def _sparse_P(P):
    import scipy.sparse as sp   # start-up: scipy.sparse (~0.1 s) is loaded where sparse algebra is done

    if sp.issparse(P):
        return sp.csr_array(P, dtype=float)
    return sp.csr_array(as_float_array(P, "P", ndim=2))


def is_band(lifted) -> bool:
    """Whether ``lifted`` is a :class:`~masilc.identification.model.LiftedBand`."""
    return isinstance(lifted, LiftedBand)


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
    return matvec(G, x) if isinstance(G, np.ndarray) else G.matvec(x)


def _G_apply_T(G, x):
    return rmatvec(G, x) if isinstance(G, np.ndarray) else G.rmatvec(x)


def _operands(lifted, gains, P):
    """Ĝ (dense or a band), K_j ``(M, N)`` or ``(M, N, N)`` and P as CSR, their shapes checked."""
    G = _lifted(lifted)
    M, N = G.shape[0], G.shape[1]
    K = as_float_array(gains, "gains", ndim=(2, 3))
    check_shape(K, (M, N) if K.ndim == 2 else (M, N, N), "gains")
    Ps = _sparse_P(P)
    check_shape(Ps, (M, M), "P")
    return G, K, Ps


def error_map_operator(lifted, gains, P):
    """T as a :class:`scipy.sparse.linalg.LinearOperator` on agent-major vectors of length M·N.

    Parameters
    ----------
    lifted : ndarray (M, N, N) or LiftedBand
    gains : ndarray, shape (M, N) or (M, N, N)
        K_j: diagonals or dense operators.
    P : ndarray or scipy.sparse matrix, shape (M, M)
    """
    # start-up: scipy.sparse (~0.1 s) is loaded where sparse algebra is done
    from scipy.sparse.linalg import LinearOperator

    G, K, Ps = _operands(lifted, gains, P)
    M, N = G.shape[0], G.shape[1]
    PT = Ps.T.tocsr()

    def apply(v):
        e = np.asarray(v, dtype=float).reshape(M, N)
        with blas_threads():   # nested in the analysis' block; a cap of its own when a caller applies T
            return (e - _G_apply(G, matvec(K, Ps @ e))).ravel()

    def apply_T(v):
        w = np.asarray(v, dtype=float).reshape(M, N)
        with blas_threads():
            return (w - PT @ rmatvec(K, _G_apply_T(G, w))).ravel()

    return LinearOperator((M * N, M * N), matvec=apply, rmatvec=apply_T, dtype=float)


def norm2_bounds(lifted, gains, P, *, rtol: float = 1e-8, dense_limit: int | None = None,
                 max_products: int = 300, stop_above: float | None = None):
    """Bounds on ‖T‖₂: one dense SVD up to ``dense_limit`` rows (:data:`DENSE_NORM_LIMIT`, ``[v, v]``),
    else Lanczos on TᵀT with one pass over Ĝ per product (:func:`masilc.analysis.normest.norm_bounds`).

    Parameters
    ----------
    lifted : ndarray (M, N, N) or LiftedBand
    gains : ndarray, shape (M, N) or (M, N, N)
    P : ndarray or scipy.sparse matrix, shape (M, M)
    rtol : float
        Lanczos stops once its residual on ‖T‖₂² is at most rtol times the estimate.
    max_products : int
        Cap on products with TᵀT; beyond it the upper end is the certain √(‖T‖₁‖T‖_∞).
    stop_above : float, optional
        Lanczos only: stop once ‖T‖₂ > stop_above is certain (the lower end passes it).

    Returns
    -------
    masilc.numerics.radius.Bounds
    """
    G, K, Ps = _operands(lifted, gains, P)
    M, N = G.shape[0], G.shape[1]
    n = M * N
    with blas_threads():
        if n <= (DENSE_NORM_LIMIT if dense_limit is None else dense_limit):
            T = error_map_operator(G, K, Ps).matmat(np.eye(n))
            v = float(np.linalg.norm(T, 2))
            return Bounds(v, v, "dense")
        return norm_bounds(G, K, Ps, rtol=rtol, max_products=max_products, stop_above=stop_above)


def norm2(lifted, gains, P, *, rtol: float = 1e-8, dense_limit: int | None = None) -> float:
    """‖T‖₂: the upper end of :func:`norm2_bounds` (monotonicity is decided on it)."""
    return norm2_bounds(lifted, gains, P, rtol=rtol, dense_limit=dense_limit).upper


def _group_times(d: np.ndarray, rtol: float, passes: int = 8) -> list[int]:
    """Representative times of ``d (M, N)``: each time t within rtol·max|d| (max over agents) of one.

    At most ``passes`` representatives gather others, each in one contiguous pass over d;
    every time left after them is its own representative.  Equal columns (exact or
    noise-free identification) always share one.
    """
    N = d.shape[1]
    scale = max(float(d.max()), -float(d.min()), np.finfo(float).tiny)
    free = np.ones(N, dtype=bool)
    reps: list[int] = []
    for _ in range(passes):
        left = np.flatnonzero(free)
        if not left.size:
            break
        t = int(left[0])
        dist = np.zeros(left.size)
        whole = left.size == N
        step = max(1, (1 << 18) // N)                 # agents per chunk: about 2 MB of d
        for j0 in range(0, d.shape[0], step):
            block = d[j0:j0 + step] if whole else d[j0:j0 + step, left]
            np.maximum(dist, np.abs(block - d[j0:j0 + step, t:t + 1]).max(axis=0), out=dist)
        free[left[dist <= rtol * scale]] = False
        free[t] = False
        reps.append(t)
    return sorted(reps + np.flatnonzero(free).tolist())


def _components(Ps):
    """Strongly connected components of the graph of P: list of index arrays."""
    return strong_components(Ps)


def causal_rate_bounds(d, P, *, rtol: float = 1e-12):
    """Certain bounds on ρ(T) = max_t ρ(I − diag(d(t)) P) for a causal law (see the module doc).

    Parameters
    ----------
    d : ndarray, shape (M, N)
        d_j(t) = G_j[t, t] K_j[t, t] (:func:`diagonal_products`).
    P : ndarray or scipy.sparse matrix, shape (M, M)
    rtol : float
        Times whose d(t) agree to rtol·max|d| share one eigenvalue problem,
        and the relative width at which each block's interval stops shrinking.

    Returns
    -------
    masilc.numerics.radius.Bounds
        ``lower <= ρ(T) <= upper``; decisions (convergence) use ``upper``.
    """
    import scipy.sparse as sp   # start-up: scipy.sparse (~0.1 s) is loaded where sparse algebra is done

    d = _float_array(d, "d", 2)
    M, N = d.shape
    Ps = _sparse_P(P)
    check_shape(Ps, (M, M), "P")
    if rtol < 0:
        raise MasilcError(f"rtol: expected >= 0, got {rtol}")
    reps = _group_times(d, rtol)
    comps = _components(Ps)
    single = np.array([c[0] for c in comps if c.size == 1], dtype=int)
    cyclic = [c for c in comps if c.size > 1]
    pdiag = Ps.diagonal()
    lo = up = 0.0
    methods, steps = set(), 0
    if single.size:
        vals = np.abs(1.0 - d[np.ix_(single, reps)] * pdiag[single][:, None])
        lo = up = float(vals.max())
        methods.add("exact")
    with blas_threads():
        for c in cyclic:
            Pc = Ps[c][:, c].tocsr()
            eye = sp.eye_array(c.size, format="csr")

            def block(t):
                return (eye - sp.diags_array(d[c, t]) @ Pc).tocsr()

            b, state = block_bounds(block(reps[0]), rtol=rtol, dense_limit=DENSE_EIG_LIMIT)
            lo, up = max(lo, b.lower), max(up, b.upper)
            methods.add(b.method)
            steps += b.iterations
            rest = reps[1:]
            quick = np.array([quick_upper(block(t), state) for t in rest])   # one product each
            top_t, top_up = reps[0], b.upper
            rest_up = 0.0
            for i in np.argsort(-quick, kind="stable"):
                if quick[i] <= up + max(up - lo, rtol * up):
                    # this time and every later one: its one-product bound is within the
                    # interval's width of the upper end, so it enters by that bound
                    rest_up = quick[i]
                    break
                b, new = block_bounds(block(rest[i]), rtol=rtol, warm=state, dense_limit=DENSE_EIG_LIMIT,
                                      lower=False)
                state = new or state
                lo, up = max(lo, b.lower), max(up, b.upper)
                if b.upper > top_up:
                    top_t, top_up = rest[i], b.upper
                methods.add(b.method)
                steps += b.iterations
            if top_t != reps[0]:              # the lower end at the time of the largest upper end
                b, _ = block_bounds(block(top_t), rtol=rtol, warm=state, dense_limit=DENSE_EIG_LIMIT)
                lo = max(lo, b.lower)
                steps += b.iterations
            up = max(up, rest_up)
    return Bounds(float(min(lo, up)), float(up), "+".join(sorted(methods)) or "exact", steps)


def causal_rate(d, P, *, rtol: float = 1e-12) -> float:
    """ρ(T) = max_t ρ(I − diag(d(t)) P) for a causal law: the upper end of :func:`causal_rate_bounds`."""
    return causal_rate_bounds(d, P, rtol=rtol).upper
