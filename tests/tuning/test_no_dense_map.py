"""recommend/auto and the analysis of a non-causal law build no dense (M·N)² map beyond a size."""

import numpy as np
import pytest

import masilc.analysis.convergence as convergence
import importlib
from masilc import ILCProblem, MultiAgentSystem, identify
from masilc.analysis.convergence import asymptotic_rate_bounds
from masilc.errors import MasilcError
from masilc.laws import NormOptimalLaw
from masilc.tuning import AutoLaw

recommend_module = importlib.import_module("masilc.tuning.recommendation")


@pytest.fixture
def small_limit(monkeypatch):
    """A dense-map limit below Example 1's M·N = 320, and a lifted_error_map that refuses to exceed it."""
    limit = 100
    original = convergence.lifted_error_map

    def guarded(lifted, gains, P):
        rows = np.shape(lifted)[0] * np.shape(lifted)[1]
        assert rows <= limit, f"a dense {rows} x {rows} error map was built"
        return original(lifted, gains, P)

    monkeypatch.setattr(convergence, "DENSE_EIG_LIMIT", limit)
    monkeypatch.setattr(convergence, "PERIODIC_DENSE_LIMIT", limit)
    monkeypatch.setattr(recommend_module, "DENSE_EIG_LIMIT", limit)
    monkeypatch.setattr(convergence, "lifted_error_map", guarded)
    monkeypatch.setattr(recommend_module, "lifted_error_map", guarded)
    return limit


def test_auto_scores_without_dense_maps_beyond_the_limit(ex1, small_limit):
    plant = MultiAgentSystem(ex1.agents, ex1.N)
    problem = ILCProblem(ex1.reference, ex1.topology, ex1.u0)
    ident = identify(plant, ex1.u0)
    state = AutoLaw(iterations=12, tolerance=1e-3).init(problem, ident)
    rec = state.recommendation
    assert rec.chosen is not None and rec.chosen.safe
    # heavy ball's rate needs the dense eigenvalues: no heavy-ball candidate is called safe
    momentum = [f for f in rec.families if f.family == "momentum"]
    assert momentum and all(not c.safe for f in momentum for c in f.candidates)
    # what was chosen is still predicted never to rise above the initial error
    f = rec.chosen.forecast.error_max
    assert f.max() <= f[0] * (1 + 1e-9)


def test_non_causal_rate_beyond_the_limit_is_a_sound_upper_bound(ex1, small_limit):
    plant = MultiAgentSystem(ex1.agents, ex1.N)
    problem = ILCProblem(ex1.reference, ex1.topology, ex1.u0)
    ident = identify(plant, ex1.u0)
    law = NormOptimalLaw(weight=0.1)
    K = law.operator(law.init(problem, ident), 0)
    b = asymptotic_rate_bounds(ident.lifted, K, ex1.topology.P)
    # the truth, computed densely here, independently of the guarded function
    G, P = np.asarray(ident.lifted), ex1.topology.P
    M, N = G.shape[:2]
    T = np.eye(M * N)
    for j in range(M):
        for i in range(M):
            T[j * N:(j + 1) * N, i * N:(i + 1) * N] -= P[j, i] * (G[j] @ K[j])
    true = np.abs(np.linalg.eigvals(T)).max()
    assert b.lower <= true <= b.upper
    assert b.upper <= np.linalg.norm(T, 2) * (1 + 1e-6)


def test_momentum_rate_refuses_a_map_beyond_the_limit(ex1, small_limit):
    G = np.ones((4, 80, 80))
    with pytest.raises(MasilcError, match="exceeds 100"):
        convergence.momentum_rate(np.tril(G), np.ones((4, 80)), ex1.topology.P, 0.5)
