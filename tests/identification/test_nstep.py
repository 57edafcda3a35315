"""Noise-free N-step identification (Theorem 1, eqs. 3.2-3.11) is exact."""

import numpy as np
import pytest

from masilc import LTVAgent, MasilcError, MultiAgentSystem, identify, plan_identification, estimate_iocp


def _rel(a, b):
    return np.max(np.abs(a - b)) / np.max(np.abs(b))


# ---------------------------------------------------------------- Example 1

@pytest.mark.parametrize("delta_kind", ["scalar", "per_time", "per_agent"])
def test_example1_iocp_and_lifted_exact(ex1, ex1_plant, delta_kind):
    M, N = ex1.M, ex1.N
    rng = np.random.default_rng(11)
    delta = {"scalar": 1.0,
             "per_time": rng.uniform(0.5, 3.0, N),
             "per_agent": rng.uniform(0.5, 3.0, (M, N))}[delta_kind]
    res = identify(ex1_plant, ex1.u0, delta=delta)
    # the IOCPs c_j(t+1) b_j(t), computed from the paper's matrices in conftest
    want = ex1.iocp
    assert res.iocp.shape == (M, N)
    np.testing.assert_allclose(res.iocp, want, rtol=1e-12, atol=0)
    # agent 1 at t = 0: c_1(1) b(0) = 0.009 (84 + 30 e^{-2}), straight from eq. 5.1
    assert res.iocp[0, 0] == pytest.approx(0.009 * (84 + 30 * np.exp(-2.0)), rel=1e-12)
    # identified lifted Ĝ_j equals G_j of eq. 3.1 built from products of A's
    for j in range(M):
        G = ex1.G[j]
        np.testing.assert_allclose(res.lifted[j], G, rtol=1e-9, atol=1e-12 * np.abs(G).max())
    assert res.variance is None
    assert res.trials == N + 1
    expected_delta = np.broadcast_to(np.asarray(delta, float), (M, N))
    np.testing.assert_array_equal(res.delta, expected_delta)


def test_example1_nonzero_x0_still_exact(ex1, helpers):
    """Assumption 3 with x0 != 0: the free response cancels in the differences."""
    x0s = [np.array([1.0, -2.0, 0.5]), np.array([0.3, 0.0, -1.0]),
           np.array([-0.7, 0.4, 2.0]), np.array([2.0, 1.0, 1.0])]
    agents = [LTVAgent(A=helpers.ex1_A, b=[0, 0, 0.009], c=(lambda t, j=j: helpers.ex1_c(j, t)), x0=x0)
              for j, x0 in enumerate(x0s)]
    plant = MultiAgentSystem(agents, ex1.N)
    # the free response is really there (otherwise the test would prove nothing)
    free = plant.noise_free_outputs(np.zeros((ex1.M, ex1.N)))
    assert np.abs(free).max() > 1.0
    res = identify(plant, u0=np.linspace(-0.2, 0.3, ex1.N), delta=2.0)
    np.testing.assert_allclose(res.iocp, ex1.iocp, rtol=1e-11, atol=0)
    for j in range(ex1.M):
        G = ex1.G[j]
        np.testing.assert_allclose(res.lifted[j], G, rtol=1e-8, atol=1e-11 * np.abs(G).max())


# ------------------------------------------------------ heterogeneous system

N_HET = 12


def _random_stable(rng, n, scale=0.9):
    X = rng.normal(size=(n, n))
    return scale * X / np.linalg.norm(X, 2)


@pytest.fixture(scope="module")
def hetero(helpers):
    """Agents with n = 1, 2, 4 and 3; A, b, c time-varying, as stacks and callables.

    Returns the agents and, independently, the stacked matrices (A(t), b(t) for
    t = 0..N-1, c(t) for t = 1..N) written from each spec by hand.
    """
    rng = np.random.default_rng(2024)
    N = N_HET
    agents, refs, x0s = [], [], []
    # n = 1: A stacked (N, 1, 1), b callable, c stacked (N, 1) (row i is c(i+1))
    A1 = rng.uniform(-0.9, 0.9, (N, 1, 1))
    b1 = lambda t: [1.0 + 0.5 * np.sin(t)]
    c1 = rng.uniform(0.5, 1.5, (N, 1))
    agents.append(LTVAgent(A=A1, b=b1, c=c1, x0=[0.7]))
    refs.append((lambda t: A1[t], b1, lambda t: c1[t - 1]))
    # n = 2: all callables
    A2a, A2b = _random_stable(rng, 2, 0.6), _random_stable(rng, 2, 0.3)
    c2a = np.array([1.0, 0.5])
    b2a, b2b = np.array([0.8, 0.4]), rng.normal(size=2)
    A2 = lambda t: A2a + A2b * np.cos(0.7 * t)
    b2 = lambda t: b2a + 0.1 * np.sin(t) * b2b
    c2 = lambda t: c2a * (1.0 + 0.2 * np.cos(t))
    agents.append(LTVAgent(A=A2, b=b2, c=c2, x0=[-1.0, 0.5]))
    refs.append((A2, b2, c2))
    # n = 4: all stacked
    A4 = np.array([_random_stable(rng, 4, 0.95) for _ in range(N)])
    b4 = rng.normal(size=(N, 4))
    c4 = rng.normal(size=(N, 4))
    x04 = rng.normal(size=4)
    agents.append(LTVAgent(A=A4, b=b4, c=c4, x0=x04))
    refs.append((lambda t: A4[t], lambda t: b4[t], lambda t: c4[t - 1]))
    # n = 3: constant A, stacked b, callable c (mixed)
    A3 = _random_stable(rng, 3, 0.8)
    b3 = rng.normal(size=(N, 3))
    c3 = lambda t: np.array([1.0, -0.5, 0.25]) + 0.1 * t
    agents.append(LTVAgent(A=A3, b=b3, c=c3))
    refs.append((lambda t: A3, lambda t: b3[t], c3))
    mats = [helpers.stack_matrices(*r, N) for r in refs]
    x0s = [np.array([0.7]), np.array([-1.0, 0.5]), x04, np.zeros(3)]
    return agents, mats, x0s


def test_hetero_state_sizes(hetero):
    agents, mats, _ = hetero
    assert [a.state_size for a in agents] == [1, 2, 4, 3]
    for a, (A, b, c) in zip(agents, mats):
        A_, b_, c_ = a.matrices(N_HET)
        np.testing.assert_array_equal(A_, A)
        np.testing.assert_array_equal(b_, b)
        np.testing.assert_array_equal(c_, c)


@pytest.mark.parametrize("delta_kind", ["scalar", "per_time", "per_agent"])
def test_hetero_identification_exact(hetero, helpers, delta_kind):
    agents, mats, _ = hetero
    M, N = len(agents), N_HET
    rng = np.random.default_rng(5)
    delta = {"scalar": 0.5, "per_time": rng.uniform(0.2, 4.0, N),
             "per_agent": rng.uniform(0.2, 4.0, (M, N))}[delta_kind]
    plant = MultiAgentSystem(agents, N)
    u0 = rng.normal(size=(M, N))
    res = identify(plant, u0, delta=delta)
    for j, (A, b, c) in enumerate(mats):
        g_true = np.array([c[t] @ b[t] for t in range(N)])
        assert np.all(np.abs(g_true) > 1e-3)
        np.testing.assert_allclose(res.iocp[j], g_true, rtol=1e-11, atol=0)
        G = helpers.lifted_by_products(A, b, c)
        np.testing.assert_allclose(res.lifted[j], G, rtol=1e-9, atol=1e-11 * np.abs(G).max())


def test_plan_inputs_follow_the_paper_steps():
    """Step 0 applies u0; step t+1 applies u0 + δ_t e_t (eqs. 3.2-3.10, 4.3-4.13)."""
    M, N, Q = 3, 5, 2
    rng = np.random.default_rng(0)
    u0 = rng.normal(size=(M, N))
    delta = rng.uniform(1, 2, (M, N))
    plan = plan_identification(u0, delta, Q)
    U = plan.inputs()
    assert U.shape == (Q * (N + 1), M, N)
    assert plan.n_trials == Q * (N + 1)
    for q in range(Q):
        np.testing.assert_array_equal(U[q * (N + 1)], u0)
        for t in range(N):
            want = u0.copy()
            for j in range(M):
                want[j, t] += delta[j, t]
            np.testing.assert_array_equal(U[q * (N + 1) + 1 + t], want)


def test_estimate_iocp_is_remark4_written_out():
    """ĝ = (1/Q) Σ_q (y^q_t(t+1) - y^q_0(t+1)) / δ_t on arbitrary measured data."""
    M, N, Q = 2, 4, 3
    rng = np.random.default_rng(3)
    delta = rng.uniform(1, 2, (M, N))
    plan = plan_identification(np.zeros((M, N)), delta, Q)
    Y = rng.normal(size=(Q * (N + 1), M, N))
    # make sure every diagonal difference is far from 0 with a consistent sign
    for q in range(Q):
        for t in range(N):
            Y[q * (N + 1) + 1 + t, :, t] = Y[q * (N + 1), :, t] + 10.0 + rng.uniform(0, 1, M)
    res = estimate_iocp(plan, Y)
    exp = np.empty((Q, M, N))
    G = np.zeros((M, N, N))
    for q in range(Q):
        base = Y[q * (N + 1)]
        for t in range(N):
            for j in range(M):
                exp[q, j, t] = (Y[q * (N + 1) + 1 + t, j, t] - base[j, t]) / delta[j, t]
                for i in range(t, N):
                    G[j, i, t] += (Y[q * (N + 1) + 1 + t, j, i] - base[j, i]) / delta[j, t] / Q
    np.testing.assert_allclose(res.experiments, exp, rtol=1e-13)
    np.testing.assert_allclose(res.iocp, exp.mean(axis=0), rtol=1e-13)
    var = ((exp - exp.mean(axis=0)) ** 2).sum(axis=0) / (Q - 1)
    np.testing.assert_allclose(res.variance, var, rtol=1e-12)
    np.testing.assert_allclose(res.standard_error, np.sqrt(var / Q), rtol=1e-12)
    np.testing.assert_allclose(res.lifted, G, rtol=1e-12, atol=1e-14)
    np.testing.assert_array_equal(res.base_outputs, Y.reshape(Q, N + 1, M, N)[:, 0])


def test_identify_uses_exactly_q_times_n_plus_1_trials(ex1):
    from masilc import TrialFunctionPlant

    sim = MultiAgentSystem(ex1.agents, ex1.N)
    count = [0]

    def trial(u):
        count[0] += 1
        return sim.run_trials(u[None])[0]

    plant = TrialFunctionPlant(trial, ex1.M, ex1.N)
    res = identify(plant, ex1.u0, delta=1.0, repeats=3)
    assert count[0] == 3 * (ex1.N + 1) == res.trials
    np.testing.assert_allclose(res.iocp, ex1.iocp, rtol=1e-11)


def test_scalar_state_agent_with_stacked_b(helpers):
    """Regression: a stacked b of shape (N, 1) for n = 1 was read as a constant of length N."""
    N = 6
    b = np.linspace(1.0, 2.0, N)[:, None]  # (N, n) with n = 1, the documented stacked form
    agent = LTVAgent(A=[[0.5]], b=b, c=[2.0])
    assert agent.state_size == 1
    np.testing.assert_allclose(agent.iocp(N), 2.0 * b[:, 0])
    A = np.full((N, 1, 1), 0.5)
    c = np.full((N, 1), 2.0)
    np.testing.assert_allclose(agent.lifted(N), helpers.lifted_by_products(A, b, c))
    # and it identifies exactly inside a heterogeneous system
    other = LTVAgent(A=np.eye(2) * 0.5, b=[1.0, 0.0], c=[1.0, 1.0])
    res = identify(MultiAgentSystem([agent, other], N), 0.2, delta=0.7)
    np.testing.assert_allclose(res.iocp[0], 2.0 * b[:, 0], rtol=1e-12)
    np.testing.assert_allclose(res.lifted[0], helpers.lifted_by_products(A, b, c), rtol=1e-10, atol=1e-13)


def test_trial_input_matches_the_batch_of_inputs():
    from masilc import plan_identification

    rng = np.random.default_rng(0)
    plan = plan_identification(rng.normal(size=(3, 6)), rng.uniform(1, 2, size=(3, 6)), repeats=2)
    batch = plan.inputs()
    assert batch.shape == (plan.n_trials, 3, 6)
    for i in range(plan.n_trials):
        np.testing.assert_array_equal(plan.trial_input(i), batch[i])
    with pytest.raises(MasilcError, match=r"trial index: expected 0..13, got 14"):
        plan.trial_input(14)
