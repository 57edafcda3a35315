"""The max-norm law: each update minimises the model's max_t |e| within the input limit (an LP)."""

import numpy as np
import pytest
from scipy.optimize import linprog

from conftest import (SMALL_SCENARIO, assert_per_agent_equals_vectorised, lifted_by_products, stack_matrices,
                      write_scenario)
from masilc import ILCProblem, LTVAgent, MultiAgentSystem, Safeguards, Topology, identify, run
from masilc import IdentificationSpec, RunOptions
from masilc.cli import main
from masilc.errors import MasilcError
from masilc.laws import ConstrainedLaw, MaxNormLaw, NormOptimalLaw, law_from_dict, make_law
from masilc.laws.maxnorm import max_norm_step
from masilc.scenario import load_scenario


def minimax_by_lp(G, b, U):
    """min over |u| <= U of max_t |b − G u|, an LP in (u, s) written directly (dense, dual simplex)."""
    N = G.shape[1]
    A = np.block([[G, -np.ones((N, 1))], [-G, -np.ones((N, 1))]])
    res = linprog(np.r_[np.zeros(N), 1.0], A_ub=A, b_ub=np.r_[b, -b], bounds=[(-U, U)] * N + [(0, None)],
                  method="highs-ds")
    assert res.status == 0
    return res.fun


def one_agent(N=8):
    """A lightly damped second-order agent (A, b, c constant), its lifted G by products (eq. 3.1)."""
    A = np.array([[1.0, 0.1], [-0.3, 0.9]])
    b = np.array([0.0, 0.1])
    c = np.array([1.0, 0.5])
    G = lifted_by_products(*stack_matrices(lambda t: A, lambda t: b, lambda t: c, N))
    return LTVAgent(A, b, c), G


def test_one_variable_step_is_the_analytic_minimax():
    # N = 1: e = r − gΔ with |u + Δ| <= U; the minimum of |r − gΔ| is max(0, |r| − |g|·room)
    for r, g, u, U in [(3.0, 2.0, 0.0, 1.0), (3.0, 2.0, 0.0, 5.0), (-3.0, 2.0, 0.5, 1.0), (1.0, -0.5, -0.2, 1.0)]:
        d = max_norm_step(np.array([[g]]), np.array([r]), np.array([u]), 0.0, U)
        room = (U - u) if np.sign(r) == np.sign(g) else (U + u)
        assert abs(r - g * d[0]) == pytest.approx(max(0.0, abs(r) - abs(g) * room), abs=1e-9)
        assert abs(u + d[0]) <= U + 1e-9


def test_one_step_on_the_exact_model_reaches_the_lp_minimax():
    agent, G = one_agent()
    N = G.shape[0]
    b = np.array([0.2, 1.0, -0.5, 1.5, 0.3, -1.2, 0.8, 0.4])
    for U in (2.0, 10.0, 60.0):
        d = max_norm_step(G, b, np.zeros(N), 0.0, U)
        assert np.abs(d).max() <= U + 1e-9
        assert np.abs(b - G @ d).max() == pytest.approx(minimax_by_lp(G, b, U), rel=1e-7, abs=1e-9)
    # the 2-norm optimum within the same box leaves a larger peak
    from scipy.optimize import lsq_linear
    ls = lsq_linear(G, b, bounds=(-10.0, 10.0)).x
    assert np.abs(b - G @ ls).max() > minimax_by_lp(G, b, 10.0) * 1.1


def test_the_law_on_one_agent_converges_to_the_minimax_of_the_true_plant():
    agent, G = one_agent()
    N = G.shape[0]
    ref = np.array([0.2, 1.0, -0.5, 1.5, 0.3, -1.2, 0.8, 0.4])
    topo = Topology(np.zeros((1, 1)), [1.0])          # one pinned agent: P = 1, ξ = e
    plant = MultiAgentSystem([agent], N)
    problem = ILCProblem(ref, topo, 0.0)
    U = 10.0
    h = run(plant, problem, law=MaxNormLaw(weight=0.0), safeguards=Safeguards(input_limit=U),
            identification=IdentificationSpec(delta=0.5), options=RunOptions(iterations=4, analysis=False))
    expected = minimax_by_lp(G, ref, U)                 # y(u) = G u here (x0 = 0)
    assert expected > 0.05                               # the limit is active: no exact tracking
    assert h.error_max[-1] == pytest.approx(expected, rel=1e-6)
    assert np.abs(h.inputs).max() <= U
    # the default l1 weight costs a negligible bias
    h2 = run(plant, problem, law=MaxNormLaw(), safeguards=Safeguards(input_limit=U),
             identification=IdentificationSpec(delta=0.5), options=RunOptions(iterations=4, analysis=False))
    assert expected <= h2.error_max[-1] <= expected * (1 + 1e-3)


def test_without_a_limit_it_is_the_inverse_of_the_model():
    agent, G = one_agent()
    N = G.shape[0]
    b = np.linspace(-1, 1, N)
    d = max_norm_step(G, b, np.zeros(N), 1e-6, None)
    np.testing.assert_allclose(d, np.linalg.solve(G, b), rtol=1e-6, atol=1e-8)


def test_per_agent_equals_vectorised_and_inputs_stay_within_the_limit():
    agent, G = one_agent(6)
    agents = [agent, LTVAgent(np.array([[0.5, 0.1], [0.0, 0.7]]), np.array([0.2, 0.1]), np.array([1.0, 0.0]))]
    topo = Topology(np.array([[0.0, 0.0], [-0.5, 0.5]]), [0.8, 0.0])
    plant = MultiAgentSystem(agents, 6)
    ref = np.ones(6)
    ident = identify(plant, 0.0)
    law = MaxNormLaw(gain=0.8, limit=3.0)
    state = law.init(ILCProblem(ref, topo, 0.0), ident)
    assert_per_agent_equals_vectorised(law, state, plant, ref, topo, 0.0, 5, rtol=1e-9, atol=1e-9)
    h = run(plant, ILCProblem(ref, topo, 0.0), law=law, options=RunOptions(iterations=6, analysis=False))
    assert np.abs(h.inputs).max() <= 3.0


def test_bad_parameters_and_u0_beyond_the_limit_are_refused():
    with pytest.raises(MasilcError, match="law 'max-norm' weight"):
        MaxNormLaw(weight=-1.0)
    with pytest.raises(MasilcError, match="law 'max-norm' limit"):
        MaxNormLaw(limit=0.0)
    agent, _ = one_agent(4)
    plant = MultiAgentSystem([agent], 4)
    with pytest.raises(MasilcError, match="beyond the limit"):
        MaxNormLaw(limit=1.0).init(ILCProblem(np.ones(4), Topology(np.zeros((1, 1)), [1.0]), 2.0), identify(plant, 2.0))


def test_registry_scenario_table_and_round_trip(tmp_path):
    law = make_law("max-norm", gain=0.5, weight=1e-3, limit=4.0)
    assert law == MaxNormLaw(gain=0.5, weight=1e-3, limit=4.0) and law_from_dict(law.to_dict()) == law
    s = load_scenario(write_scenario(tmp_path, SMALL_SCENARIO + '[law]\nkind = "max-norm"\ngain = 0.5\nlimit = 4\n'))
    assert s.law == MaxNormLaw(gain=0.5, limit=4.0)
    s = load_scenario(write_scenario(tmp_path, SMALL_SCENARIO + '[law]\nkind = "constrained"\nbase = "max-norm"\nlimit = 4\n'))
    assert s.law == ConstrainedLaw(base=MaxNormLaw(limit=4.0), limit=4.0)
    path = write_scenario(tmp_path, SMALL_SCENARIO + '[law]\nkind = "max-norm"\nfilter_pole = 0.2\n')
    assert main(["check", path]) == 2
    s = load_scenario(write_scenario(tmp_path, SMALL_SCENARIO + '[law]\nkind = "max-norm"\n[safety]\ninput_limit = 5.0\n'))
    h = run(s.plant(), s.problem(), law=s.law, safeguards=s.safeguards,
            options=RunOptions(iterations=s.iterations, analysis=False))
    # no bound active and an exact model: the update is Ĝ_j⁻¹ ξ_j, so e_{k+1} = ((I − P) ⊗ I) e_k from e_0 = 1
    P = np.array([[0.8, 0.0], [-0.5, 0.5]])
    expected = np.linalg.matrix_power(np.eye(2) - P, 4) @ np.ones(2)
    np.testing.assert_allclose(h.error_max[-1], expected, rtol=1e-6)


def test_max_norm_beats_bounded_least_squares_on_the_peak():
    # the same plant, limit and updates: the projected norm-optimal law settles at the box-constrained
    # 2-norm optimum, whose peak is above the minimax the max-norm law reaches
    from scipy.optimize import lsq_linear

    agent, G = one_agent()
    ref = np.array([0.2, 1.0, -0.5, 1.5, 0.3, -1.2, 0.8, 0.4])
    problem = ILCProblem(ref, Topology(np.zeros((1, 1)), [1.0]), 0.0)
    plant = MultiAgentSystem([agent], G.shape[0])
    U = 10.0
    peaks = {}
    for name, law in (("max-norm", MaxNormLaw()), ("bounded LS", ConstrainedLaw(base=NormOptimalLaw(weight=1e-10)))):
        h = run(plant, problem, law=law, safeguards=Safeguards(input_limit=U),
                identification=IdentificationSpec(delta=0.5), options=RunOptions(iterations=4, analysis=False))
        peaks[name] = float(h.error_max[-1].max())
    ls = lsq_linear(G, ref, bounds=(-U, U)).x
    assert peaks["bounded LS"] == pytest.approx(np.abs(ref - G @ ls).max(), rel=1e-4)
    assert peaks["max-norm"] == pytest.approx(minimax_by_lp(G, ref, U), rel=1e-3)
    assert peaks["max-norm"] < peaks["bounded LS"] / 1.1
