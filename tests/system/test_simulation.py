"""The simulator and the lifted matrix against independent computations (eqs. 2.1, 3.1, 5.9-5.10)."""

import numpy as np
import pytest

from masilc import GaussianNoise, LTVAgent, MultiAgentSystem

N = 15


@pytest.fixture(scope="module")
def mixed(helpers):
    """Four agents of state sizes 3, 1, 2, 3 (two groups of n = 3, order mixed), x0 != 0."""
    rng = np.random.default_rng(7)
    specs = []
    for n in (3, 1, 2, 3):
        A = np.array([0.9 * X / np.linalg.norm(X, 2) for X in rng.normal(size=(N, n, n))])
        b = rng.normal(size=(N, n))
        c = rng.normal(size=(N, n))
        x0 = rng.normal(size=n)
        specs.append((A, b, c, x0))
    # all given as stacks, including b of shape (N, 1) for the n = 1 agent
    agents = [LTVAgent(A=A, b=b, c=c, x0=x0) for A, b, c, x0 in specs]
    mats = [(A, b, c) for A, b, c, _ in specs]
    x0s = [x0 for *_, x0 in specs]
    return agents, mats, x0s


def test_lifted_matches_products_of_A(mixed, helpers):
    agents, mats, _ = mixed
    for agent, (A, b, c) in zip(agents, mats):
        G = helpers.lifted_by_products(A, b, c)
        np.testing.assert_allclose(agent.lifted(N), G, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(agent.iocp(N), np.diag(G), rtol=1e-13)
        assert np.all(np.triu(agent.lifted(N), 1) == 0)
    plant = MultiAgentSystem(agents, N)
    want = np.array([helpers.lifted_by_products(*m) for m in mats])
    np.testing.assert_allclose(plant.lifted(), want, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(plant.iocp(), np.einsum("jtt->jt", want), rtol=1e-13)


def test_example1_lifted_matches_products(ex1):
    for agent, G in zip(ex1.agents, ex1.G):
        np.testing.assert_allclose(agent.lifted(ex1.N), G, rtol=1e-11, atol=1e-14)


def test_y_equals_G_u_plus_free_response(mixed, helpers):
    agents, mats, x0s = mixed
    plant = MultiAgentSystem(agents, N)
    rng = np.random.default_rng(1)
    U = rng.normal(size=(5, len(agents), N))
    free = plant.noise_free_outputs(np.zeros((len(agents), N)))
    # the free response is the loop simulation with u = 0
    for j, ((A, b, c), x0) in enumerate(zip(mats, x0s)):
        np.testing.assert_allclose(free[j], helpers.loop_simulate(A, b, c, x0, np.zeros(N)), rtol=1e-12, atol=1e-14)
    assert np.abs(free).max() > 0.1
    G_hand = np.array([helpers.lifted_by_products(*m) for m in mats])
    Y = plant.noise_free_outputs(U)
    np.testing.assert_allclose(Y, np.einsum("jts,bjs->bjt", G_hand, U) + free[None], rtol=1e-11, atol=1e-12)
    Gp = plant.lifted()
    np.testing.assert_allclose(Y, np.einsum("jts,bjs->bjt", Gp, U) + free[None], rtol=1e-11, atol=1e-12)


def test_run_trials_equals_plain_loop(mixed, helpers):
    agents, mats, x0s = mixed
    plant = MultiAgentSystem(agents, N)
    rng = np.random.default_rng(2)
    U = rng.normal(size=(4, len(agents), N))
    want = helpers.loop_simulate_all(mats, x0s, U)
    np.testing.assert_allclose(plant.run_trials(U), want, rtol=1e-12, atol=1e-13)
    np.testing.assert_allclose(plant.noise_free_outputs(U), want, rtol=1e-12, atol=1e-13)
    # a single (M, N) input to noise_free_outputs gives an (M, N) output
    np.testing.assert_allclose(plant.noise_free_outputs(U[0]), want[0], rtol=1e-12, atol=1e-13)
    # trials of a batch are independent runs from the same x0 (Assumption 3)
    np.testing.assert_allclose(plant.run_trials(U[2:3])[0], want[2], rtol=1e-12, atol=1e-13)


def test_example1_simulation_equals_loop(ex1, ex1_plant, helpers):
    rng = np.random.default_rng(3)
    U = np.concatenate([np.full((1, ex1.M, ex1.N), 0.1), rng.normal(size=(2, ex1.M, ex1.N))])
    want = helpers.loop_simulate_all(ex1.mats, ex1.x0s, U)
    np.testing.assert_allclose(ex1_plant.run_trials(U), want, rtol=1e-11, atol=1e-13)


def test_noisy_run_trials_is_loop_plus_iid_noise(mixed, helpers):
    """Measured outputs = eq. 2.1 outputs + ω with E ω = 0 and E ω² = std² (eq. 4.1)."""
    agents, mats, x0s = mixed
    std = 0.3
    plant = MultiAgentSystem(agents, N, noise=GaussianNoise(std), rng=123)
    rng = np.random.default_rng(4)
    U = rng.normal(size=(500, len(agents), N))
    W = plant.run_trials(U) - helpers.loop_simulate_all(mats, x0s, U)
    n = W.size  # 30000 samples
    assert abs(W.mean()) < 5 * std / np.sqrt(n)
    # sample variance of Gaussian data: relative sd sqrt(2/(n-1))
    assert abs(W.var(ddof=1) / std ** 2 - 1) < 5 * np.sqrt(2 / (n - 1))
    # and independent across trials: noise-free outputs are unchanged
    np.testing.assert_allclose(plant.noise_free_outputs(U), helpers.loop_simulate_all(mats, x0s, U),
                               rtol=1e-12, atol=1e-13)


# ---------------------------------------------------------------- Example 3

def test_zoh_matches_expm_and_eq_5_10(uav):
    Ad, bd, cd = uav.agent.matrices(uav.N)
    assert np.all(Ad == Ad[0]) and np.all(bd == bd[0]) and np.all(cd == cd[0])
    # independent check: expm of the augmented matrix [[A, B], [0, 0]] Ts
    np.testing.assert_allclose(Ad[0], uav.Ad, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(bd[0], uav.Bd, rtol=1e-9)
    np.testing.assert_array_equal(cd[0], [1.0, 0.0, 0.0])
    # the paper's eq. 5.10, printed to 4 decimals (538.753 to 3)
    paper_Ad = np.array([[1.0000, 0.0468, 0.0007], [0.0, 0.8314, 0.0222], [0.0, -5.0676, 0.0929]])
    paper_Bd = np.array([0.3409, 17.9218, 538.753])
    np.testing.assert_allclose(Ad[0], paper_Ad, rtol=0, atol=5e-5)
    assert np.all(np.abs(bd[0] - paper_Bd) <= np.array([5e-5, 5e-5, 5e-4])), bd[0]


def test_uav_lifted_and_simulation(uav, helpers):
    plant = MultiAgentSystem([uav.agent] * 2, uav.N)
    np.testing.assert_allclose(plant.lifted()[0], uav.G1, rtol=1e-9, atol=1e-9)
    U = np.random.default_rng(0).normal(size=(2, 2, uav.N))
    A = np.array([uav.Ad] * uav.N)
    b = np.array([uav.Bd] * uav.N)
    c = np.array([uav.Cc] * uav.N)
    want = helpers.loop_simulate_all([(A, b, c)] * 2, [np.zeros(3)] * 2, U)
    np.testing.assert_allclose(plant.run_trials(U), want, rtol=1e-9, atol=1e-9)
