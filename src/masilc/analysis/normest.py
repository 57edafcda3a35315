"""‖T‖₂ of the lifted error map by Lanczos on TᵀT, with a stated interval.

T = I − blkdiag(G_j K_j)(P ⊗ I_N) (eqs. 3.20-3.21) is never formed.  One
product with H = TᵀT,

    c = K (P v),   w = v − G c,   b = Gᵀ w,   H v = w − Pᵀ (K b),

reads each agent's Ĝ_j once: G_j c_j and G_jᵀ w_j are taken together for a
few agents at a time (:data:`CHUNK_BYTES` of Ĝ, kept in cache between the
two), so a product costs one pass over Ĝ (M·N² floats dense, M·N·(w+1) for
a band) where a separate T and Tᵀ would cost two.

Lanczos (the three-term recurrence, three vectors of memory, no
reorthogonalisation: its extreme Ritz value converges as in exact
arithmetic, lost orthogonality only adds copies of converged values, and
Ritz values stay inside the spectrum up to rounding, Paige 1980) from a
Gaussian start vector builds the tridiagonal matrix T_k of H; its largest
eigenvalue θ and the residual r = β_k |s_k| of its eigenvector give

* ``lower = √(θ(1 − 1e-12))``: θ <= ‖T‖₂² up to rounding
  (:data:`ROUNDING`);
* ``upper = √(θ + r)``: an eigenvalue of H lies in [θ − r, θ + r].  It is
  the largest one unless the start vector is nearly orthogonal to the top
  singular vector, which a Gaussian start makes improbable (Kuczyński and
  Woźniakowski 1992); it is not a certain bound.

Iterations stop when ``r <= rtol·θ`` (default 1e-8, so the interval on
‖T‖₂ is about 5e-9 relative wide) or after ``max_products`` products
(default 300): bounded time.  If the products run out first (singular
values clustered at the top, as on a ring), the upper end is the smaller of

* the certain bound ‖T‖₂ <= √(‖T‖₁ ‖T‖_∞) (with
  ‖T‖_∞ <= 1 + max_{j,t} Σ_i |P_ji| Σ_s |G_j[t,s] K_j[s]| and ‖T‖₁ alike,
  one more pass over Ĝ; diagonal K_j only, else ``inf``), and
* √(θ/(1 − ε)) with ε from Kuczyński and Woźniakowski's bound for k steps
  from a random start (:func:`kw_epsilon`): it holds except with
  probability :data:`MISS_PROBABILITY` (1e-6) over the start vector; for
  M·N = 2·10⁵ and k = 300, ε = 1.2e-3, i.e. ‖T‖₂ within 0.06 % above the
  lower end.
"""

from __future__ import annotations

import numpy as np

from masilc._batched import matvec, rmatvec
from masilc._threads import blas_threads
from masilc.numerics.radius import Bounds
from masilc.identification.model import LiftedBand

__all__ = ["CHUNK_BYTES", "ROUNDING", "MISS_PROBABILITY", "kw_epsilon", "normal_operator", "norm_bounds", "abs_norm_bound"]

#: Bytes of Ĝ handled per chunk of agents in a product with TᵀT.
CHUNK_BYTES = 1 << 20
#: Relative allowance for rounding in a Lanczos Ritz value (Paige: Ritz values of the
#: finite-precision recurrence stay within the spectrum up to a small multiple of ε‖H‖).
ROUNDING = 1e-12
#: Probability, over the Gaussian start vector, that the upper end of a Lanczos run that
#: used up its products is below ‖T‖₂ (:func:`kw_epsilon`).
MISS_PROBABILITY = 1e-6


def normal_operator(G, K, Ps):
    """``v -> TᵀT v`` on ``(M, N)`` arrays, one pass over Ĝ per product.

    Parameters
    ----------
    G : ndarray (M, N, N) or LiftedBand
    K : ndarray, shape (M, N) or (M, N, N)
    Ps : scipy.sparse CSR matrix, shape (M, M)
    """
    PT = Ps.T.tocsr()
    M = G.shape[0]

    def kmul(x):
        return matvec(K, x)

    def kmul_t(x):
        return rmatvec(K, x)

    if isinstance(G, np.ndarray):
        step = max(1, CHUNK_BYTES // max(1, G[0].nbytes))

        def gpair(c, v):
            w = np.empty_like(v)
            b = np.empty_like(v)
            for j0 in range(0, M, step):
                Gj = G[j0:j0 + step]
                w[j0:j0 + step] = v[j0:j0 + step] - np.matmul(Gj, c[j0:j0 + step, :, None])[:, :, 0]
                b[j0:j0 + step] = np.matmul(w[j0:j0 + step, None, :], Gj)[:, 0, :]
            return w, b
    else:
        def gpair(c, v):
            w = v - G.matvec(c)
            return w, G.rmatvec(w)

    def apply(v):
        w, b = gpair(kmul(Ps @ v), v)
        return w - PT @ kmul_t(b)

    return apply


@blas_threads()
def abs_norm_bound(G, K, Ps) -> float:
    """The certain bound √(‖T‖₁ ‖T‖_∞) of the module doc (``inf`` for dense K_j)."""
    if K.ndim != 2:
        return np.inf
    absK = np.abs(K)
    if isinstance(G, np.ndarray):
        rows = np.empty_like(K)
        cols = np.empty_like(K)
        step = max(1, CHUNK_BYTES // max(1, G[0].nbytes))
        for j0 in range(0, G.shape[0], step):
            A = np.abs(G[j0:j0 + step])
            rows[j0:j0 + step] = np.matmul(A, absK[j0:j0 + step, :, None])[:, :, 0]
            cols[j0:j0 + step] = A.sum(axis=1) * absK[j0:j0 + step]
    else:
        band = abs(G.data)                             # (M, w+1, N): band[j, d, s] = |G_j[s+d, s]|
        absG = LiftedBand(band)
        rows = absG.matvec(absK)
        cols = band.sum(axis=1) * absK
    absP = abs(Ps)
    deg = np.asarray(absP.sum(axis=1)).ravel()             # Σ_i |P_ji|
    inf_norm = 1 + float(np.max(deg[:, None] * rows))
    one_norm = 1 + float(np.max(absP.T @ cols))
    return float(np.sqrt(inf_norm * one_norm))


def norm_bounds(G, K, Ps, *, rtol: float = 1e-8, max_products: int = 300, seed: int = 0,
                stop_above: float | None = None) -> Bounds:
    """Bounds on ‖T‖₂ by Lanczos on TᵀT (see the module doc).

    Parameters
    ----------
    G : ndarray (M, N, N) or LiftedBand
    K : ndarray, shape (M, N) or (M, N, N)
    Ps : scipy.sparse CSR matrix, shape (M, M)
    rtol : float
        Stop once the residual r <= rtol·θ.
    max_products : int
        Cap on products with TᵀT.
    seed : int
        Seed of the Gaussian start vector.
    stop_above : float, optional
        Stop as soon as the lower end exceeds this value (a Ritz value never
        exceeds λ_max(TᵀT), so ‖T‖₂ > stop_above is then certain); the
        interval returned is [lower, √(θ + r)] at that product (method
        ``"lanczos-above"``).  For a yes/no question such as ‖T‖₂ < 1.
    """
    from scipy.linalg import eigh_tridiagonal   # start-up: scipy.linalg is not loaded to read or check a scenario

    M, N = G.shape[0], G.shape[1]
    with blas_threads():   # after the import: the cap covers the BLAS it loads
        H = normal_operator(G, K, Ps)
        v = np.random.default_rng(seed).standard_normal((M, N))
        v /= np.linalg.norm(v)
        v_prev = np.zeros_like(v)
        alpha: list[float] = []
        beta: list[float] = []
        lo = 0.0
        for k in range(1, max(1, max_products) + 1):
            w = H(v)
            alpha.append(float(np.vdot(v, w)))
            w -= alpha[-1] * v
            if beta:
                w -= beta[-1] * v_prev
            b = float(np.linalg.norm(w))
            if k > 1:
                vals, vecs = eigh_tridiagonal(np.array(alpha), np.array(beta), select="i",
                                              select_range=(k - 1, k - 1))
                theta, s_last = float(vals[0]), float(vecs[-1, 0])
            else:
                theta, s_last = alpha[0], 1.0
            res = b * abs(s_last)
            lo = max(lo, theta * (1 - ROUNDING))
            if res <= rtol * abs(theta) or b <= 1e-14 * max(abs(theta), 1e-300):
                return Bounds(float(np.sqrt(max(lo, 0.0))), float(np.sqrt(max(theta + res, lo, 0.0))),
                              "lanczos", k)
            if stop_above is not None and np.sqrt(max(lo, 0.0)) > stop_above:
                return Bounds(float(np.sqrt(lo)), float(np.sqrt(max(theta + res, lo))), "lanczos-above", k)
            beta.append(b)
            v_prev, v = v, w / b
        low = float(np.sqrt(max(lo, 0.0)))
        cap, method = abs_norm_bound(G, K, Ps), "lanczos+abs"
        eps = kw_epsilon(M * N, max_products, MISS_PROBABILITY)
        if eps < 1 and np.sqrt(lo / (1 - eps)) < cap:
            cap, method = float(np.sqrt(lo / (1 - eps))), "lanczos+kw"
        return Bounds(low, max(cap, low), method, max_products)


def kw_epsilon(n: int, k: int, probability: float) -> float:
    """ε with P(θ_k < (1 − ε) λ_max) <= probability after k Lanczos steps from a random start.

    Kuczyński and Woźniakowski (1992), Theorem 4.2: for a positive semidefinite
    matrix of order n the probability is at most 1.648 √n exp(−√ε (2k − 1)).
    """
    if k < 2:
        return np.inf
    return float((np.log(1.648 * np.sqrt(n) / probability) / (2 * k - 1)) ** 2)
