"""‖T‖₂ by Lanczos on TᵀT (analysis/normest.py) against T built by hand, densely."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from masilc.analysis import normest
from masilc.identification.model import LiftedBand


def ring_P(M, w=0.5, s0=0.5):
    P = np.diag(np.full(M, w)) - w * np.roll(np.eye(M), -1, axis=1)   # row j: -w at column j-1
    P[0, 0] += s0
    return P


def random_G(rng, M, N):
    G = np.tril(0.3 * rng.standard_normal((M, N, N)))
    G[:, np.arange(N), np.arange(N)] = rng.uniform(0.5, 1.5, (M, N))
    return G


def dense_T(G, K, P):
    """T = I − blkdiag(G_j K_j)(P ⊗ I), block by block."""
    M, N = G.shape[0], G.shape[1]
    Kd = K if K.ndim == 3 else np.stack([np.diag(k) for k in K])
    T = np.eye(M * N)
    for j in range(M):
        for i in range(M):
            T[j * N:(j + 1) * N, i * N:(i + 1) * N] -= P[j, i] * (G[j] @ Kd[j])
    return T


@pytest.mark.parametrize("form", ["dense", "band", "dense_K"])
def test_one_pass_product_is_TtT(form):
    rng = np.random.default_rng(21)
    M, N = 6, 7
    G = random_G(rng, M, N)
    K = rng.uniform(0.5, 1.5, (M, N)) if form != "dense_K" else np.tril(rng.standard_normal((M, N, N)))
    P = ring_P(M)
    op_G = G
    if form == "band":
        data = np.zeros((M, 3, N))
        for d in range(3):
            data[:, d, :N - d] = np.diagonal(G, -d, axis1=1, axis2=2)
        op_G = LiftedBand(data)
        G = op_G.to_dense()
    T = dense_T(G, K, P)
    H = normest.normal_operator(op_G, K, sp.csr_array(P))
    V = rng.standard_normal((M, N))
    np.testing.assert_allclose(H(V).ravel(), T.T @ (T @ V.ravel()), rtol=1e-12, atol=1e-12)


def test_chunks_of_agents_give_the_same_product(monkeypatch):
    rng = np.random.default_rng(22)
    M, N = 9, 5
    G, K, P = random_G(rng, M, N), rng.uniform(0.5, 1.5, (M, N)), sp.csr_array(ring_P(M))
    V = rng.standard_normal((M, N))
    whole = normest.normal_operator(G, K, P)(V)
    monkeypatch.setattr(normest, "CHUNK_BYTES", 1)          # one agent per chunk
    np.testing.assert_array_equal(normest.normal_operator(G, K, P)(V), whole)


def test_norm_bounds_bracket_the_dense_norm():
    rng = np.random.default_rng(23)
    for case in range(8):
        M, N = int(rng.integers(3, 12)), int(rng.integers(3, 12))
        G, K = random_G(rng, M, N), rng.uniform(0.3, 1.5, (M, N))
        P = ring_P(M) if case % 2 else ring_P(M) + np.diag(rng.uniform(0, 0.5, M))
        truth = np.linalg.norm(dense_T(G, K, P), 2)
        b = normest.norm_bounds(G, K, sp.csr_array(P), rtol=1e-10, max_products=2000)
        assert b.lower <= truth * (1 + 1e-12) and truth <= b.upper * (1 + 1e-12)
        assert b.width <= 1e-10 * truth
        assert b.method == "lanczos"


def test_interval_shrinks_with_products_and_the_cap_is_certain():
    rng = np.random.default_rng(24)
    M, N = 30, 20
    G, K, P = random_G(rng, M, N), rng.uniform(0.3, 1.5, (M, N)), ring_P(M)
    T = dense_T(G, K, P)
    truth = np.linalg.norm(T, 2)
    lowers = []
    for cap in (1, 3, 6):
        b = normest.norm_bounds(G, K, sp.csr_array(P), rtol=1e-14, max_products=cap)
        assert b.method.startswith("lanczos+") and b.lower <= truth <= b.upper
        lowers.append(b.lower)
    assert lowers[0] <= lowers[1] <= lowers[2] < truth

    # the cap is √(‖T‖₁‖T‖∞) relaxed by the triangle inequality: above the dense figure
    dense_cap = np.sqrt(np.abs(T).sum(axis=0).max() * np.abs(T).sum(axis=1).max())
    assert normest.abs_norm_bound(G, K, sp.csr_array(P)) >= dense_cap * (1 - 1e-12) >= truth


def test_a_large_ring_finishes_with_a_stated_interval():
    """M·N = 2·10⁵ on a ring whose ‖T‖₂ sits among clustered singular values."""
    M, N = 10_000, 20
    band = np.zeros((M, 2, N))
    band[:, 0] = 1.0
    band[:, 1, :N - 1] = 0.2
    G = LiftedBand(band)
    K = np.ones((M, N))
    j = np.arange(M)
    P = sp.csr_array((np.r_[np.full(M, 0.5), np.full(M, -0.5)], (np.r_[j, j], np.r_[j, (j - 1) % M])), shape=(M, M))
    P = P + sp.csr_array(([0.5], ([0], [0])), shape=(M, M))
    Pc = P.tocsr()
    b = normest.norm_bounds(G, K, Pc, rtol=1e-8, max_products=60)
    assert b.iterations <= 60 and b.lower <= b.upper <= normest.abs_norm_bound(G, K, Pc)
    # the clustered top is not resolved in 60 products: the upper end is the stated probabilistic one
    eps = normest.kw_epsilon(M * N, 60, normest.MISS_PROBABILITY)
    assert b.method == "lanczos+kw" and b.upper == pytest.approx(b.lower / np.sqrt(1 - eps), rel=1e-11)
    # ‖T‖₂ >= ‖T x‖/‖x‖ for any x, with T x = x − G (K (P x)) applied directly
    rng = np.random.default_rng(25)
    for x in (np.ones((M, N)), rng.standard_normal((M, N)), np.cos(np.arange(M))[:, None] * np.ones(N)):
        Tx = x - G.matvec(K * (Pc @ x))
        assert b.lower >= np.linalg.norm(Tx) / np.linalg.norm(x) * (1 - 1e-9)


def test_kuczynski_wozniakowski_epsilon():
    """ε solves 1.648 √n exp(−√ε (2k − 1)) = probability."""
    n, k, p = 200_000, 300, 1e-6
    eps = normest.kw_epsilon(n, k, p)
    assert 1.648 * np.sqrt(n) * np.exp(-np.sqrt(eps) * (2 * k - 1)) == pytest.approx(p, rel=1e-12)
    assert eps == pytest.approx(1.16e-3, rel=0.01)
    assert normest.kw_epsilon(n, 2 * k, p) < eps
