"""Convergence analysis: T = I − blkdiag(G_j H_j)(P ⊗ I_N), its spectral radius and 2-norm."""

import warnings

import numpy as np
import pytest

import masilc.analysis.convergence as analysis_mod
from masilc import (ConvergenceWarning, ILCProblem, LTVAgent, MasilcError, MultiAgentSystem, Topology, analyze,
                    asymptotic_rate, identify, lifted_error_map, monotonic_norm, predict_errors, run)
from masilc import RunOptions
from masilc.laws.reciprocal import ReciprocalIOCPLaw


@pytest.fixture(scope="module")
def small_case():
    rng = np.random.default_rng(17)
    M, N = 3, 4
    G = np.tril(rng.normal(size=(M, N, N)))
    idx = np.arange(N)
    G[:, idx, idx] = rng.uniform(0.5, 2.0, (M, N)) * rng.choice([-1, 1], (M, N))
    g = G[:, idx, idx]
    h = (1.0 / g) * rng.uniform(0.3, 1.2, (M, N))   # gains != 1/g: every diagonal block differs
    adj = np.array([[0, 0.3, 0.0], [0.6, 0, 0.2], [0.0, 0.5, 0]])
    topo = Topology.from_adjacency(adj, [0.4, 0.0, 0.1])
    return G, h, topo


def test_error_map_equals_hand_built(small_case, helpers):
    G, h, topo = small_case
    np.testing.assert_allclose(lifted_error_map(G, h, topo.P), helpers.hand_error_map(G, h, topo.P),
                               rtol=1e-13, atol=1e-15)


def test_asymptotic_rate_equals_eigvals_of_T(small_case, helpers):
    G, h, topo = small_case
    T = helpers.hand_error_map(G, h, topo.P)
    eig = np.linalg.eigvals(T)
    # generic case: all M·N eigenvalues are distinct (non-defective), so eigvals is accurate
    d = np.abs(eig[:, None] - eig[None, :]) + np.eye(eig.size)
    assert d.min() > 1e-3
    assert asymptotic_rate(G, h, topo.P) == pytest.approx(np.max(np.abs(eig)), rel=1e-9)
    # and the rate really differs from the naive ρ(I − P) here
    assert abs(asymptotic_rate(G, h, topo.P) - topo.spectral_radius) > 1e-3


def test_monotonic_norm_equals_dense_norm(small_case, helpers):
    G, h, topo = small_case
    T = helpers.hand_error_map(G, h, topo.P)
    assert monotonic_norm(G, h, topo.P) == pytest.approx(np.linalg.norm(T, 2), rel=1e-12)


def test_svds_path_agrees_with_dense(small_case, helpers, monkeypatch):
    G, h, topo = small_case
    dense = np.linalg.norm(helpers.hand_error_map(G, h, topo.P), 2)
    monkeypatch.setattr(analysis_mod, "DENSE_MAP_LIMIT", 1)
    assert monotonic_norm(G, h, topo.P) == pytest.approx(dense, rel=1e-8)


def test_svds_path_on_a_larger_case(ex1, helpers, monkeypatch):
    rng = np.random.default_rng(4)
    G = ex1.G[:, :30, :30]
    h = 1.0 / np.einsum("jtt->jt", G) * rng.uniform(0.8, 1.2, (4, 30))
    dense = np.linalg.norm(helpers.hand_error_map(G, h, ex1.P), 2)
    monkeypatch.setattr(analysis_mod, "DENSE_MAP_LIMIT", 50)
    assert monotonic_norm(G, h, ex1.P) == pytest.approx(dense, rel=1e-8)


def test_T_is_the_error_map_of_one_learning_step(ex1, helpers):
    """Identify on a perturbed plant, learn on the real one: e_{k+1} = T e_k with h = 1/ĝ ≠ 1/g."""
    other = [LTVAgent(A=helpers.ex1_A, b=[0, 0, 0.009 * f], c=(lambda t, j=j: helpers.ex1_c(j, t)))
             for j, f in enumerate([0.8, 1.1, 1.25, 0.9])]
    ghat = identify(MultiAgentSystem(other, ex1.N), 0.1).iocp
    law = ReciprocalIOCPLaw()
    state = law.init(ILCProblem(ex1.reference, ex1.topology, 0.0), ghat)
    plant = MultiAgentSystem(ex1.agents, ex1.N)
    u = np.random.default_rng(0).normal(size=(4, ex1.N)) * 0.1
    y = plant.run_trials(u[None])[0]
    u1, _ = law.step(state, 0, u, y, ex1.P @ (ex1.reference - y))
    y1 = plant.run_trials(u1[None])[0]
    T = lifted_error_map(ex1.G, 1.0 / ghat, ex1.P)
    e0 = (ex1.reference - y).ravel()
    e1 = (ex1.reference - y1).ravel()
    np.testing.assert_allclose(e1, T @ e0, rtol=1e-8, atol=1e-10)
    # asymptotic rate: max_t ρ(I − diag(g/ĝ) P) with ratios 1/f
    ratio = 1.0 / np.array([0.8, 1.1, 1.25, 0.9])
    want = np.max(np.abs(np.linalg.eigvals(np.eye(4) - ratio[:, None] * ex1.P)))
    assert asymptotic_rate(ex1.G, 1.0 / ghat, ex1.P) == pytest.approx(want, rel=1e-10)


def test_example1_identified_rate_is_spectral_radius(ex1, ex1_plant, helpers):
    ident = identify(ex1_plant, ex1.u0)
    gains = 1.0 / ident.iocp
    rate = asymptotic_rate(ident.lifted, gains, ex1.P)
    srad = np.max(np.abs(np.linalg.eigvals(np.eye(4) - ex1.P)))
    assert rate == pytest.approx(srad, rel=1e-12)
    assert round(rate, 3) == 0.886
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        a = analyze(ex1.topology, ident.lifted, gains)
    norm = np.linalg.norm(helpers.hand_error_map(ex1.G, 1.0 / ex1.iocp, ex1.P), 2)
    assert a.monotonic_norm == pytest.approx(norm, rel=1e-9)
    assert a.monotone == (norm < 1) and a.converges and a.paper_condition
    assert a.warnings == ()
    assert a.rho == pytest.approx(0.9428, abs=5e-5)


def test_example3_warns_not_monotone(uav, helpers):
    M, N = uav.M, uav.N
    G = np.array([uav.G1] * M)
    gains = 1.0 / np.einsum("jtt->jt", G)
    norm = np.linalg.norm(helpers.hand_error_map(G, gains, uav.topology.P), 2)
    assert norm > 1 and uav.topology.rho < 1            # the facts the warning is about
    with pytest.warns(ConvergenceWarning, match="not be monotone"):
        a = analyze(uav.topology, G, gains)
    assert a.monotonic_norm == pytest.approx(norm, rel=1e-9)
    assert not a.monotone and a.converges
    assert a.asymptotic_rate == pytest.approx(uav.topology.spectral_radius, rel=1e-12)
    # also from data: identification on the UAV plant
    ident = identify(MultiAgentSystem([uav.agent] * M, N), uav.u0)
    with pytest.warns(ConvergenceWarning, match="not be monotone"):
        analyze(uav.topology, ident.lifted, 1.0 / ident.iocp)
    # no warning emitted with warn=False, but it is recorded
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        b = analyze(uav.topology, G, gains, warn=False)
    assert len(b.warnings) == 1 and "not be monotone" in b.warnings[0]


def test_divergence_and_paper_condition_warnings():
    G = np.array([[[1.0, 0.0], [0.3, 1.0]]])
    topo = Topology([[0.0]], [1.0])
    with pytest.warns(ConvergenceWarning, match="does not converge"):
        a = analyze(topo, G, np.full((1, 2), 2.5))       # 1 − 2.5 = −1.5
    assert a.asymptotic_rate == pytest.approx(1.5) and not a.converges
    # ‖I − P‖ = 1 (paper's condition fails) but ρ(I − P) = 0: learning converges
    topo2 = Topology([[0.0, 0.0], [-1.0, 1.0]], [1.0, 0.0])
    I_P = np.eye(2) - topo2.P
    assert np.linalg.norm(I_P, 2) == pytest.approx(1.0) and np.max(np.abs(np.linalg.eigvals(I_P))) < 1e-12
    G2 = np.array([np.eye(2), np.eye(2)])
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        b = analyze(topo2, G2, np.ones((2, 2)))
    msgs = [str(w.message) for w in rec if issubclass(w.category, ConvergenceWarning)]
    assert any("sufficient condition fails" in m for m in msgs)
    assert b.converges and not b.paper_condition
    # ‖T‖₂ = ‖I − P‖₂ = 1 here, so the non-monotone note is also right
    assert any("not be monotone" in m for m in msgs) and len(msgs) == len(b.warnings) == 2


def test_analysis_dict_round_trip(small_case):
    from masilc import ConvergenceAnalysis

    G, h, topo = small_case
    a = analyze(topo, G, h, warn=False)
    assert ConvergenceAnalysis.from_dict(a.to_dict()) == a


def test_predict_errors_is_T_to_the_k(small_case, helpers):
    G, h, topo = small_case
    T = helpers.hand_error_map(G, h, topo.P)
    e0 = np.random.default_rng(1).normal(size=h.shape)
    pred = predict_errors(G, h, topo.P, e0, 6)
    assert pred.shape == (7,) + h.shape
    e = e0.ravel()
    for k in range(7):
        np.testing.assert_allclose(pred[k].ravel(), e, rtol=1e-10, atol=1e-12)
        e = T @ e


def test_predict_errors_matches_the_plant_run(ex1):
    """From identified data only, the prediction equals what the (noise-free) plant does."""
    h = run(MultiAgentSystem(ex1.agents, ex1.N), ILCProblem(ex1.reference, ex1.topology, ex1.u0),
            options=RunOptions(iterations=20))
    ident = h.identification
    e0 = ex1.reference[None, :] - ident.base_outputs[0]
    pred = predict_errors(ident.lifted, 1.0 / ident.iocp, ex1.P, e0, 20)
    np.testing.assert_allclose(pred, h.errors, rtol=0, atol=1e-10)


@pytest.mark.parametrize("bad", [-1, 2.5, "3"])
def test_predict_errors_validates_iterations(small_case, bad):
    G, h, topo = small_case
    with pytest.raises(MasilcError, match="iterations"):
        predict_errors(G, h, topo.P, np.ones(h.shape), bad)
