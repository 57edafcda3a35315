"""recommend at scale: one K_j per gain family, and Lanczos that stops once ‖T‖₂ > 1 is certain."""

import importlib

import numpy as np
import scipy.sparse as sp

from masilc import ILCProblem, MultiAgentSystem, identify
from masilc.analysis.normest import norm_bounds
from masilc.laws import PTypeLaw
from masilc.tuning.design_memo import forget
from masilc.tuning.recommendation import recommend

recommend_module = importlib.import_module("masilc.tuning.recommendation")


def _dense_T(G, K, P):
    """T = I − blkdiag(G_j K_j)(P ⊗ I), written out independently of the package."""
    M, N = G.shape[:2]
    T = np.eye(M * N)
    for j in range(M):
        GK = G[j] @ (np.diag(K[j]) if K.ndim == 2 else K[j])
        for i in range(M):
            T[j * N:(j + 1) * N, i * N:(i + 1) * N] -= P[j, i] * GK
    return T


def test_lanczos_stop_above_is_a_certain_lower_bound_and_saves_products():
    rng = np.random.default_rng(3)
    M, N = 6, 30
    G = np.tril(rng.standard_normal((M, N, N))) * 0.3
    K = np.full((M, N), 1.0)
    P = np.eye(M) + 0.2 * np.diag(np.ones(M - 1), -1)
    true = np.linalg.norm(_dense_T(G, K, P), 2)
    assert true > 1.5                                         # a map that is not monotone
    full = norm_bounds(G, K, sp.csr_array(P))
    early = norm_bounds(G, K, sp.csr_array(P), stop_above=1.0)
    assert early.method == "lanczos-above"
    assert 1.0 < early.lower <= true * (1 + 1e-12)
    assert early.iterations < full.iterations
    assert full.lower <= true * (1 + 1e-12) and abs(full.upper - true) <= 1e-6 * true
    # a map with norm below the threshold is never stopped early
    small = norm_bounds(G, K, sp.csr_array(P), stop_above=2 * true)
    assert small.method == "lanczos" and small.iterations == full.iterations


def test_a_gain_family_builds_its_operators_once(ex1, monkeypatch):
    plant = MultiAgentSystem(ex1.agents, ex1.N)
    problem = ILCProblem(ex1.reference, ex1.topology, ex1.u0)
    ident = identify(plant, ex1.u0, lifted="full")
    calls = []
    build = PTypeLaw.build

    def counted(self, problem, part):
        calls.append(self.gain)
        return build(self, problem, part)

    monkeypatch.setattr(PTypeLaw, "build", counted)
    forget()                                                 # no K_j built by an earlier choice on this model
    cached = recommend(problem, ident, iterations=12, tolerance=1e-3, families=("p-type",))
    assert cached.families[0].monotone_limit is not None     # computed when read
    assert len(calls) == 1                                   # grid, refinement and monotone limit
    n_candidates = len(cached.families[0].candidates)
    assert n_candidates > 10

    # the same recommendation with every candidate building its own K_j
    monkeypatch.setattr(recommend_module._Scorer, "init",
                        lambda self, law: law.init(self.problem, self.model, safeguards=self.safeguards))
    calls.clear()
    fresh = recommend(problem, ident, iterations=12, tolerance=1e-3, families=("p-type",))
    assert fresh.families[0].monotone_limit is not None
    assert len(calls) > n_candidates
    a, b = cached.families[0], fresh.families[0]
    assert a.monotone_limit == b.monotone_limit
    assert [c.value for c in a.candidates] == [c.value for c in b.candidates]
    for x, y in zip(a.candidates, b.candidates):
        np.testing.assert_array_equal(x.forecast.error_max, y.forecast.error_max)
    assert cached.chosen.value == fresh.chosen.value
