"""The box-constrained QP against scipy's bounded-variable least squares and the KKT conditions."""

import numpy as np
import pytest
from scipy.optimize import lsq_linear

from masilc.numerics.boxqp import BoxQPNotConverged, box_qp


def _problem(rng, n, m):
    A = rng.standard_normal((m, n))
    r = 0.05
    H = A.T @ A + r * np.eye(n)
    target = 3.0 * rng.standard_normal(m)
    b = A.T @ target
    lo = -rng.uniform(0.05, 1.0, n)
    hi = rng.uniform(0.05, 1.0, n)
    stacked = np.vstack([A, np.sqrt(r) * np.eye(n)])
    return H, b, lo, hi, stacked, np.concatenate([target, np.zeros(n)])


@pytest.mark.parametrize("primal_dual", [True, False])
@pytest.mark.parametrize("seed", range(6))
def test_equals_bounded_least_squares(seed, primal_dual):
    rng = np.random.default_rng(seed)
    n = 5 + 7 * seed
    H, b, lo, hi, A, t = _problem(rng, n, n + 3)
    x = box_qp(H, b, lo, hi, inverse=np.linalg.inv(H) if seed % 2 else None, primal_dual=primal_dual)
    ref = lsq_linear(A, t, bounds=(lo, hi), method="bvls", tol=1e-14, lsq_solver="exact").x
    assert np.any((x <= lo) | (x >= hi)), "the test needs active bounds"
    np.testing.assert_allclose(x, ref, atol=1e-9)
    # KKT: zero gradient on the free variables, the right sign at each bound
    g = H @ x - b
    free = (x > lo) & (x < hi)
    assert np.all(np.abs(g[free]) <= 1e-8 * np.abs(b).max())
    assert np.all(g[x <= lo] >= -1e-8) and np.all(g[x >= hi] <= 1e-8)


def test_inside_the_box_is_the_unconstrained_minimiser():
    rng = np.random.default_rng(9)
    H, b, _, _, _, _ = _problem(rng, 6, 9)
    x0 = np.linalg.solve(H, b)
    x = box_qp(H, b, x0 - 1.0, x0 + 1.0)
    np.testing.assert_allclose(x, x0, rtol=1e-12)


def test_cap_is_reported():
    rng = np.random.default_rng(3)
    H, b, lo, hi, _, _ = _problem(rng, 20, 25)
    with pytest.raises(BoxQPNotConverged, match="active-set iterations"):
        box_qp(H, b, lo, hi, max_iter=0, primal_dual=False)


def test_constrained_law_step_equals_bounded_least_squares():
    """The projected norm-optimal update of every agent is the bounded least squares of the law's definition."""
    from types import SimpleNamespace

    from masilc import ILCProblem, Topology
    from masilc.laws import ConstrainedLaw, NormOptimalLaw

    rng = np.random.default_rng(4)
    M, N, U, r = 3, 12, 0.4, 1e-3
    G = np.tril(rng.standard_normal((M, N, N))) + 2.0 * np.eye(N)
    topo = Topology(np.array([[1.0, -1.0, 0], [-1.0, 2.0, -1.0], [0, -1.0, 1.0]]), np.array([0.5, 0, 0]))
    problem = ILCProblem(np.sin(np.arange(1, N + 1) / 2.0), topo, 0.1)
    model = SimpleNamespace(lifted=G, iocp=G[:, np.arange(N), np.arange(N)])
    law = ConstrainedLaw(base=NormOptimalLaw(weight=r), limit=U)
    state = law.init(problem, model)
    u = np.full((M, N), 0.1)
    xi = 5.0 * rng.standard_normal((M, N))
    u_next, _ = law.step(state, 0, u, np.zeros((M, N)), xi)
    for j in range(M):
        A = np.vstack([G[j], np.sqrt(r) * np.eye(N)])
        ref = lsq_linear(A, np.concatenate([xi[j], np.zeros(N)]), bounds=(-U - u[j], U - u[j]), method="bvls",
                         tol=1e-14, lsq_solver="exact").x
        np.testing.assert_allclose(u_next[j], u[j] + ref, atol=1e-9)
    assert np.any(np.isclose(np.abs(u_next), U)), "the test needs active bounds"
