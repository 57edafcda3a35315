"""The analysis of a large non-causal law runs its Lanczos estimate of ‖T‖₂ once, not twice.

Beyond DENSE_EIG_LIMIT rows the asymptotic rate of a non-causal T is bounded
by ‖T‖₂ (ρ(T) <= ‖T‖₂); analyze() already computes that interval for
monotonicity and hands it to the rate.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import block_diag

import masilc.analysis.convergence as convergence
import masilc.analysis.normest as normest
import masilc.analysis.spectral as spectral
from masilc import ILCProblem, MultiAgentSystem, identify
from masilc.laws import NormOptimalLaw


def test_one_lanczos_run_serves_the_norm_and_the_rate(ex1, monkeypatch):
    monkeypatch.setattr(convergence, "DENSE_EIG_LIMIT", 100)    # Example 1: M·N = 320 rows
    monkeypatch.setattr(convergence, "DENSE_MAP_LIMIT", 100)
    calls = []
    original = normest.norm_bounds

    def counted(*args, **kwargs):
        calls.append(1)
        return original(*args, **kwargs)

    monkeypatch.setattr(spectral, "norm_bounds", counted)    # the name spectral calls it by
    problem = ILCProblem(ex1.reference, ex1.topology, ex1.u0)
    ident = identify(MultiAgentSystem(ex1.agents, ex1.N), ex1.u0)
    law = NormOptimalLaw(weight=0.1)
    K = law.operator(law.init(problem, ident), 0)
    a = convergence.analyze(ex1.topology, ident.lifted, K, warn=False)
    assert len(calls) == 1
    alone = convergence.asymptotic_rate_bounds(ident.lifted, K, ex1.topology.P)
    assert len(calls) == 2
    assert np.isclose(a.asymptotic_rate, alone.upper, rtol=1e-9) and a.bounds["asymptotic_rate"][0] == 0.0
    # the bound is sound: T = I - blkdiag(G_j K_j)(P kron I_N) (eq. 3.21), built densely here
    G, P = np.asarray(ident.lifted), ex1.topology.P
    N = G.shape[1]
    T = np.eye(P.shape[0] * N) - block_diag(*(G @ K)) @ np.kron(P, np.eye(N))
    assert np.abs(np.linalg.eigvals(T)).max() <= a.asymptotic_rate
    lo, up = a.bounds["monotonic_norm"]
    assert lo <= np.linalg.norm(T, 2) <= up == a.monotonic_norm
