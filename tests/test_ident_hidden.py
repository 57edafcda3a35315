"""Hidden models: random stable LTV agents on random directed graphs, never tuned on.

Auto (identification ``auto`` and the law ``auto``)
must never let the true error rise above its initial value and must never
need more plant trials than the paper's method (N-step + eq. 3.14) to
reach the tolerance.
"""

import numpy as np
import pytest

from masilc import ILCProblem, LTVAgent, MultiAgentSystem, Topology, run
from masilc.identification.auto import AutoDesign
from masilc.identification.design import NStepDesign
from masilc.laws.base import available_laws, make_law
from masilc.laws.reciprocal import ReciprocalIOCPLaw


def hidden_case(seed: int):
    """M agents with A(t) = A0 + D sin(w t) (ρ(A0) < 0.9), c(t) b(t) away from 0; a random spanning
    tree from one pinned agent plus random extra edges (Assumption 1 holds by construction)."""
    rng = np.random.default_rng(500 + seed)
    M = int(rng.integers(2, 5))
    N = int(rng.integers(12, 30))
    agents = []
    for _ in range(M):
        n = int(rng.integers(1, 4))
        A0 = rng.normal(size=(n, n))
        A0 *= rng.uniform(0.2, 0.9) / max(np.max(np.abs(np.linalg.eigvals(A0))), 1e-9)
        D = rng.normal(scale=0.05, size=(n, n))
        b, c = rng.normal(size=n), rng.normal(size=n)
        if abs(c @ b) < 0.3:
            b = b + (np.sign(c @ b) or 1.0) * 0.5 * c / (c @ c)
        w = rng.uniform(0.5, 2.0)
        agents.append(LTVAgent(lambda t, A0=A0, D=D, w=w: A0 + D * np.sin(w * t), b=b,
                               c=lambda t, c=c, w=w: c * (1 + 0.1 * np.cos(w * t))))
    order = rng.permutation(M)
    adj = np.zeros((M, M))
    pin = np.zeros(M)
    pin[order[0]] = rng.uniform(0.3, 0.8)
    for i, j in enumerate(order[1:], start=1):
        adj[j, order[rng.integers(0, i)]] = rng.uniform(0.2, 0.6)
    extra = (rng.random((M, M)) < 0.2) & ~np.eye(M, dtype=bool) & (adj == 0)
    adj[extra] = rng.uniform(0.05, 0.2, size=int(extra.sum()))
    t = np.arange(1, N + 1)
    ref = np.sin(2 * np.pi * t / N * rng.uniform(0.5, 2.0)) + 0.3 * rng.normal()
    return MultiAgentSystem(agents, N), ILCProblem(ref, Topology.from_adjacency(adj, pin), 0.0)


def trials_to(hist, tol):
    e = hist.true_error_max.max(axis=1)
    first = hist.identification_trials + hist.learning_trials - hist.iterations
    hit = np.flatnonzero(e <= tol)
    return None if not hit.size else int(first + hit[0])


@pytest.mark.parametrize("seed", range(4))
def test_auto_on_hidden_models(seed):
    if "auto" not in available_laws():
        pytest.skip("the law 'auto' is not registered")
    plant, problem = hidden_case(seed)
    K, tol = 120, 1e-3
    paper = run(plant, problem, law=ReciprocalIOCPLaw(), design=NStepDesign(delta=1.0), iterations=K,
                tolerance=tol, analysis=False)
    law = make_law("auto", iterations=K, tolerance=tol)
    auto = run(plant, problem, law=law, design=AutoDesign(delta=1.0), iterations=K, tolerance=tol, analysis=False)
    e = auto.true_error_max.max(axis=1)
    assert np.all(np.isfinite(e)) and e.max() <= e[0] * (1 + 1e-9)          # never above the initial error
    assert auto.identification_trials <= problem.horizon + 1                  # never more than N-step
    tp, ta = trials_to(paper, tol), trials_to(auto, tol)
    if tp is not None:
        assert ta is not None and ta <= tp
