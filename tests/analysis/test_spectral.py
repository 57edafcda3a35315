"""Sparse/iterative kernels of the lifted error map against dense, hand-built references."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from masilc.analysis import spectral
from masilc.identification.model import LiftedBand


def random_case(rng, M, N, dense_K=False):
    G = np.tril(0.1 * rng.standard_normal((M, N, N)))
    G[:, np.arange(N), np.arange(N)] = rng.uniform(0.5, 1.5, (M, N))
    if dense_K:
        K = np.tril(0.05 * rng.standard_normal((M, N, N)))
        K[:, np.arange(N), np.arange(N)] = 1.0 / G[:, np.arange(N), np.arange(N)]
    else:
        K = 1.0 / G[:, np.arange(N), np.arange(N)] * rng.uniform(0.8, 1.2, (M, N))
    return G, K


def mixed_P(M):
    """A leader-follower graph with a chain, a 3-cycle and a 2-cycle: several strong components."""
    A = np.zeros((M, M))
    for j in range(1, M):
        A[j, j - 1] = 0.4                      # j receives from j-1
    A[2, 4] = 0.3                              # 2 <- 4 closes the cycle 2 -> 3 -> 4 -> 2
    A[M - 2, M - 1] = 0.2                      # a 2-cycle at the end
    s = np.zeros(M)
    s[0] = 0.7
    return np.diag(A.sum(axis=1)) - A + np.diag(s)


def dense_K_matrix(K, N):
    return K if K.ndim == 3 else np.stack([np.diag(k) for k in K])


@pytest.mark.parametrize("dense_K", [False, True])
@pytest.mark.parametrize("iterative", [False, True])
def test_norm2_equals_dense_svd(helpers, monkeypatch, dense_K, iterative):
    rng = np.random.default_rng(1)
    M, N = 7, 9
    G, K = random_case(rng, M, N, dense_K)
    P = mixed_P(M)
    if iterative:
        monkeypatch.setattr(spectral, "DENSE_NORM_LIMIT", 0)
    # hand_error_map takes diagonal gains; build T for dense K by explicit blocks here
    Kd = dense_K_matrix(K, N)
    blk = np.zeros((M * N, M * N))
    for j in range(M):
        blk[j * N:(j + 1) * N, j * N:(j + 1) * N] = G[j] @ Kd[j]
    T = np.eye(M * N) - blk @ np.kron(P, np.eye(N))
    if not dense_K:
        np.testing.assert_allclose(T, helpers.hand_error_map(G, K, P), atol=1e-14)
    expected = np.linalg.norm(T, 2)
    for PP in (P, sp.csr_array(P)):
        b = spectral.norm2_bounds(G, K, PP)
        assert b.lower <= expected * (1 + 1e-12) and expected <= b.upper * (1 + 1e-12)
        assert b.width <= 1e-8 * expected                       # the stated tolerance
        assert spectral.norm2(G, K, PP) == b.upper


def test_norm2_of_a_band_equals_its_dense_form(monkeypatch):
    rng = np.random.default_rng(2)
    M, N = 5, 12
    band = LiftedBand(rng.standard_normal((M, 4, N)))
    K = rng.uniform(0.5, 1.0, (M, N))
    P = mixed_P(M)
    dense = spectral.norm2(band.to_dense(), K, P)
    monkeypatch.setattr(spectral, "DENSE_NORM_LIMIT", 0)
    assert spectral.norm2(band, K, P) == pytest.approx(dense, rel=1e-8)


def reference_rate(d, P):
    return max(np.max(np.abs(np.linalg.eigvals(np.eye(P.shape[0]) - d[:, t][:, None] * P))) for t in range(d.shape[1]))


@pytest.mark.parametrize("sparse_eigs", [False, True])
def test_causal_rate_equals_per_time_eigenvalues(monkeypatch, sparse_eigs):
    rng = np.random.default_rng(3)
    M, N = 8, 15
    P = mixed_P(M)
    d = rng.uniform(0.6, 1.4, (M, N))
    if sparse_eigs:
        monkeypatch.setattr(spectral, "DENSE_EIG_LIMIT", 2)   # the 3-cycle goes to ARPACK
    got = spectral.causal_rate(d, sp.csr_array(P))
    assert got == pytest.approx(reference_rate(d, P), rel=1e-9)


def test_causal_rate_groups_rounding_level_differences():
    rng = np.random.default_rng(4)
    M, N = 6, 40
    P = mixed_P(M)
    d = 1.0 + 1e-15 * rng.standard_normal((M, N))          # exact identification up to rounding
    assert spectral._group_times(d, 1e-12) == [0]
    assert spectral.causal_rate(d, P) == pytest.approx(reference_rate(d, P), rel=1e-12)
    d[:, 17] = 0.5                                            # a genuinely different time is not merged
    assert spectral._group_times(d, 1e-12) == [0, 17]
    assert spectral.causal_rate(d, P) == pytest.approx(reference_rate(d, P), rel=1e-12)


def test_example1_rate_with_true_model_is_spectral_radius(ex1):
    d = spectral.diagonal_products(ex1.G, 1.0 / ex1.iocp)
    assert spectral.causal_rate(d, ex1.P) == pytest.approx(ex1.topology.spectral_radius, rel=1e-12)


def test_strong_components_of_a_chain_are_single_agents():
    M = 6
    A = np.diag(np.full(M - 1, 0.5), -1)
    P = np.diag(A.sum(axis=1)) - A + np.diag([1.0] + [0.0] * (M - 1))
    comps = spectral._components(sp.csr_array(P))
    assert sorted(c.size for c in comps) == [1] * M
    d = np.random.default_rng(5).uniform(0.5, 1.5, (M, 10))
    expected = np.max(np.abs(1.0 - d * np.diag(P)[:, None]))      # triangular: eigenvalues on the diagonal
    assert spectral.causal_rate(d, P) == pytest.approx(expected, rel=1e-14)


def test_analyze_on_a_band_equals_analyze_on_its_dense_form(ex1):
    from masilc import analyze

    rng = np.random.default_rng(6)
    band = LiftedBand(np.stack([np.stack([np.diagonal(G, -d) if d == 0 else np.concatenate([np.diagonal(G, -d), np.zeros(d)])
                                          for d in range(6)]) for G in ex1.G]))
    h = 1.0 / ex1.iocp * rng.uniform(0.9, 1.1, ex1.iocp.shape)
    a, b = analyze(ex1.topology, band, h, warn=False), analyze(ex1.topology, band.to_dense(), h, warn=False)
    assert a.asymptotic_rate == pytest.approx(b.asymptotic_rate, rel=1e-12)
    assert a.monotonic_norm == pytest.approx(b.monotonic_norm, rel=1e-9)


def test_run_with_a_small_memory_budget_analyses_the_band(ex1):
    import masilc

    problem = masilc.ILCProblem(ex1.reference, ex1.topology, u0=ex1.u0)
    plant = masilc.MultiAgentSystem(ex1.agents, ex1.N)
    h = masilc.run(plant, problem, identification=masilc.IdentificationSpec(memory=2 * 8 * ex1.M * ex1.N * 9),
                   options=masilc.RunOptions(iterations=3))   # room for lag 8
    assert isinstance(h.identification.lifted, LiftedBand) and h.identification.lifted.lag == 8
    full = masilc.run(masilc.MultiAgentSystem(ex1.agents, ex1.N), problem,
                      options=masilc.RunOptions(iterations=3))
    # the rate uses the diagonal only: the same; the norm is that of Ĝ without the lags > 8
    assert h.analysis.asymptotic_rate == pytest.approx(full.analysis.asymptotic_rate, rel=1e-12)
    expected = spectral.norm2(h.identification.lifted.to_dense(), 1.0 / h.identification.iocp, ex1.P)
    assert h.analysis.monotonic_norm == pytest.approx(expected, rel=1e-8)
    np.testing.assert_array_equal(h.error_max, full.error_max)
