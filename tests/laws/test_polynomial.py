"""The polynomial law (step sizes 1/λ_i(P)): its equation, Cayley–Hamilton on Example 1, the complex-pair
realisation, per-agent path, predictions against plant runs, periodic rates, the [law] table."""

import numpy as np
import pytest
from conftest import SMALL_SCENARIO, assert_per_agent_equals_vectorised, write_scenario

from masilc import ILCProblem, IdentificationSpec, MultiAgentSystem, RunOptions, Topology, identify
from masilc.analysis.convergence import periodic_error_map, periodic_rate, predict_periodic_errors
from masilc.analysis.forecast import forecast
from masilc.cli import main
from masilc.identification.model import IdentificationResult
from masilc.laws import NormOptimalLaw, PolynomialLaw, PTypeLaw, law_from_dict
from masilc.laws.polynomial import spectral_schedule
from masilc.laws.reciprocal import consensus_error

# a directed ring 1 -> 2 -> 3 -> 4 -> 1 pinned at agent 1: P has complex eigenvalues
RING_L = np.array([[1.0, 0, 0, -1.0], [-1.0, 1.0, 0, 0], [0, -1.0, 1.0, 0], [0, 0, -1.0, 1.0]])
RING_S = np.array([0.5, 0, 0, 0])


def _exact_model(G, plant, u0):
    """What an exact identification would give: the true lifted G_j and the base trial."""
    M, N = G.shape[:2]
    y0 = plant.run_trials(np.full((1, M, N), u0))
    return _model(G, y0)


def _model(G, base_outputs=None):
    """An identified model holding the lifted G_j ``(M, N, N)``."""
    iocp = np.einsum("jtt->jt", G)
    return IdentificationResult(iocp=iocp, variance=None, experiments=None, lifted=G, base_outputs=base_outputs,
                                delta=np.ones_like(iocp), repeats=1, trials=0)


def _learn(plant, problem, law, model, iterations):
    """Drive the law on the plant by hand; true errors ``(K+1, M, N)``."""
    M, N = problem.n_agents, problem.horizon
    state = law.init(problem, model)
    u = np.full((M, N), problem.u0[0, 0])
    errors = []
    for k in range(iterations + 1):
        y = plant.run_trials(u[None])[0]
        errors.append(problem.reference[None, :] - y)
        if k < iterations:
            u, state = law.step(state, k, u, y, consensus_error(y, problem.reference, problem.topology))
    return np.array(errors)


def _scalar_polynomial(schedule, z):
    """q(z) from the schedule's recursion e_{k+1} = e_k − z(γ e_k + η e_{k−1}), e_0 = 1 (written out here)."""
    e, prev = np.ones_like(z, dtype=complex), np.ones_like(z, dtype=complex)
    for gamma, eta in zip(schedule.current, schedule.previous):
        e, prev = e - z * (gamma * e + eta * prev), e
    return e


# ------------------------------------------------------------ the schedule

def test_schedule_has_one_step_per_eigenvalue_and_a_bounded_transient_on_example1(ex1):
    s = spectral_schedule(ex1.P)
    lam = np.sort(np.linalg.eigvals(ex1.P).real)
    np.testing.assert_allclose(np.sort(1.0 / np.array(s.current)), lam, rtol=1e-12)
    assert s.previous == (0.0,) * 4 and s.kind == "exact" and s.residual < 1e-12
    # the chosen order never lets the exact-model bound max|e_k|/max|e_0| exceed 1 ...
    bound, Q = [], np.eye(4)
    for g in s.current:
        Q = (np.eye(4) - g * ex1.P) @ Q
        bound.append(np.abs(Q).sum(axis=1).max())
    assert max(bound) <= 1 + 1e-12 and s.transient == pytest.approx(max(bound))
    # ... where the ascending order would reach 11x
    Q = np.eye(4)
    asc = []
    for x in lam:
        Q = (np.eye(4) - ex1.P / x) @ Q
        asc.append(np.abs(Q).sum(axis=1).max())
    assert max(asc) > 10


def test_complex_pairs_give_the_complex_product():
    P = RING_L + np.diag(RING_S)
    lam = np.linalg.eigvals(P)
    assert np.abs(lam.imag).max() > 0.1
    s = spectral_schedule(P)
    assert s.kind == "exact" and s.period == 4 and sum(1 for x in s.previous if x != 0) == 1
    z = np.array([0.3, 1.1 + 0.4j, -0.7j, 2.0, 0.05 - 1.0j])
    expected = np.prod([1 - z / x for x in lam], axis=0)
    np.testing.assert_allclose(_scalar_polynomial(s, z), expected, rtol=1e-10, atol=1e-12)
    # the matrix recursion of the schedule (real arithmetic) against the complex product, on a generic matrix
    A = np.random.default_rng(3).normal(size=(4, 4))
    e, prev = np.eye(4), np.eye(4)
    for gamma, eta in zip(s.current, s.previous):
        e, prev = e - A @ (gamma * e + eta * prev), e
    prod = np.eye(4, dtype=complex)
    for x in lam:
        prod = (np.eye(4) - A / x) @ prod
    np.testing.assert_allclose(e, prod.real, atol=1e-10)
    assert np.abs(prod.imag).max() < 1e-10
    # and on P itself the product vanishes (Cayley-Hamilton)
    e, prev = np.eye(4), np.eye(4)
    for gamma, eta in zip(s.current, s.previous):
        e, prev = e - P @ (gamma * e + eta * prev), e
    assert np.abs(e).max() < 1e-12


def test_many_eigenvalues_fall_back_to_chebyshev_nodes_and_repeated_ones_merge():
    M = 9
    L = np.diag(np.ones(M)) - np.diag(np.ones(M - 1), -1)
    P = L + np.diag(np.linspace(0.1, 0.9, M))   # lower triangular: the eigenvalues are the diagonal
    s = spectral_schedule(P, max_period=5)
    a, b = np.diag(P).min(), np.diag(P).max()
    nodes = (a + b) / 2 + (b - a) / 2 * np.cos((2 * np.arange(1, 6) - 1) * np.pi / 10)
    assert s.kind == "chebyshev" and s.period == 5
    np.testing.assert_allclose(np.sort(1 / np.array(s.current)), np.sort(nodes), rtol=1e-12)
    # identical agents on a symmetric graph: a repeated (non-defective) eigenvalue is one root
    sym = np.array([[2.0, -1.0, 0], [-1.0, 2.0, 0], [0, 0, 1.0]])
    s = spectral_schedule(sym)
    assert s.period == 2 and s.kind == "exact"
    # a defective eigenvalue (a Jordan block) is repeated until the product vanishes
    jordan = np.array([[0.5, 0.0], [-0.3, 0.5]])
    s = spectral_schedule(jordan)
    assert s.period == 2 and s.kind == "exact"
    np.testing.assert_allclose(s.current, [2.0, 2.0])


# ------------------------------------------------------------ the law

def test_one_update_equals_its_equation(ex1):
    rng = np.random.default_rng(5)
    problem = ILCProblem(ex1.reference, Topology(RING_L, RING_S), ex1.u0)
    P = RING_L + np.diag(RING_S)
    r = 1e-3
    law = PolynomialLaw(base=NormOptimalLaw(weight=r))
    state = law.init(problem, _model(ex1.G))
    K = np.array([np.linalg.solve(G.T @ G + r * np.eye(ex1.N), G.T) for G in ex1.G])
    s = state.schedule
    lam = np.linalg.eigvals(P)
    u = rng.normal(size=(4, ex1.N))
    prev_xi = None
    for k in range(2 * s.period):
        xi = rng.normal(size=(4, ex1.N))
        u_next, state = law.step(state, k, u, None, xi)
        gamma, eta = s.current[k % s.period], s.previous[k % s.period]
        expected = u + gamma * np.einsum("jts,js->jt", K, xi)
        if eta:
            expected += eta * np.einsum("jts,js->jt", K, prev_xi)
        np.testing.assert_allclose(u_next, expected, rtol=1e-10, atol=1e-12)
        u, prev_xi = u_next, xi
    # the pair's coefficients: γ_1 + γ_2 + η = 2 Re(1/λ), γ_1 γ_2 = 1/|λ|² for the complex λ
    i = [n for n, x in enumerate(s.previous) if x][0]
    z = lam[lam.imag > 0][0]
    assert s.current[i - 1] + s.current[i] + s.previous[i] == pytest.approx(2 * (1 / z).real, rel=1e-12)
    assert s.current[i - 1] * s.current[i] == pytest.approx(1 / abs(z) ** 2, rel=1e-12)


@pytest.mark.parametrize("ring", [False, True], ids=["ex1-graph", "ring"])
def test_exact_model_and_inverse_cancel_the_error_after_one_period(ex1, ring):
    """Cayley–Hamilton: with K_j = G_j^{-1} (true G_j, r = 0) the error after one period is 0."""
    topo = Topology(RING_L, RING_S) if ring else ex1.topology
    plant = MultiAgentSystem(ex1.agents, ex1.N)
    problem = ILCProblem(ex1.reference, topo, ex1.u0)
    law = PolynomialLaw(base=NormOptimalLaw(weight=0.0))
    errors = _learn(plant, problem, law, _exact_model(ex1.G, plant, ex1.u0), 4)
    e0 = np.abs(errors[0]).max()
    assert np.abs(errors[4]).max() < 1e-10 * e0
    assert np.abs(errors[1:4]).max() > 1e-3 * e0       # not before the period is complete
    if not ring:   # the order keeps the transient within the initial error (exact-model bound 1)
        assert np.abs(errors).max() <= e0 * (1 + 1e-9)


@pytest.mark.parametrize("ring", [False, True], ids=["ex1-graph", "ring"])
def test_per_agent_path_equals_vectorised_path(ex1, ring):
    topo = Topology(RING_L, RING_S) if ring else ex1.topology
    plant = MultiAgentSystem(ex1.agents, ex1.N)
    problem = ILCProblem(ex1.reference, topo, ex1.u0)
    ident = identify(plant, ex1.u0)
    for law in (PolynomialLaw(base=NormOptimalLaw(weight=1e-4)), PolynomialLaw(base=PTypeLaw(gain=0.5))):
        state = law.init(problem, ident)
        assert_per_agent_equals_vectorised(law, state, plant, ex1.reference, topo, ex1.u0, 6,
                                           rtol=1e-9, atol=1e-11)


@pytest.mark.parametrize("example", ["ex1", "ring", "uav"])
def test_predictions_equal_a_noise_free_plant_run(example, request):
    if example == "uav":
        case = request.getfixturevalue("uav")
        plant = MultiAgentSystem([case.agent] * 4, case.N)
        problem = ILCProblem(case.reference, case.topology, case.u0)
    else:
        case = request.getfixturevalue("ex1")
        plant = MultiAgentSystem(case.agents, case.N)
        problem = ILCProblem(case.reference, Topology(RING_L, RING_S) if example == "ring" else case.topology, case.u0)
    ident = identify(plant, problem.u0)
    law = PolynomialLaw(base=NormOptimalLaw(weight=1e-3))
    K = 9
    e_run = _learn(plant, problem, law, ident, K)
    state = law.init(problem, ident)
    pred = predict_periodic_errors(ident.lifted, law.period_steps(state), problem.topology.P, e_run[0], K)
    scale = np.abs(e_run).max()
    np.testing.assert_allclose(pred, e_run, rtol=1e-7, atol=1e-9 * scale)
    fc = forecast(law, problem, ident, K)
    np.testing.assert_allclose(fc.error_max, np.abs(e_run).max(axis=(1, 2)), rtol=1e-7)


def test_periodic_rate_against_the_period_map_built_by_hand(ex1):
    """Φ from explicit lifted blocks (a product of T_i = I − γ_i blkdiag(G_j K_j)(P⊗I)) and its rate."""
    N = 12
    G = ex1.G[:, :N, :N]
    s = spectral_schedule(ex1.P)
    K = np.array([np.linalg.solve(Gj.T @ Gj + 1e-2 * np.eye(N), Gj.T) for Gj in G])   # non-causal
    for ops in (K, 0.8 / np.einsum("jtt->jt", G)):
        steps = [(g * ops, None) for g in s.current]
        Phi = np.eye(4 * N)
        for g in s.current:
            blocks = g * ops if ops.ndim == 3 else np.stack([np.diag(g * o) for o in ops])
            Phi = (np.eye(4 * N) - _blkdiag(G @ blocks) @ np.kron(ex1.P, np.eye(N))) @ Phi
        np.testing.assert_allclose(periodic_error_map(G, steps, ex1.P), Phi, atol=1e-11)
        if ops.ndim == 3:
            expected = np.max(np.abs(np.linalg.eigvals(Phi))) ** (1 / 4)
            rtol = 1e-6
        else:   # causal: Φ is block-triangular time-major with the diagonal block Π(I − 0.8 P/λ_i), exactly
            Q = np.eye(4)
            for g in s.current:
                Q = (np.eye(4) - 0.8 * g * ex1.P) @ Q
            expected = np.max(np.abs(np.linalg.eigvals(Q))) ** (1 / 4)
            rtol = 0.05   # the dense routine sees a defective Φ (see the module doc of convergence)
        assert periodic_rate(G, steps, ex1.P) == pytest.approx(expected, rel=rtol)
    # with the paper's gains exactly (G_j K_j unit diagonal) the diagonal blocks are q(P) = 0: Φ is nilpotent
    steps = [(g / np.einsum("jtt->jt", G), None) for g in s.current]
    assert periodic_rate(G, steps, ex1.P) < 1e-2
    # the power-method path (used beyond the dense size) agrees on the non-causal map
    from masilc.analysis import convergence

    steps = [(g * K, None) for g in s.current]
    dense = periodic_rate(G, steps, ex1.P)
    old = convergence.PERIODIC_DENSE_LIMIT
    try:
        convergence.PERIODIC_DENSE_LIMIT = 0
        assert periodic_rate(G, steps, ex1.P) == pytest.approx(dense, rel=0.05)
    finally:
        convergence.PERIODIC_DENSE_LIMIT = old


def _blkdiag(blocks):
    n = blocks.shape[1]
    out = np.zeros((len(blocks) * n, len(blocks) * n))
    for j, b in enumerate(blocks):
        out[j * n:(j + 1) * n, j * n:(j + 1) * n] = b
    return out


def test_serialisation_round_trip():
    law = PolynomialLaw(base=NormOptimalLaw(weight=1e-5), max_period=6, cluster=1e-2)
    assert law_from_dict(law.to_dict()) == law
    assert law.needs == "lifted" and PolynomialLaw(base=PTypeLaw()).needs == "none"


# ------------------------------------------------------------ the [law] table



@pytest.mark.parametrize("table, message", [
    ('[law]\nkind = "polynomial"\nmax_period = 0', "law.max_period: expected an integer >= 1, got 0"),
    ('[law]\nkind = "polynomial"\nmax_period = 2.5', "law.max_period: expected an integer >= 1, got 2.5"),
    ('[law]\nkind = "polynomial"\ncluster = -1', "law.cluster: must be >= 0"),
    ('[law]\nkind = "polynomial"\nbase = "momentum"', "law.base: expected an unconstrained linear law kind"),
    ('[law]\nkind = "polynomial"\nmomentum = 0.2', "law.momentum: unknown key"),
    ('[law]\nkind = "polynomial"\n[identification]\nmethod = "none"',
     "law.kind: law 'polynomial' needs the identified lifted matrices"),
])
def test_bad_polynomial_tables_give_one_line_and_exit_2(tmp_path, capsys, table, message):
    path = write_scenario(tmp_path, SMALL_SCENARIO + table)
    assert main(["check", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err, err


def test_polynomial_table_builds_the_law_and_runs(tmp_path):
    from masilc.scenario import load_scenario

    path = write_scenario(tmp_path, SMALL_SCENARIO + '[law]\nkind = "polynomial"\nbase = "norm-optimal"\n'
                                    'weight = 1e-6\nmax_period = 3\n')
    assert load_scenario(str(path)).law == PolynomialLaw(base=NormOptimalLaw(weight=1e-6), max_period=3)
    assert main(["run", str(path), "--out", str(tmp_path / "o")]) == 0


# ------------------------------------------------------------ recommend / auto, resume

def test_auto_picks_the_polynomial_law_on_example1_and_the_plant_follows_the_forecast(ex1):
    from masilc import run
    from masilc.tuning import AutoLaw

    plant = MultiAgentSystem(ex1.agents, ex1.N)
    problem = ILCProblem(ex1.reference, ex1.topology, ex1.u0)
    ident = identify(plant, ex1.u0)   # the paper's N-step design: exact without noise
    law = AutoLaw(iterations=12, tolerance=1e-3)
    state = law.init(problem, ident)
    rec = state.recommendation
    assert rec.chosen.family == "polynomial" and isinstance(state.law, PolynomialLaw)
    fams = {f.family: f.fastest for f in rec.families if f.fastest is not None}
    assert all(rec.chosen.trials <= c.trials for c in fams.values() if c.trials is not None)
    h = run(plant, problem, law=law, identification=ident, supervision=False,
            options=RunOptions(iterations=12, tolerance=1e-3, analysis=False))   # the law as forecast, unwatched
    e = h.true_error_max.max(axis=1)
    assert e.max() <= e[0] * (1 + 1e-9)                      # never above the initial error on the plant
    assert h.learning_trials - 1 == rec.chosen.trials == np.flatnonzero(e <= 1e-3)[0]
    np.testing.assert_allclose(e, rec.chosen.forecast.error_max[:e.size], rtol=1e-6)


@pytest.mark.parametrize("stop", [1, 2, 3, 5])
def test_checkpoint_resume_keeps_the_previous_consensus_error_of_a_complex_pair(tmp_path, ex1, stop):
    from masilc import Campaign, run

    N = 10
    agents = ex1.agents
    problem = ILCProblem(ex1.reference[:N], Topology(RING_L, RING_S), ex1.u0)
    law = PolynomialLaw(base=NormOptimalLaw(weight=1e-4))
    settings = dict(identification=IdentificationSpec(delta=1.0, repeats=1), options=RunOptions(iterations=7), law=law)
    reference = run(MultiAgentSystem(agents, N), problem, **settings)
    plant = MultiAgentSystem(agents, N)
    camp = Campaign(problem, checkpoint=tmp_path / "c", **settings)
    for _ in range(N + 1 + stop):   # identification, then stop at every place of the period (the pair: updates 1, 2)
        camp.record(plant.run_trials(camp.next_input()[None])[0])
    camp.close()
    camp = Campaign.resume(tmp_path / "c")
    assert camp.law == law
    while not camp.done:
        camp.record(plant.run_trials(camp.next_input()[None])[0])
    np.testing.assert_array_equal(camp.history().inputs, reference.inputs)


def test_check_predict_prints_the_periodic_rate(tmp_path, capsys):
    path = write_scenario(tmp_path, SMALL_SCENARIO + '[law]\nkind = "polynomial"\nweight = 1e-6\n')
    assert main(["check", str(path), "--predict"]) == 0
    out = capsys.readouterr().out
    assert "periodic schedule of 2 trials: rate rho(Phi)^(1/2) =" in out and "converges" in out


def test_momentum_rate_equals_the_companion_matrix_built_by_hand(ex1):
    from masilc.analysis.convergence import momentum_rate

    N = 10
    G = ex1.G[:, :N, :N]
    K = np.array([0.5 * np.linalg.solve(Gj.T @ Gj + 1e-2 * np.eye(N), Gj.T) for Gj in G])
    W = _blkdiag(G @ K) @ np.kron(ex1.P, np.eye(N))
    n = 4 * N
    for mu in (0.1, 0.4):
        C = np.block([[(1 + mu) * np.eye(n) - W, -mu * np.eye(n)], [np.eye(n), np.zeros((n, n))]])
        assert momentum_rate(G, K, ex1.P, mu) == pytest.approx(np.abs(np.linalg.eigvals(C)).max(), rel=1e-8)


@pytest.mark.parametrize("refine", ["auto", "rls"])   # auto: the N-step design asks for no refinement
def test_adaptive_wrapper_keeps_each_agents_memory_on_the_per_agent_path(ex1, refine):
    """The refined polynomial law (a complex pair needs ξ_{j,k−1}) per agent equals the vectorised law."""
    from masilc.laws import AdaptiveLaw

    N = 12
    topo = Topology(RING_L, RING_S)
    plant = MultiAgentSystem(ex1.agents, N)
    problem = ILCProblem(ex1.reference[:N], topo, ex1.u0)
    ident = identify(plant, ex1.u0)
    law = AdaptiveLaw(base=PolynomialLaw(base=NormOptimalLaw(weight=1e-4)), refine=refine)
    state = law.init(problem, ident)
    agents = [law.agent_state(state, j) for j in range(4)]
    u = np.full((4, N), ex1.u0)
    for k in range(6):
        y = plant.run_trials(u[None])[0]
        xi = consensus_error(y, problem.reference, topo)
        u_vec, state = law.step(state, k, u, y, xi)
        u_ag = np.empty_like(u)
        for j in range(4):
            u_ag[j], agents[j] = law.agent_step(agents[j], k, u[j], y[j], xi[j])
        np.testing.assert_allclose(u_ag, u_vec, rtol=1e-9, atol=1e-11)
        u = u_vec
