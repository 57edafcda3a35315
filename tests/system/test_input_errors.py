"""Bad input raises the documented errors with messages that name the problem."""

import numpy as np
import pytest

from masilc import (AssumptionError, IdentificationError, ILCProblem, LTVAgent, MasilcError, MultiAgentSystem,
                    ReciprocalIOCPLaw, Topology, TrialFunctionPlant, estimate_iocp, identify, plan_identification,
                    run, run_trials)
from masilc import IdentificationSpec, RunOptions


def test_error_hierarchy():
    assert issubclass(MasilcError, ValueError)
    assert issubclass(AssumptionError, MasilcError)
    assert issubclass(IdentificationError, AssumptionError)


# ------------------------------------------------------------------ agents

def test_A_not_square():
    with pytest.raises(MasilcError, match=r"A: expected shape \(2, 2\), got \(2, 3\)"):
        LTVAgent(A=np.ones((2, 3)), b=[1.0, 1.0], c=[1.0, 1.0])
    with pytest.raises(MasilcError, match=r"A: expected shape \(any, 2, 2\), got \(4, 2, 3\)"):
        LTVAgent(A=np.ones((4, 2, 3)), b=[1.0, 1.0], c=[1.0, 1.0])
    with pytest.raises(MasilcError, match=r"A: expected \(n, n\) or stacked \(N, n, n\)"):
        LTVAgent(A=np.ones(3), b=[1.0], c=[1.0])


def test_b_wrong_length():
    with pytest.raises(MasilcError, match=r"inconsistent state sizes: A gives n = 3, b gives n = 2, c gives n = 3"):
        LTVAgent(A=np.eye(3), b=[1.0, 2.0], c=[1.0, 0.0, 0.0])


def test_x0_wrong_length():
    with pytest.raises(MasilcError, match=r"x0: expected shape \(3\), got \(2,\)"):
        LTVAgent(A=np.eye(3), b=[1.0, 0, 0], c=[1.0, 0.0, 0.0], x0=[1.0, 2.0])


def test_stacked_A_with_wrong_horizon():
    agent = LTVAgent(A=np.tile(np.eye(2), (5, 1, 1)), b=[1.0, 0.0], c=[1.0, 0.0])
    with pytest.raises(MasilcError, match=r"A: stacked over 5 time steps but the horizon is N = 4"):
        MultiAgentSystem([agent], horizon=4)
    with pytest.raises(MasilcError, match=r"b: stacked over 3 time steps but the horizon is N = 4"):
        LTVAgent(A=np.eye(2), b=np.ones((3, 2)), c=[1.0, 0.0]).matrices(4)


def test_callable_returning_bad_values():
    bad_shape = LTVAgent(A=lambda t: np.eye(2) if t < 2 else np.eye(3), b=[1.0, 0.0], c=[1.0, 0.0])
    with pytest.raises(MasilcError, match=r"A\(2\): expected shape \(2, 2\), got \(3, 3\)"):
        MultiAgentSystem([bad_shape], horizon=4)
    nan_c = LTVAgent(A=np.eye(2), b=[1.0, 0.0], c=lambda t: [np.nan if t == 3 else 1.0, 0.0])
    with pytest.raises(MasilcError, match=r"c\(3\): non-finite value nan at index \(0,\)"):
        nan_c.lifted(4)


def test_nan_in_A():
    A = np.eye(3)
    A[1, 2] = np.nan
    with pytest.raises(MasilcError, match=r"A: non-finite value nan at index \(1, 2\)"):
        LTVAgent(A=A, b=[0, 0, 1.0], c=[1.0, 0, 0])
    with pytest.raises(MasilcError, match=r"b: non-finite value inf at index \(2,\)"):
        LTVAgent(A=np.eye(3), b=[0, 0, np.inf], c=[1.0, 0, 0])
    with pytest.raises(MasilcError, match=r"A: expected numbers"):
        LTVAgent(A=[["a", "b"], ["c", "d"]], b=[0, 1.0], c=[1.0, 0])


def test_horizon_zero():
    agent = LTVAgent(A=[[0.5]], b=[1.0], c=[1.0])
    with pytest.raises(MasilcError, match=r"horizon N: must be >= 1, got 0"):
        MultiAgentSystem([agent], horizon=0)
    with pytest.raises(MasilcError, match=r"horizon N: must be >= 1, got 0"):
        agent.lifted(0)
    with pytest.raises(MasilcError, match=r"horizon N: must be >= 1, got 0"):
        TrialFunctionPlant(lambda u: u, n_agents=1, horizon=0)
    with pytest.raises(MasilcError, match=r"horizon N: expected an integer, got 2.5"):
        MultiAgentSystem([agent], horizon=2.5)
    with pytest.raises(MasilcError, match=r"reference: the horizon N must be >= 1"):
        ILCProblem(np.array([]), Topology([[0.0]], [1.0]), 0.0)


def test_simulator_input_checks():
    agent = LTVAgent(A=[[0.5]], b=[1.0], c=[1.0])
    with pytest.raises(MasilcError, match="agents: at least one agent is required"):
        MultiAgentSystem([], horizon=3)
    with pytest.raises(MasilcError, match=r"agents\[1\]: expected an LTVAgent or a NonlinearAgent, got str"):
        MultiAgentSystem([agent, "x"], horizon=3)
    with pytest.raises(MasilcError, match="noise: expected a NoiseModel"):
        MultiAgentSystem([agent], horizon=3, noise=0.1)
    sim = MultiAgentSystem([agent] * 2, horizon=3)
    with pytest.raises(MasilcError, match=r"inputs: expected shape \(B, 2, 3\), got \(1, 2, 4\)"):
        sim.run_trials(np.zeros((1, 2, 4)))


def test_from_continuous_checks():
    with pytest.raises(MasilcError, match=r"dt \(sample time\): must be > 0, got 0"):
        LTVAgent.from_continuous(np.zeros((2, 2)), [0, 1], [1, 0], dt=0)
    with pytest.raises(MasilcError, match=r"dt \(sample time\): must be > 0, got -0.1"):
        LTVAgent.from_continuous(np.zeros((2, 2)), [0, 1], [1, 0], dt=-0.1)
    with pytest.raises(MasilcError, match=r"^method: "):
        LTVAgent.from_continuous(np.zeros((2, 2)), [0, 1], [1, 0], dt=0.1, method="nonsense")
    with pytest.raises(MasilcError, match=r"B: expected shape \(2\), got \(3,\)"):
        LTVAgent.from_continuous(np.zeros((2, 2)), [0, 1, 2], [1, 0], dt=0.1)


# ---------------------------------------------------------------- topology

def test_topology_checks(ex1):
    with pytest.raises(MasilcError, match=r"pinning: non-finite value inf at index \(2,\)"):
        Topology(ex1.L, [0.2, 0, np.inf, 0.2])
    with pytest.raises(MasilcError, match=r"pinning: s_j must be >= 0, got -0.1 for agent 2"):
        Topology(ex1.L, [0.2, -0.1, 0, 0.2])
    with pytest.raises(MasilcError, match=r"pinning: expected shape \(4\), got \(3,\)"):
        Topology(ex1.L, [0.2, 0, 0])
    with pytest.raises(MasilcError, match=r"laplacian: non-finite value nan"):
        Topology([[np.nan]], [1.0])
    with pytest.raises(MasilcError, match=r"laplacian: expected a square \(M, M\) matrix, got shape \(2, 3\)"):
        Topology(np.zeros((2, 3)), [1.0, 1.0])
    with pytest.raises(MasilcError, match=r"laplacian: row sums must be zero, row 2 sums to 0.1"):
        Topology([[0.5, -0.5], [-0.5, 0.6]], [1.0, 0.0])
    with pytest.raises(MasilcError, match=r"off-diagonal entries must be <= 0 .* at row 1, column 2"):
        Topology([[-0.5, 0.5], [0.0, 0.0]], [1.0, 1.0])
    with pytest.raises(MasilcError, match=r"adjacency: the diagonal must be zero \(no self-loops\), row 2"):
        Topology.from_adjacency([[0, 1.0], [0.0, 1.0]], [1.0, 0])
    with pytest.raises(MasilcError, match=r"adjacency: weights must be >= 0, got -1"):
        Topology.from_adjacency([[0, -1.0], [1.0, 0]], [1.0, 0])
    with pytest.raises(MasilcError, match=r"agent index: expected 0..3, got 4"):
        ex1.topology.neighbours(4)


def test_unreachable_agent_is_an_assumption_error():
    with pytest.raises(AssumptionError, match=r"Assumption 1 violated: .*agent\(s\) 3\b"):
        Topology.from_adjacency([[0, 0, 0], [1.0, 0, 0], [0, 0, 0]], [1.0, 0, 0])


# ----------------------------------------------------------- identification

def test_repeats_and_delta_checks():
    with pytest.raises(MasilcError, match=r"repeats Q: must be >= 1, got 0"):
        plan_identification(np.zeros((2, 3)), 1.0, 0)
    with pytest.raises(MasilcError, match=r"repeats Q: must be >= 1, got -2"):
        plan_identification(np.zeros((2, 3)), 1.0, -2)
    with pytest.raises(MasilcError, match=r"repeats Q: expected an integer, got 2.0"):
        plan_identification(np.zeros((2, 3)), 1.0, 2.0)
    for bad in (0.0, -1.0):
        with pytest.raises(MasilcError, match=rf"delta: .* must be > 0, got {bad} for agent 1 at t = 0"):
            plan_identification(np.zeros((2, 3)), bad)
    d = np.ones((2, 3))
    d[1, 2] = 0.0
    with pytest.raises(MasilcError, match=r"must be > 0, got 0.0 for agent 2 at t = 2"):
        plan_identification(np.zeros((2, 3)), d)
    d[1, 2] = -3.0
    with pytest.raises(MasilcError, match=r"must be > 0, got -3.0 for agent 2 at t = 2"):
        plan_identification(np.zeros((2, 3)), d)
    with pytest.raises(MasilcError, match=r"must be > 0, got -1.0 for agent 1 at t = 1"):
        plan_identification(np.zeros((2, 3)), [1.0, -1.0, 1.0])
    with pytest.raises(MasilcError, match=r"delta: non-finite value nan"):
        plan_identification(np.zeros((2, 3)), np.nan)
    with pytest.raises(MasilcError, match=r"delta: expected shape \(3\), got \(4,\)"):
        plan_identification(np.zeros((2, 3)), np.ones(4))
    with pytest.raises(MasilcError, match=r"delta: expected shape \(2, 3\), got \(3, 3\)"):
        plan_identification(np.zeros((2, 3)), np.ones((3, 3)))
    with pytest.raises(MasilcError, match=r"u0: a scalar or \(N,\) u0 needs n_agents and horizon"):
        plan_identification(0.1)


def test_identify_u0_wrong_shape(ex1, ex1_plant):
    with pytest.raises(MasilcError, match=r"u0: expected shape \(4, 80\), got \(3, 80\)"):
        identify(ex1_plant, np.zeros((3, 80)))
    with pytest.raises(MasilcError, match=r"u0: expected shape \(80\), got \(79,\)"):
        identify(ex1_plant, np.zeros(79))


def test_estimate_outputs_wrong_shape():
    plan = plan_identification(np.zeros((2, 3)))
    with pytest.raises(MasilcError, match=r"outputs: expected shape \(4, 2, 3\), got \(4, 2, 2\)"):
        estimate_iocp(plan, np.zeros((4, 2, 2)))


def _agents_with_zero_iocp_at(t0, N, factor):
    b = np.tile([0.0, 0.0, 0.009], (N, 1))
    b[t0] *= factor
    A = np.array([[1, 0.009, 0], [0, 1, 0.009], [-0.054, -0.2711, 0.2]])
    good = LTVAgent(A=A, b=[0, 0, 0.009], c=[6.0, 30.0, 84.0])
    bad = LTVAgent(A=A, b=b, c=[6.0, 30.0, 84.0])
    return [good, bad, good]


def test_identified_iocp_exactly_zero():
    N = 10
    agents = _agents_with_zero_iocp_at(5, N, 0.0)   # b_2(5) = 0: c(6) b(5) = 0
    assert agents[1].iocp(N)[5] == 0.0
    with pytest.raises(IdentificationError, match=r"agent 2, t = 5: identified IOCP .* is zero or near zero"):
        identify(MultiAgentSystem(agents, N), 0.1)


def test_identified_iocp_near_zero():
    N = 10
    # c(t+1) b(t) = 1e-14 relative to the agent's largest Markov parameter
    b = np.tile([1.0, 1.0], (N, 1))
    b[3] = [1e-14, 1.0]
    A = np.array([[0.5, 0.1], [0.2, 0.3]])
    agent = LTVAgent(A=A, b=b, c=[1.0, 0.0])
    G = agent.lifted(N)
    assert abs(G[3, 3]) / np.abs(G).max() < 1e-13
    ok = LTVAgent(A=A, b=[1.0, 1.0], c=[1.0, 0.0])
    with pytest.raises(IdentificationError, match=r"agent 2, t = 3: identified IOCP .* zero or near zero"):
        identify(MultiAgentSystem([ok, agent], N), 0.0)


def test_law_refuses_zero_iocp_and_bad_reference(ex1):
    law = ReciprocalIOCPLaw()
    problem = ILCProblem(ex1.reference, ex1.topology, 0.1)
    g = np.ones((4, 80))
    g[2, 7] = 0.0
    with pytest.raises(MasilcError, match=r"iocp: zero IOCP for agent 3 at t = 7"):
        law.init(problem, g)
    with pytest.raises(MasilcError, match=r"iocp: expected shape \(4, 80\), got \(3, 80\)"):
        law.init(problem, np.ones((3, 80)))
    with pytest.raises(MasilcError, match=r"iocp: expected shape \(4, 80\), got \(4, 79\)"):
        law.init(problem, np.ones((4, 79)))
    with pytest.raises(MasilcError, match=r"law 'paper' needs identified IOCPs, but there is no identification"):
        law.init(problem, None)


# ------------------------------------------------------------ plant outputs

def _plant(f, M=4, N=80):
    return TrialFunctionPlant(f, M, N)


def test_plant_returning_wrong_shape(ex1):
    plant = _plant(lambda u: np.zeros((4, 79)))
    with pytest.raises(MasilcError, match=r"trial 0 failed on 1 attempt\(s\); last: returned outputs of shape "
                                          r"\(4, 79\), expected \(4, 80\)"):
        identify(plant, 0.1)

    class BatchPlant:  # a plant of its own that returns a whole batch of the wrong shape
        n_agents, horizon = 4, 80

        def run_trials(self, inputs):
            return np.zeros((inputs.shape[0], 4, 79))

    with pytest.raises(MasilcError, match=r"plant outputs: expected shape \(81, 4, 80\), got \(81, 4, 79\)"):
        identify(BatchPlant(), 0.1)
    with pytest.raises(MasilcError, match=r"trial 0 \(identification\) failed on attempt 1: returned outputs of shape"):
        run(plant, ILCProblem(ex1.reference, ex1.topology, 0.1), options=RunOptions(iterations=2))


def test_plant_returning_nan(ex1, ex1_plant):
    def trial(u):
        y = ex1_plant.run_trials(u[None])[0]
        y[1, 2] = np.nan
        return y

    with pytest.raises(MasilcError, match=r"trial 0 failed on 1 attempt\(s\); last: agent 2 returned nan at t = 3"):
        identify(_plant(trial), 0.1)

    # a plant that goes bad only during learning (after identification)
    state = {"n": 0}

    def late(u):
        state["n"] += 1
        y = ex1_plant.run_trials(u[None])[0]
        if state["n"] > 81 + 2:
            y[3, 79] = np.inf
        return y

    with pytest.raises(MasilcError, match=r"trial 83 \(learning iteration 3\) failed on attempt 1: agent 4 returned inf at t = 80"):
        run(_plant(late), ILCProblem(ex1.reference, ex1.topology, 0.1), options=RunOptions(iterations=5))


def test_run_trials_checks_inputs(ex1_plant):
    with pytest.raises(MasilcError, match=r"inputs: expected shape \(B, 4, 80\), got \(4, 80\)"):
        run_trials(ex1_plant, np.zeros((4, 80)))
    with pytest.raises(MasilcError, match="trial: expected a callable"):
        TrialFunctionPlant(3, 1, 1)


# ------------------------------------------------------------------- runner

def test_problem_and_run_checks(ex1, ex1_plant):
    topo = ex1.topology
    with pytest.raises(MasilcError, match=r"reference: expected an array with 1 dimension\(s\), got shape \(2, 40\)"):
        ILCProblem(np.zeros((2, 40)), topo, 0.1)
    with pytest.raises(MasilcError, match=r"reference: non-finite value nan"):
        ILCProblem(np.full(80, np.nan), topo, 0.1)
    with pytest.raises(MasilcError, match=r"u0: expected shape \(4, 80\), got \(3, 80\)"):
        ILCProblem(ex1.reference, topo, np.zeros((3, 80)))
    with pytest.raises(MasilcError, match=r"u0: expected shape \(80\), got \(20,\)"):
        ILCProblem(ex1.reference, topo, np.zeros(20))
    with pytest.raises(MasilcError, match=r"topology: expected a Topology, got ndarray"):
        ILCProblem(ex1.reference, ex1.P, 0.1)
    with pytest.raises(MasilcError, match=r"plant: has M = 4 agents and N = 80 samples, but the problem has "
                                          r"M = 4 and N = 40"):
        run(ex1_plant, ILCProblem(ex1.reference[:40], topo, 0.1))
    problem = ILCProblem(ex1.reference, topo, 0.1)
    with pytest.raises(MasilcError, match=r"iterations K: must be >= 0, got -1"):
        run(ex1_plant, problem, options=RunOptions(iterations=-1))
    with pytest.raises(MasilcError, match=r"tolerance: must be >= 0, got -0.1"):
        run(ex1_plant, problem, options=RunOptions(tolerance=-0.1))
    with pytest.raises(MasilcError, match=r"tolerance: must be finite, got nan"):
        run(ex1_plant, problem, options=RunOptions(tolerance=float("nan")))
    with pytest.raises(MasilcError, match=r"repeats Q: must be >= 1, got 0"):
        run(ex1_plant, problem, identification=IdentificationSpec(repeats=0))
    with pytest.raises(MasilcError, match=r"delta: .* must be > 0, got 0.0"):
        run(ex1_plant, problem, identification=IdentificationSpec(delta=0.0))


# ------------------------------------------------- regressions

def test_one_trial_of_wrong_shape_is_a_masilc_error():
    calls = [0]

    def trial(u):
        calls[0] += 1
        return np.zeros((1, 3)) if calls[0] != 2 else np.zeros((1, 2))   # one short measurement

    with pytest.raises(MasilcError, match=r"shape"):
        identify(TrialFunctionPlant(trial, 1, 3), 0.1)


def test_make_noise_unhashable_kind():
    from masilc import make_noise

    with pytest.raises(MasilcError, match="noise kind"):
        make_noise(["gaussian"], std=0.1)


def test_from_continuous_accepts_numpy_scalar_dt():
    a = LTVAgent.from_continuous([[0.0]], [1.0], [1.0], np.float32(0.05))
    np.testing.assert_allclose(a.iocp(1), [0.05], rtol=1e-6)   # ∫0^Ts 1 dτ = Ts for an integrator
