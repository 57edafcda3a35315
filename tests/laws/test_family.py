"""The law family: each law's update against its equation written out here, the per-agent path
against the vectorised one, predictions against plant runs, safety properties."""

import numpy as np
import pytest
from conftest import assert_per_agent_equals_vectorised
from scipy.optimize import minimize

from masilc import Campaign, GaussianNoise, ILCProblem, LTVAgent, MultiAgentSystem, Safeguards, Topology, identify, run
from masilc import IdentificationSpec, RunOptions
from masilc.analysis.convergence import asymptotic_rate, lifted_error_map, monotonic_norm, predict_errors
from masilc.analysis.forecast import forecast
from masilc.laws import (ConstrainedLaw, GradientLaw, MomentumLaw, NormOptimalLaw, PDTypeLaw, PTypeLaw,
                         ReciprocalIOCPLaw, Schedule)
from masilc.tuning import AutoLaw


def laws_for(limit=None):
    out = [
        ReciprocalIOCPLaw(gain=0.9, schedule=Schedule("decreasing", k0=5.0)),
        PTypeLaw(gain=1.5),
        PTypeLaw(gain=1.5, filter_pole=0.4),
        PDTypeLaw(gain=1.0, d_gain=0.3, filter_pole=0.2),
        GradientLaw(gain=1.2),
        NormOptimalLaw(weight=1e-3, gain=0.8),
        MomentumLaw(base=NormOptimalLaw(weight=1e-3, gain=0.9), momentum=0.2),
    ]
    if limit is not None:
        out += [ConstrainedLaw(base=NormOptimalLaw(weight=1e-3), limit=limit),
                ConstrainedLaw(base=PTypeLaw(gain=1.5), limit=limit)]
    return out


@pytest.fixture(scope="module")
def ex1_ident(ex1):
    return identify(MultiAgentSystem(ex1.agents, ex1.N), ex1.u0)


@pytest.fixture(scope="module")
def ex1_problem(ex1):
    return ILCProblem(ex1.reference, ex1.topology, ex1.u0)


# ------------------------------------------------------------ one step against the equation

def _filtfilt(x, a):
    """First-order low-pass y(t) = a y(t-1) + (1-a) x(t), run forward then backward (zero phase)."""
    def one(v):
        out, prev = np.empty_like(v), 0.0
        for t in range(v.size):
            prev = a * prev + (1 - a) * v[t]
            out[t] = prev
        return out
    return one(one(x)[::-1])[::-1]


def test_each_update_equals_its_equation(ex1, ex1_ident, ex1_problem):
    G = ex1.G
    rng = np.random.default_rng(7)
    u, y = rng.normal(size=(4, ex1.N)), rng.normal(size=(4, ex1.N))
    xi = ex1.P @ (ex1.reference[None, :] - y)

    def step(law, k=0):
        return law.step(law.init(ex1_problem, ex1_ident), k, u, y, xi)[0]

    np.testing.assert_allclose(step(PTypeLaw(gain=1.5)), u + 1.5 * xi, rtol=1e-13)
    shifted = np.hstack([np.zeros((4, 1)), xi[:, :-1]])  # ξ(t), with ξ(0) = 0
    np.testing.assert_allclose(step(PDTypeLaw(gain=2.0, d_gain=0.3)), u + 2.0 * (xi + 0.3 * (xi - shifted)), rtol=1e-12)
    want = u + 1.5 * np.array([_filtfilt(x, 0.4) for x in xi])
    np.testing.assert_allclose(step(PTypeLaw(gain=1.5, filter_pole=0.4)), want, rtol=1e-10, atol=1e-12)
    for j in range(4):
        Gj = G[j]
        s = np.linalg.svd(Gj, compute_uv=False)[0]
        np.testing.assert_allclose(step(GradientLaw(gain=1.2))[j], u[j] + 1.2 * Gj.T @ xi[j] / s ** 2, rtol=1e-9)
        no = np.linalg.solve(Gj.T @ Gj + 1e-3 * np.eye(ex1.N), Gj.T @ xi[j])
        np.testing.assert_allclose(step(NormOptimalLaw(weight=1e-3, gain=0.8))[j], u[j] + 0.8 * no, rtol=1e-8, atol=1e-10)
    # momentum: u + Δ + μ(u − u_prev); the first update has no momentum term
    law = MomentumLaw(base=PTypeLaw(gain=1.5), momentum=0.25)
    state = law.init(ex1_problem, ex1_ident)
    u1, state = law.step(state, 0, u, y, xi)
    np.testing.assert_allclose(u1, u + 1.5 * xi, rtol=1e-13)
    u2, _ = law.step(state, 1, u1, y, xi)
    np.testing.assert_allclose(u2, u1 + 1.5 * xi + 0.25 * (u1 - u), rtol=1e-12)


def test_constrained_update_is_the_box_constrained_optimum():
    """A small case: the bounded least squares against a general-purpose bounded minimiser."""
    rng = np.random.default_rng(1)
    N = 6
    G = np.tril(rng.normal(size=(N, N))) + 2 * np.eye(N)
    problem = ILCProblem(np.ones(N), Topology([[0.0]], [1.0]), u0=0.0)

    class Model:
        lifted = G[None]
        iocp = np.diag(G)[None]

    law = ConstrainedLaw(base=NormOptimalLaw(weight=0.1), limit=0.3)
    state = law.init(problem, Model())
    u = rng.uniform(-0.3, 0.3, (1, N))
    xi = rng.normal(size=(1, N)) * 3
    got, _ = law.step(state, 0, u, np.zeros_like(u), xi)
    f = lambda d: np.sum((xi[0] - G @ d) ** 2) + 0.1 * np.sum(d ** 2)
    ref = minimize(f, np.zeros(N), jac=lambda d: -2 * G.T @ (xi[0] - G @ d) + 0.2 * d, method="L-BFGS-B",
                   bounds=list(zip(-0.3 - u[0], 0.3 - u[0])), options={"ftol": 1e-15, "gtol": 1e-12})
    np.testing.assert_allclose(got[0], u[0] + ref.x, atol=1e-6)
    assert np.abs(got).max() <= 0.3
    assert np.any(np.isclose(np.abs(got), 0.3))  # a bound is active: the projection did something
    # without active bounds it is the norm-optimal update
    small = xi * 1e-3
    free = NormOptimalLaw(weight=0.1)
    zero = np.zeros_like(u)
    np.testing.assert_allclose(law.step(state, 0, zero, zero, small)[0],
                               free.step(free.init(problem, Model()), 0, zero, zero, small)[0], atol=1e-12)


# ------------------------------------------------------------ per-agent path

@pytest.mark.parametrize("law", laws_for(limit=2.0) + [AutoLaw(iterations=15, limit=2.0, families=("paper", "norm-optimal", "constrained"))], ids=lambda l: l.describe()[:40])
def test_per_agent_path_equals_vectorised_path(law, ex1, ex1_ident, ex1_problem):
    plant = MultiAgentSystem(ex1.agents, ex1.N)
    topo = ex1.topology
    state = law.init(ex1_problem, ex1_ident)
    assert_per_agent_equals_vectorised(law, state, plant, ex1.reference, topo, ex1.u0, 4, rtol=1e-9, atol=1e-11)


# ------------------------------------------------------------ predictions against plant runs

def _uav_plant(uav, noise=None, seed=0):
    return MultiAgentSystem([uav.agent] * 4, uav.N, noise=noise, rng=seed)


@pytest.mark.parametrize("example", ["ex1", "uav"])
def test_predict_errors_equals_a_noise_free_plant_run(example, request):
    case = request.getfixturevalue(example)
    if example == "ex1":
        plant, problem, P = MultiAgentSystem(case.agents, case.N), ILCProblem(case.reference, case.topology, case.u0), case.P
    else:
        plant, problem, P = _uav_plant(case), ILCProblem(case.reference, case.topology, case.u0), case.topology.P
    ident = identify(plant, problem.u0)
    K = 12
    for law in laws_for(limit=5.0):
        h = run(plant, problem, law=law, identification=ident, supervision=False,
                options=RunOptions(iterations=K, analysis=False))
        e_run = h.true_errors
        state = law.init(problem, ident)
        if law.operator(state, 0) is not None:
            pred = predict_errors(ident.lifted, lambda k: law.operator(state, k), P, e_run[0], K)
            scale = np.abs(e_run).max()
            np.testing.assert_allclose(pred, e_run, rtol=1e-7, atol=1e-9 * scale, err_msg=law.describe())
        fc = forecast(law, problem, ident, K)
        run_max = np.abs(e_run).max(axis=(1, 2))
        seen = np.isfinite(fc.error_max)  # a forecast stops once it has blown up (1e6 x the initial error)
        assert seen.all() or run_max[seen].max() > 1e6 * run_max[0] / 10
        np.testing.assert_allclose(fc.error_max[seen], run_max[seen], rtol=1e-7, err_msg=law.describe())


def test_norm_optimal_and_gradient_never_increase_the_error_on_example3(uav):
    plant = _uav_plant(uav)
    problem = ILCProblem(uav.reference, uav.topology, uav.u0)
    ident = identify(plant, uav.u0)
    for law in (NormOptimalLaw(weight=1e-2), NormOptimalLaw(weight=1e-6), GradientLaw(gain=1.0)):
        h = run(plant, problem, law=law, identification=ident, options=RunOptions(iterations=40, analysis=False))
        norms = np.linalg.norm(h.true_errors.reshape(41, -1), axis=1)
        assert np.all(np.diff(norms) <= 1e-12 * norms[0]), law.describe()
        assert norms[-1] < 0.5 * norms[0]


def test_constrained_law_never_sends_an_input_beyond_the_limit(uav):
    plant = _uav_plant(uav, GaussianNoise(uav.noise_std), seed=4)
    problem = ILCProblem(uav.reference, uav.topology, uav.u0)
    guard = Safeguards(input_limit=0.5)  # below what the unconstrained optimum needs (about 0.94)
    for law in (ConstrainedLaw(base=NormOptimalLaw(weight=1e-5)), ConstrainedLaw(base=ReciprocalIOCPLaw())):
        h = run(plant, problem, law=law, safeguards=guard,
                identification=IdentificationSpec(delta=0.4, repeats=3), options=RunOptions(iterations=30))
        assert h.metadata["stop_reason"] == "completed"
        assert np.abs(h.inputs).max() <= 0.5
    # the unconstrained law hits the limit: unwatched, the campaign has to stop it; supervised, each agent's
    # step is scaled to the limit and the run goes on
    h = run(plant, problem, law=NormOptimalLaw(weight=1e-5), safeguards=guard, supervision=False,
            identification=IdentificationSpec(delta=0.4, repeats=3), options=RunOptions(iterations=30))
    assert h.metadata["stop_reason"] == "input_limit"
    h = run(plant, problem, law=NormOptimalLaw(weight=1e-5), safeguards=guard,
            identification=IdentificationSpec(delta=0.4, repeats=3), options=RunOptions(iterations=30))
    assert h.metadata["stop_reason"] == "completed" and np.abs(h.inputs).max() <= 0.5
    assert "input" in {d["action"] for d in h.metadata["supervision"]["decisions"]}


def test_decreasing_gain_lowers_the_noise_floor_on_example2(ex1):
    problem = ILCProblem(ex1.reference, ex1.topology, ex1.u0)
    floors = {}
    for name, law in (("constant", ReciprocalIOCPLaw()),
                      ("decreasing", ReciprocalIOCPLaw(schedule=Schedule("decreasing", k0=20.0)))):
        vals = []
        for seed in (11, 12, 13):
            plant = MultiAgentSystem(ex1.agents, ex1.N, noise=GaussianNoise(0.01), rng=seed)
            h = run(plant, problem, law=law, identification=IdentificationSpec(delta=10.0, repeats=1),
                    options=RunOptions(iterations=100, analysis=False))
            vals.append(h.true_error_max[-20:].max(axis=1).mean())
        floors[name] = np.mean(vals)
    assert floors["decreasing"] < 0.7 * floors["constant"], floors


# ------------------------------------------------------------ analysis of non-diagonal laws

def test_rate_of_causal_and_non_causal_operators(ex1, ex1_ident, ex1_problem, helpers):
    G, P = ex1.G[:, :25, :25], ex1.P
    sub = ILCProblem(ex1.reference[:25], ex1.topology, ex1.u0)

    class Model:
        lifted = G
        iocp = np.einsum("jtt->jt", G)

    pd = PDTypeLaw(gain=1 / 60.0, d_gain=0.4)
    K = pd.operator(pd.init(sub, Model()), 0)
    d = np.einsum("jtt->jt", G) * (1 / 60.0) * 1.4  # the diagonal of G_j K_j
    want = max(np.max(np.abs(np.linalg.eigvals(np.eye(4) - d[:, t][:, None] * P))) for t in range(25))
    assert asymptotic_rate(G, K, P) == pytest.approx(want, rel=1e-12)
    no = NormOptimalLaw(weight=1e-3)
    K = no.operator(no.init(sub, Model()), 0)
    T = lifted_error_map(G, K, P)
    blk = np.zeros((100, 100))
    for j in range(4):
        blk[j * 25:(j + 1) * 25, j * 25:(j + 1) * 25] = G[j] @ K[j]
    np.testing.assert_allclose(T, np.eye(100) - blk @ np.kron(P, np.eye(25)), atol=1e-12)
    rate = asymptotic_rate(G, K, P)
    assert rate == pytest.approx(np.max(np.abs(np.linalg.eigvals(T))), rel=1e-8)
    # ρ(T) <= ||T^k||^(1/k) for every k
    assert rate <= np.linalg.norm(np.linalg.matrix_power(T, 64), 2) ** (1 / 64) * (1 + 1e-9)
    assert monotonic_norm(G, K, P) == pytest.approx(np.linalg.norm(T, 2), rel=1e-10)
