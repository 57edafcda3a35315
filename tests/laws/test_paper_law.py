"""The learning law (eq. 3.14) and the runner on the paper's Example 1."""

import numpy as np
import pytest

from masilc import (ILCProblem, MasilcError, MultiAgentSystem, ReciprocalIOCPLaw, Topology, agent_consensus_error,
                    consensus_error,
                    agent_update, identify, run)
from masilc import RunOptions


@pytest.fixture(scope="module")
def ex1_history(ex1):
    plant = MultiAgentSystem(ex1.agents, ex1.N)
    return run(plant, ILCProblem(ex1.reference, ex1.topology, ex1.u0), options=RunOptions(iterations=40))


def test_example1_convergence(ex1, ex1_history):
    """Issue requirement: max error ≈ 1.2 at iteration 0, < 5e-3 by iteration 40 (Figure 2)."""
    h = ex1_history
    assert h.iterations == 40
    assert h.error_max.shape == (41, 4)
    assert np.all((h.error_max[0] > 1.1) & (h.error_max[0] < 1.3))
    assert h.error_max[40].max() < 5e-3
    assert np.all(h.error_max[40] < h.error_max[5])   # Figure 3: iteration 40 closer than iteration 5
    assert h.error_max[40].max() < 0.1 * h.error_max[5].min()


def test_example1_iteration0_is_the_u0_trial(ex1, ex1_history, helpers):
    """Iteration 0 is the response to u0 = 0.1 from x0 = 0 (computed with the plain loop)."""
    U0 = np.full((1, 4, ex1.N), 0.1)
    y0 = helpers.loop_simulate_all(ex1.mats, ex1.x0s, U0)[0]
    np.testing.assert_allclose(ex1_history.outputs[0], y0, rtol=1e-11, atol=1e-13)
    np.testing.assert_allclose(ex1_history.error_max[0], np.abs(ex1.reference - y0).max(axis=1), rtol=1e-11)


def test_example1_history_is_the_paper_recursion(ex1, ex1_history, helpers):
    """u_{k+1} = u_k + ξ_k / (c(t+1) b(t)), ξ_k = P e_k, y_k from the loop simulation of eq. 2.1."""
    h = ex1_history
    u = np.full((4, ex1.N), 0.1)
    for k in range(41):
        y = helpers.loop_simulate_all(ex1.mats, ex1.x0s, u[None])[0]
        np.testing.assert_allclose(h.inputs[k], u, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(h.outputs[k], y, rtol=1e-9, atol=1e-9)
        xi = ex1.P @ (ex1.reference[None, :] - y)
        np.testing.assert_allclose(h.consensus[k], xi, rtol=1e-8, atol=1e-9)
        u = u + xi / ex1.iocp
    # the true (noise-free) outputs are recorded and equal the measured ones here
    np.testing.assert_array_equal(h.true_outputs, h.outputs)
    np.testing.assert_allclose(h.errors, ex1.reference[None, None, :] - h.outputs, rtol=0, atol=0)


def test_example1_trial_accounting(ex1, ex1_history):
    h = ex1_history
    assert h.identification_trials == ex1.N + 1
    assert h.learning_trials == 40
    assert h.metadata["iterations_requested"] == 40


def test_per_agent_path_equals_vectorised_path(ex1, ex1_plant):
    ident = identify(ex1_plant, ex1.u0)
    g = ident.iocp
    topo = ex1.topology
    law = ReciprocalIOCPLaw()
    state = law.init(ILCProblem(ex1.reference, topo, ex1.u0), ident)
    np.testing.assert_allclose(law.learning_gains(state), 1.0 / g, rtol=1e-15)
    u_vec = np.full((4, ex1.N), ex1.u0)
    u_ag = u_vec.copy()
    for k in range(8):
        y_vec = ex1_plant.run_trials(u_vec[None])[0]
        y_ag = ex1_plant.run_trials(u_ag[None])[0]
        xi = consensus_error(y_vec, ex1.reference, topo)
        u_next, state = law.step(state, k, u_vec, y_vec, xi)
        new = np.empty_like(u_ag)
        for j in range(4):
            idx, w = topo.neighbours(j)
            xi_j = agent_consensus_error(y_ag[j], y_ag[idx], w, topo.pinning[j], ex1.reference)
            np.testing.assert_allclose(xi_j, xi[j], rtol=1e-12, atol=1e-13)
            new[j] = agent_update(u_ag[j], xi_j, g[j])
        np.testing.assert_allclose(new, u_next, rtol=1e-12, atol=1e-12)
        u_vec, u_ag = u_next, new
    # and the runner's loop gives the same inputs
    h = run(MultiAgentSystem(ex1.agents, ex1.N), ILCProblem(ex1.reference, topo, ex1.u0),
            options=RunOptions(iterations=8))
    np.testing.assert_allclose(h.inputs[8], u_ag, rtol=1e-12, atol=1e-12)


def test_agent_update_and_unpinned_agents():
    np.testing.assert_allclose(agent_update([1.0, 2.0], [0.5, -1.0], [2.0, 4.0]), [1.25, 1.75])
    # an unpinned agent ignores the reference (s_j = 0), and no neighbours gives ξ = 0
    xi = agent_consensus_error([1.0, 1.0], np.empty((0, 2)), [], 0.0, [np.nan, np.nan])
    np.testing.assert_array_equal(xi, [0.0, 0.0])
    xi = agent_consensus_error([1.0, 2.0], [[3.0, 3.0], [0.0, 1.0]], [0.5, 2.0], 0.1, [2.0, 0.0])
    want = 0.5 * (np.array([3.0, 3.0]) - [1, 2]) + 2.0 * (np.array([0.0, 1.0]) - [1, 2]) + 0.1 * (np.array([2.0, 0.0]) - [1, 2])
    np.testing.assert_allclose(xi, want)
    with pytest.raises(MasilcError, match="neighbour_weights: expected 2 weights, got 1"):
        agent_consensus_error([1.0, 2.0], [[3.0, 3.0], [0.0, 1.0]], [0.5], 0.0, [0, 0])


def test_tolerance_stops_at_first_iteration_below(ex1, ex1_history):
    tol = 2e-2
    k_star = int(np.argmax(ex1_history.error_max.max(axis=1) <= tol))
    assert 0 < k_star < 40
    seen = []
    h = run(MultiAgentSystem(ex1.agents, ex1.N), ILCProblem(ex1.reference, ex1.topology, ex1.u0),
            callback=lambda k, e: seen.append((k, e.copy())), options=RunOptions(iterations=40, tolerance=tol))
    assert h.iterations == k_star
    assert h.learning_trials == k_star
    assert [k for k, _ in seen] == list(range(k_star + 1))
    np.testing.assert_allclose(seen[-1][1], ex1_history.error_max[k_star], rtol=1e-12)
    np.testing.assert_allclose(h.inputs, ex1_history.inputs[:k_star + 1], rtol=1e-12, atol=1e-14)


def test_reusing_an_identification(ex1, ex1_history):
    ident = ex1_history.identification
    h = run(MultiAgentSystem(ex1.agents, ex1.N), ILCProblem(ex1.reference, ex1.topology, ex1.u0),
            identification=ident, options=RunOptions(iterations=10))
    assert h.learning_trials == 11           # the u0 trial is run again
    np.testing.assert_allclose(h.inputs, ex1_history.inputs[:11], rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(h.outputs, ex1_history.outputs[:11], rtol=1e-12, atol=1e-14)


def test_zero_iterations(ex1):
    h = run(MultiAgentSystem(ex1.agents, ex1.N), ILCProblem(ex1.reference, ex1.topology, ex1.u0),
            options=RunOptions(iterations=0))
    assert h.iterations == 0 and h.learning_trials == 0
    assert h.consensus.shape == (1, 4, ex1.N)
    np.testing.assert_allclose(h.consensus[0], ex1.P @ (ex1.reference - h.outputs[0]), rtol=1e-12, atol=1e-14)


def test_uav_noise_free_follows_T_with_transient_growth(uav, helpers):
    """Example 3 without noise follows e_{k+1} = T e_k (eqs. 3.20-3.21, T built by hand).

    ρ(T) = ρ(I − P) = 0.886 < 1, but ‖T‖₂ ≫ 1: the error first grows by orders of
    magnitude, so the paper's "after 60 iterations" (Figure 9) is not what the
    faithful recursion gives; masilc warns about it.
    """
    from masilc import ConvergenceWarning

    plant = MultiAgentSystem([uav.agent] * 4, uav.N)
    with pytest.warns(ConvergenceWarning, match="not be monotone"):
        h = run(plant, ILCProblem(uav.reference, uav.topology, uav.u0), supervision=False,
                options=RunOptions(iterations=60))
    G = np.array([uav.G1] * 4)
    T = helpers.hand_error_map(G, 1.0 / np.einsum("jtt->jt", G), uav.topology.P)
    e = (uav.reference[None, :] - h.outputs[0]).ravel()
    for k in range(1, 61):
        e = T @ e
        np.testing.assert_allclose(h.errors[k].ravel(), e, rtol=0, atol=1e-5 * np.abs(e).max())
    emax = h.error_max.max(axis=1)
    assert emax[60] > 1e3 * emax[0]          # transient growth, not convergence, at iteration 60


def test_single_agent_scalar_law_converges_geometrically():
    """M = 1, s = 0.5, G = I: e_{k+1} = (1 - 0.5) e_k exactly (T = 0.5 I)."""
    from masilc import LTVAgent

    N = 6
    plant = MultiAgentSystem([LTVAgent(A=np.zeros((1, 1)), b=[1.0], c=[1.0])], N)
    topo = Topology([[0.0]], [0.5])
    yd = np.linspace(1, 2, N)
    h = run(plant, ILCProblem(yd, topo, 0.0), options=RunOptions(iterations=10))
    e = h.errors[:, 0]
    for k in range(10):
        np.testing.assert_allclose(e[k + 1], 0.5 * e[k], rtol=1e-12, atol=1e-15)


def test_consensus_error_vanishes_exactly_at_the_reference(ex1):
    """Decimal Laplacians have row sums of ~1e-17 in floating point; ξ must still be 0 when y = y_d."""
    from masilc import consensus_error

    assert np.abs(ex1.topology.laplacian.sum(axis=1)).max() > 0      # the residue is really there
    y = np.tile(1e12 * ex1.reference, (ex1.M, 1))
    xi = consensus_error(y, 1e12 * ex1.reference, ex1.topology)
    assert np.all(xi == 0.0)
