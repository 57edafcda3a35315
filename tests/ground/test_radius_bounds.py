"""Certain intervals on spectral radii and norms of sparse matrices (numerics/radius.py).

References are independent of the module: dense eigenvalue and SVD
routines at small sizes, and, for the ring graph, the root of its
characteristic equation derived in closed form below.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from masilc import Topology, analyze
from masilc.analysis.convergence import asymptotic_rate
from masilc.analysis import spectral
from masilc.numerics import radius

DENSE_RTOL = 1e-11   # dense eigenvalues of non-normal matrices carry rounding of this order


def ring_topology(M, w=0.5, s0=0.5):
    """Agent j receives from j-1 with weight w; agent 0 is pinned with s0."""
    j = np.arange(M)
    adj = sp.csr_array((np.full(M, w), (j, (j - 1) % M)), shape=(M, M))
    pin = np.zeros(M)
    pin[0] = s0
    return Topology.from_adjacency(adj, pin)


def ring_root(M):
    """ρ(I − P) of ring_topology(M) from its characteristic equation.

    I − P has 0.5 on the diagonal except 0 at agent 0 and 0.5 on the cyclic
    subdiagonal.  An eigenvector x_j = q^j x_0 with q = 0.5/(λ − 0.5) solves
    rows 1..M-1; row 0 gives 0.5 q^(M−1) = λ.  The Perron root is the real
    root in (0.5, 1): bisection on (M−1)·log q − log(2λ).
    """
    def f(lam):
        return (M - 1) * np.log(0.5 / (lam - 0.5)) - np.log(2 * lam)

    lo, hi = 0.5 + 1e-15, 1.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if f(mid) > 0 else (lo, mid)
    return 0.5 * (lo + hi)


def random_matrix(rng, m, kind):
    A = sp.random_array((m, m), density=rng.uniform(0.05, 0.3), rng=rng).toarray()
    if kind == "chain":                               # non-normal, nearly defective: a Jordan-like chain
        A = np.diag(np.full(m - 1, 1.0), -1) + 1e-6 * A
        A[0, -1] = 1e-3
        A += 0.3 * np.eye(m)
    elif kind == "metzler":
        A -= np.diag(rng.uniform(0, 2, m) * (rng.random(m) < 0.5))
    elif kind == "signed":
        A *= np.sign(rng.standard_normal((m, m)))
    return A


def dense_radius(A):
    return float(np.max(np.abs(np.linalg.eigvals(A))))


@pytest.mark.parametrize("kind", ["nonnegative", "chain", "metzler", "signed"])
def test_bounds_bracket_the_dense_spectral_radius(kind):
    rng = np.random.default_rng(11)
    for _ in range(40):
        m = int(rng.integers(2, 40))
        A = random_matrix(rng, m, kind)
        truth = dense_radius(A)
        b = radius.radius_bounds(sp.csr_array(A), dense_limit=0)     # no dense shortcut: the sparse methods
        assert b.lower <= truth * (1 + DENSE_RTOL) + 1e-300
        assert truth <= b.upper * (1 + DENSE_RTOL) + 1e-300
        if kind in ("nonnegative", "chain"):                      # certain and tight for A >= 0
            assert b.width <= 1e-10 * max(truth, 1e-300)


def test_ring_of_ten_thousand_agents_brackets_its_characteristic_root():
    M = 10_000
    topo = ring_topology(M)
    root = ring_root(M)
    b = topo.spectral_radius_bounds()
    assert b.lower <= root <= b.upper
    assert b.width <= 1e-12
    assert topo.spectral_radius == b.upper
    assert 1 - root == pytest.approx(np.log(2) / (2 * M), rel=1e-3)   # the leak through agent 0
    # the causal rate with exact identification (d = 1) is the same root
    c = spectral.causal_rate_bounds(np.ones((M, 30)), topo.P_sparse)
    assert c.lower <= root <= c.upper and c.width <= 1e-12


def test_ring_norm_brackets_the_dense_norm():
    M = 400
    topo = ring_topology(M)
    B = np.eye(M) - topo.P
    b = radius.norm2_bounds(sp.csr_array(B))
    truth = np.linalg.norm(B, 2)
    assert b.lower <= truth * (1 + DENSE_RTOL) and truth <= b.upper * (1 + DENSE_RTOL)
    assert b.width <= 1e-11
    assert topo.rho == b.upper


@pytest.mark.parametrize("signed", [False, True])
def test_norm2_bounds_bracket_the_dense_norm(monkeypatch, signed):
    monkeypatch.setattr(radius, "DENSE_LIMIT", 0)
    rng = np.random.default_rng(12)
    for _ in range(20):
        m = int(rng.integers(2, 40))
        B = random_matrix(rng, m, "signed" if signed else "nonnegative")
        truth = np.linalg.norm(B, 2)
        b = radius.norm2_bounds(sp.csr_array(B))
        assert b.lower <= truth * (1 + DENSE_RTOL) and truth <= b.upper * (1 + DENSE_RTOL)
        if not signed:
            assert b.width <= 1e-10 * truth


def test_interval_shrinks_as_iterations_grow():
    topo = ring_topology(300)
    A = sp.eye_array(300) - topo.P_sparse
    root = ring_root(300)
    widths = []
    for steps in (1, 10, 100, 1000):
        b, _ = radius.perron_bounds(A, power_steps=steps, noda_steps=0, rtol=0.0)
        assert b.lower <= root <= b.upper
        widths.append(b.width)
    assert all(w1 >= w2 for w1, w2 in zip(widths, widths[1:])) and widths[-1] < widths[0]
    b, _ = radius.perron_bounds(A, power_steps=1, noda_steps=10)   # Noda's phase closes it
    assert b.lower <= root <= b.upper and b.width <= 1e-12


def test_without_the_factorisation_the_interval_stays_wide_and_certain(monkeypatch):
    topo = ring_topology(2000)
    root = ring_root(2000)
    monkeypatch.setattr(radius, "LU_ENTRIES", 0)
    monkeypatch.setattr(radius, "POWER_STEPS_NO_LU", 50)
    b = topo.spectral_radius_bounds()
    assert b.lower <= root <= b.upper
    assert b.width > 1e-6                 # power iteration stalls on the ring: the interval says so


def test_decisions_use_the_upper_end(monkeypatch):
    """With the iterations capped the interval straddles 1: convergence is not claimed."""
    M, N = 2000, 3
    topo = ring_topology(M)
    G = np.broadcast_to(np.eye(N), (M, N, N)).copy()
    h = np.ones((M, N))
    assert asymptotic_rate(G, h, topo.P_sparse) < 1        # rate = ring_root(M) < 1, tight
    monkeypatch.setattr(radius, "LU_ENTRIES", 0)
    monkeypatch.setattr(radius, "POWER_STEPS_NO_LU", 5)
    b = spectral.causal_rate_bounds(h, topo.P_sparse)
    assert b.lower < 1 < b.upper
    assert asymptotic_rate(G, h, topo.P_sparse) == b.upper
    a = analyze(topo, G, h, warn=False)
    assert a.asymptotic_rate == b.upper and not a.converges
    assert a.bounds["asymptotic_rate"] == (b.lower, b.upper)
    assert any("only known to lie in" in w and "rho(T)" in w for w in a.warnings)


def reference_rate(d, P):
    return max(dense_radius(np.eye(P.shape[0]) - d[:, t][:, None] * P) for t in range(d.shape[1]))


@pytest.mark.parametrize("noise", [0.0, 1e-3, 0.3])
def test_causal_rate_bounds_bracket_per_time_eigenvalues(monkeypatch, noise):
    """Rings and random directed graphs, d = 1 + noise (negative diagonals at the pinned agent)."""
    monkeypatch.setattr(spectral, "DENSE_EIG_LIMIT", 0)      # signed blocks take the sparse bounds
    rng = np.random.default_rng(13)
    for case in range(6):
        M, N = int(rng.integers(5, 30)), 12
        if case % 2:
            P = ring_topology(M).P
        else:
            adj = sp.random_array((M, M), density=0.2, rng=rng).toarray()
            np.fill_diagonal(adj, 0)
            s = np.zeros(M)
            s[0] = 0.5
            P = Topology.from_adjacency(adj, s, check_reachable=False).P
        d = 1 + noise * rng.standard_normal((M, N))
        truth = reference_rate(d, P)
        b = spectral.causal_rate_bounds(d, sp.csr_array(P))
        assert b.lower <= truth * (1 + DENSE_RTOL) and truth <= b.upper * (1 + DENSE_RTOL)
        if noise == 0.0 and case % 2:       # the ring's blocks are nonnegative: tight
            assert b.width <= 1e-10 * truth


def test_noisy_ring_of_ten_thousand_agents_finishes():
    M, N = 10_000, 8
    topo = ring_topology(M)
    d = 1 + 1e-3 * np.random.default_rng(14).standard_normal((M, N))
    b = spectral.causal_rate_bounds(d, topo.P_sparse)
    # every time's matrix is within 1e-3 of the exact one: its root moves by far less than that
    assert b.lower <= b.upper < 1
    assert abs(b.lower - ring_root(M)) < 1e-5 and b.width < 1e-5


def test_bad_input_is_named():
    from masilc.errors import MasilcError

    with pytest.raises(MasilcError, match="square"):
        radius.radius_bounds(np.ones((2, 3)))
    with pytest.raises(MasilcError, match="nonnegative"):
        radius.perron_bounds(-np.ones((2, 2)))
