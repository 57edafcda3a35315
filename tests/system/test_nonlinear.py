"""Nonlinear agents: the simulator against independent loops and python-control, LTV agents
written as nonlinear ones, scenario tables and the relative-degree refusal."""

from __future__ import annotations

import math

import numpy as np
import pytest

from masilc import LTVAgent, MultiAgentSystem, Topology
from masilc.cli import main
from masilc.errors import IdentificationError, MasilcError
from masilc.identification import identify
from masilc.system.nonlinear import NonlinearAgent
from masilc.system.nonlinear_formula import FormulaDynamics
from masilc.system import _kernel

from conftest import EX1_B, EX1_L, EX1_S, NONLINEAR_SCENARIO, ex1_A, ex1_c, ex1_reference

RNG = np.random.default_rng(20261217)
pytestmark = pytest.mark.filterwarnings("ignore::masilc.errors.ConvergenceWarning")


# ---------------------------------------------------------------- independent scalar loops

def loop_discrete(step, out, x0, u):
    """y(t+1) = out(t+1, x(t+1)), x(t+1) = step(t, x(t), u(t)), in plain Python floats."""
    x = [float(v) for v in x0]
    y = []
    for t, ut in enumerate(u):
        x = step(t, x, float(ut))
        y.append(out(t + 1, x))
    return np.array(y)


def loop_rk4(rhs, out, x0, u, dt, substeps):
    """Zero-order-hold RK4 in plain Python floats: rhs(tau_seconds, x, u) -> dx."""
    h = dt / substeps
    x = [float(v) for v in x0]
    y = []
    for t, ut in enumerate(u):
        for s in range(substeps):
            tau = t * dt + s * h
            k1 = rhs(tau, x, ut)
            k2 = rhs(tau + h / 2, [a + h / 2 * b for a, b in zip(x, k1)], ut)
            k3 = rhs(tau + h / 2, [a + h / 2 * b for a, b in zip(x, k2)], ut)
            k4 = rhs(tau + h, [a + h * b for a, b in zip(x, k3)], ut)
            x = [a + h / 6 * (p + 2 * q + 2 * r + s_) for a, p, q, r, s_ in zip(x, k1, k2, k3, k4)]
        y.append(out(t + 1, x))
    return np.array(y)


def bilinear_step(t, x, u):
    return [x[0] + 0.1 * x[1], 0.9 * x[1] + 0.1 * math.sin(x[0]) + 0.5 * u * (1 + 0.2 * x[1])]


def arm_rhs(p):
    def rhs(tau, x, u):
        return [x[1], (u - p["m"] * 9.81 * p["l"] * math.sin(x[0]) - p["b"] * x[1] - p["fc"] * math.tanh(x[1] / 0.05))
                / (p["m"] * p["l"] ** 2)]
    return rhs


ARM_DX = ["x2", "(u - m*9.81*l*sin(x1) - b*x2 - fc*tanh(x2/0.05))/(m*l**2)"]
#: with an actuator limit (a function of u alone) and two functions of the parameters alone
ARM_DX_LIMITED = ["x2", "(2*tanh(u/2) - m*9.81*l*sin(x1) - b*x2 - fc*tanh(x2/0.05))/(m*l**2) - exp(-b)*x2"]


def arm_limited_rhs(p):
    def rhs(tau, x, u):
        return [x[1], (2 * math.tanh(u / 2) - p["m"] * 9.81 * p["l"] * math.sin(x[0]) - p["b"] * x[1]
                       - p["fc"] * math.tanh(x[1] / 0.05)) / (p["m"] * p["l"] ** 2) - math.exp(-p["b"]) * x[1]]
    return rhs


# ---------------------------------------------------------------- simulation

def test_function_agents_equal_a_per_step_loop_mixed_with_ltv():
    """Two kinds (with parameters) and an LTV agent in one system, batched, against scalar loops."""
    def f(t, x, u, p):
        return [x[0] + 0.1 * x[1], 0.9 * x[1] + 0.1 * np.sin(x[0]) + p["g"] * u * (1 + 0.2 * x[1])]

    def h(t, x, p):
        return x[0] + 0.01 * t * x[1]

    gains = [0.5, 0.7, 0.3]
    nl = [NonlinearAgent(f, h, x0=[0.1 * j, -0.2], params={"g": g}) for j, g in enumerate(gains)]
    arm_p = {"m": 1.0, "l": 0.5, "b": 0.2, "fc": 0.3}
    arm = NonlinearAgent.from_continuous(
        lambda tau, x, u, p: [x[1], (u - p["m"] * 9.81 * p["l"] * np.sin(x[0]) - p["b"] * x[1]
                                     - p["fc"] * np.tanh(x[1] / 0.05)) / (p["m"] * p["l"] ** 2)],
        lambda t, x, p: x[0], x0=[0.2, 0.0], dt=0.02, substeps=3, params=arm_p)
    lin = LTVAgent([[0.5, 0.1], [0.0, 0.7]], [0.0, 1.0], [1.0, 0.2])
    agents = [nl[0], lin, arm, nl[1], nl[2]]
    N, B = 30, 3
    u = RNG.normal(size=(B, len(agents), N))
    y = MultiAgentSystem(agents, N).run_trials(u)
    for k in range(B):
        for j, g in zip((0, 3, 4), gains):
            step = lambda t, x, ut, g=g: [x[0] + 0.1 * x[1], 0.9 * x[1] + 0.1 * math.sin(x[0]) + g * ut * (1 + 0.2 * x[1])]
            want = loop_discrete(step, lambda t, x: x[0] + 0.01 * t * x[1], agents[j].x0, u[k, j])
            np.testing.assert_allclose(y[k, j], want, rtol=1e-13, atol=1e-14)
        want = loop_rk4(arm_rhs(arm_p), lambda t, x: x[0], [0.2, 0.0], u[k, 2], 0.02, 3)
        np.testing.assert_allclose(y[k, 2], want, rtol=1e-12, atol=1e-14)
        x = np.zeros(2)
        for t in range(N):
            x = np.array([[0.5, 0.1], [0.0, 0.7]]) @ x + np.array([0.0, 1.0]) * u[k, 1, t]
            assert abs(y[k, 1, t] - (x[0] + 0.2 * x[1])) < 1e-13


@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_formula_agents_equal_a_per_step_loop(backend):
    if backend == "numba" and not _kernel.available():
        pytest.skip("numba is not installed")   # the test extra installs it: CI runs both
    disc = FormulaDynamics("x1 + 0.01*t*x2 + 0*sqrt(g)",
                           x=["x1 + 0.1*x2", "0.9*x2 + 0.1*sin(x1) + g*tanh(u)*(1 + 0.2*x2)*exp(-t/50)"],
                           param_names=["g"])
    cont = FormulaDynamics("x1", dx=ARM_DX_LIMITED, param_names=["m", "l", "b", "fc"], dt=0.02, substeps=3)
    params = [{"m": 1.0, "l": 0.5, "b": 0.2, "fc": 0.3}, {"m": 1.3, "l": 0.4, "b": 0.1, "fc": 0.5}]
    agents = [NonlinearAgent.from_dynamics(disc, [0.1, -0.2], {"g": 0.5}),
              NonlinearAgent.from_dynamics(cont, [0.2, 0.0], params[0]),
              NonlinearAgent.from_dynamics(disc, [0.0, 0.3], {"g": 0.8}),
              NonlinearAgent.from_dynamics(cont, [-0.1, 0.1], params[1])]
    N, B = 25, 2
    u = RNG.normal(size=(B, 4, N))
    y = MultiAgentSystem(agents, N, backend=backend).run_trials(u)
    for k in range(B):
        for j, g in ((0, 0.5), (2, 0.8)):
            step = lambda t, x, ut, g=g: [x[0] + 0.1 * x[1], 0.9 * x[1] + 0.1 * math.sin(x[0])
                                          + g * math.tanh(ut) * (1 + 0.2 * x[1]) * math.exp(-t / 50)]
            np.testing.assert_allclose(y[k, j], loop_discrete(step, lambda t, x: x[0] + 0.01 * t * x[1],
                                                              agents[j].x0, u[k, j]), rtol=1e-13, atol=1e-14)
        for j, p in ((1, params[0]), (3, params[1])):
            np.testing.assert_allclose(y[k, j], loop_rk4(arm_limited_rhs(p), lambda t, x: x[0], agents[j].x0,
                                                         u[k, j], 0.02, 3), rtol=1e-12, atol=1e-14)


def test_diverging_agent_is_reported_at_the_trial_boundary():
    kind = FormulaDynamics("x1", x=["x1*x1 + u"])
    plant = MultiAgentSystem([NonlinearAgent.from_dynamics(kind, [0.0])] * 2, 40)
    u = np.ones((1, 2, 40))
    assert not np.all(np.isfinite(plant.noise_free_outputs(u)))      # the simulator itself does not raise
    from masilc.system.plant import run_trials
    with pytest.raises(MasilcError, match="non-finite"):
        run_trials(plant, u)


def test_nonlinear_system_has_no_true_lifted_matrix():
    kind = FormulaDynamics("x1", x=["0.5*x1 + tanh(u)"])
    plant = MultiAgentSystem([LTVAgent([[0.5]], [1.0], [1.0]), NonlinearAgent.from_dynamics(kind, [0.0])], 5)
    assert not plant.linear
    with pytest.raises(MasilcError, match="agent 2 is nonlinear"):
        plant.lifted()
    with pytest.raises(MasilcError, match="agent 2 is nonlinear"):
        plant.iocp()


@pytest.mark.parametrize("kwargs, match", [
    ({"f": lambda t, x, u: [x[0]], "h": lambda t, x: x[0], "x0": [0.0, 0.0]}, "1 state components, expected n = 2"),
    ({"f": lambda t, x, u: x, "h": lambda t, x: x, "x0": [0.0, 0.0]}, "h: returned shape"),
    ({"f": lambda t, x, u: np.log(x - 1.0), "h": lambda t, x: x[0], "x0": [0.0]}, "not finite"),
    ({"f": lambda t, x, u: 1 / 0, "h": lambda t, x: x[0], "x0": [0.0]}, "ZeroDivisionError"),
    ({"f": 3.0, "h": lambda t, x: x[0], "x0": [0.0]}, "f: expected a callable"),
    ({"f": lambda t, x, u: x, "h": lambda t, x: x[0], "x0": [np.nan]}, "x0"),
])
def test_bad_functions_are_refused_where_the_agent_is_made(kwargs, match):
    with pytest.raises(MasilcError, match=match):
        NonlinearAgent(**kwargs)


# ---------------------------------------------------------------- python-control

control = pytest.importorskip("control")


def _pendulum(t, x, u, params):
    a = params.get("a", 1.0)
    return np.array([x[1], -a * np.sin(x[0]) - 0.5 * x[1] + u[0]])


def test_discrete_nlsys_equals_input_output_response():
    sysd = control.nlsys(lambda t, x, u, p: np.array([x[0] + 0.1 * x[1], x[1] - 0.1 * np.sin(x[0]) + 0.1 * u[0] * (1 + x[1])]),
                         lambda t, x, u, p: x[0] + 0.5 * x[1] ** 2, inputs=1, outputs=1, states=2, dt=0.1)
    agent = NonlinearAgent.from_nlsys(sysd, x0=[0.2, 0.1])
    N = 40
    u = np.sin(0.3 * np.arange(N))
    resp = control.input_output_response(sysd, T=np.arange(N + 1) * 0.1, U=np.r_[u, 0.0], X0=[0.2, 0.1])
    np.testing.assert_allclose(agent.simulate(u), resp.outputs[1:], rtol=1e-13, atol=1e-14)


def test_continuous_nlsys_equals_input_output_response():
    """python-control integrates each held interval with DOP853 at rtol = atol = 1e-12; masilc's RK4 with
    h = dt/substeps has a global error O(h⁴): about 5e-10 at h = 0.005 here, so 1e-8 leaves a margin of 20 and
    still fails an integrator of order 3 or a wrong hold; halving h must divide the error by about 16."""
    sysc = control.nlsys(_pendulum, lambda t, x, u, p: x[0], inputs=1, outputs=1, states=2, params={"a": 9.81}, dt=0)
    dt, N = 0.05, 40
    u = np.sin(0.3 * np.arange(N))
    x = np.array([0.3, 0.0])
    ref = []
    for k in range(N):
        r = control.input_output_response(sysc, T=[0.0, dt], U=[u[k], u[k]], X0=x, solve_ivp_method="DOP853",
                                          solve_ivp_kwargs={"rtol": 1e-12, "atol": 1e-12})
        x = r.states[:, -1]
        ref.append(r.outputs[-1])
    ref = np.array(ref)
    err10 = np.abs(NonlinearAgent.from_nlsys(sysc, dt, x0=[0.3, 0.0], substeps=10).simulate(u) - ref).max()
    err20 = np.abs(NonlinearAgent.from_nlsys(sysc, dt, x0=[0.3, 0.0], substeps=20).simulate(u) - ref).max()
    assert err10 < 1e-8
    assert 8 < err10 / err20 < 32                                           # fourth order


def test_nlsys_refusals():
    mimo = control.nlsys(lambda t, x, u, p: x, None, inputs=2, outputs=2, states=2, dt=1)
    with pytest.raises(MasilcError, match="SISO"):
        NonlinearAgent.from_nlsys(mimo)
    feed = control.nlsys(lambda t, x, u, p: x, lambda t, x, u, p: x[0] + u[0], inputs=1, outputs=1, states=1, dt=1)
    with pytest.raises(MasilcError, match="feedthrough"):
        NonlinearAgent.from_nlsys(feed)
    cont = control.nlsys(_pendulum, lambda t, x, u, p: x[0], inputs=1, outputs=1, states=2, dt=0)
    with pytest.raises(MasilcError, match="give the sample time dt"):
        NonlinearAgent.from_nlsys(cont)
    with pytest.raises(MasilcError, match="NonlinearAgent.from_nlsys"):
        LTVAgent.from_statespace(cont, dt=0.1)
    with pytest.raises(MasilcError, match="NonlinearIOSystem"):
        NonlinearAgent.from_nlsys(np.eye(2))


def test_a_linear_statespace_through_from_nlsys_gives_the_ltv_agent():
    """python-control's StateSpace is also a nonlinear I/O system: both conversions must agree."""
    B, C = [[0.0], [2.0]], [[1.0, 0.3]]
    u = np.cos(0.2 * np.arange(30))
    for A, dt_sys, dt in (([[0.0, 1.0], [-4.0, -0.8]], 0, 0.05), ([[0.9, 0.1], [-0.2, 0.7]], 0.05, None)):
        sys = control.ss(A, B, C, 0, dt=dt_sys)
        ltv = LTVAgent.from_statespace(sys, dt=dt, x0=[0.1, 0.0])
        y_ltv = MultiAgentSystem([ltv], 30).run_trials(u[None, None])[0, 0]
        y_nl = NonlinearAgent.from_nlsys(sys, dt, x0=[0.1, 0.0], substeps=20).simulate(u)
        # discrete: the same recursion; continuous: RK4 against the exact zero-order hold, O(h^4)
        np.testing.assert_allclose(y_nl, y_ltv, rtol=0, atol=1e-13 if dt is None else 1e-10)


# ---------------------------------------------------------------- LTV agents as nonlinear agents

def _ex1_as_nonlinear(j):
    c = [ex1_c(j, t) for t in range(0, 81)]
    Ats = [ex1_A(t) for t in range(80)]

    def f(t, x, u):
        return np.einsum("ij,j...->i...", Ats[t], x) + EX1_B[:, None, None] * u

    def h(t, x):
        return np.einsum("i,i...->...", c[t], x)
    return NonlinearAgent(f, h, x0=np.zeros(3))


def test_example1_written_as_nonlinear_agents_gives_the_ltv_results():
    from masilc import ILCProblem, RunOptions, run

    N = 80
    ltv = [LTVAgent(ex1_A, EX1_B, lambda t, j=j: ex1_c(j, t)) for j in range(4)]
    nl = [_ex1_as_nonlinear(j) for j in range(4)]
    lin_plant, nl_plant = MultiAgentSystem(ltv, N), MultiAgentSystem(nl, N)
    u = RNG.normal(size=(3, 4, N))
    np.testing.assert_allclose(nl_plant.run_trials(u), lin_plant.run_trials(u), rtol=0, atol=1e-12)
    u0 = np.zeros((4, N))
    a, b = identify(lin_plant, u0, 1.0), identify(nl_plant, u0, 1.0)
    np.testing.assert_allclose(b.iocp, a.iocp, rtol=0, atol=1e-12)
    np.testing.assert_allclose(b.lifted, a.lifted, rtol=0, atol=1e-12)
    problem = ILCProblem(ex1_reference(N), Topology(EX1_L, EX1_S), u0)
    ha = run(lin_plant, problem, options=RunOptions(iterations=8))
    hb = run(nl_plant, problem, options=RunOptions(iterations=8))
    np.testing.assert_allclose(hb.error_max, ha.error_max, rtol=0, atol=1e-12)
    np.testing.assert_allclose(hb.inputs, ha.inputs, rtol=0, atol=1e-12)
    assert hb.true_outputs is not None
    assert ha.error_max[-1].max() < 0.5 * ha.error_max[0].max()        # it did learn


def test_identified_lifted_matrix_is_the_linearisation_around_the_base_input():
    """Example 1's agent 1 with the bilinear term 2*x2*u: the N-step estimate with a small delta equals the
    Jacobian dy/du at u0, computed here by the forward sensitivity recursion of the analytic derivatives."""
    N, u0 = 15, 0.3 + 0.1 * np.sin(np.arange(15))
    kind = FormulaDynamics("6*x1 + 30*x2 + (84 + 30*exp(-2*t))*x3",
                           x=["x1 + 0.009*x2", "x2 + 0.009*x3",
                              "-0.0540*x1 - 0.2711*x2 + (0.237 - 0.27*exp(-2*t))*x3 + 0.009*u + 2*x2*u"])
    plant = MultiAgentSystem([NonlinearAgent.from_dynamics(kind, [0.0, 0.0, 0.0])], N)
    G_hat = identify(plant, u0[None], 1e-6).lifted[0]
    # states along u0, then the sensitivities S[:, s] = dx(t)/du(s)
    x = np.zeros(3)
    J = np.zeros((N, N))
    S = np.zeros((3, N))
    for t in range(N):
        Fx = np.array([[1, 0.009, 0], [0, 1, 0.009], [-0.0540, -0.2711 + 2 * u0[t], 0.237 - 0.27 * np.exp(-2 * t)]])
        Fu = np.array([0.0, 0.0, 0.009 + 2 * x[1]])
        S = Fx @ S
        S[:, t] += Fu
        x = np.array([x[0] + 0.009 * x[1], x[1] + 0.009 * x[2],
                      -0.0540 * x[0] - 0.2711 * x[1] + (0.237 - 0.27 * np.exp(-2 * t)) * x[2] + 0.009 * u0[t]
                      + 2 * x[1] * u0[t]])
        J[t] = np.array([6, 30, 84 + 30 * np.exp(-2 * (t + 1))]) @ S
    assert np.abs(np.diag(J)).min() > 0.1
    np.testing.assert_allclose(G_hat, J, rtol=0, atol=1e-5 * np.abs(J).max())
    # one perturbed sample moves x2 only after it, so the bilinear term stays linear in it: delta = 1 is exact too
    np.testing.assert_allclose(identify(plant, u0[None], 1.0).lifted[0], J, rtol=0, atol=1e-12)
    # through the actuator 2*tanh(u/2) a large delta measures a secant, not the derivative
    sat = FormulaDynamics("x1", x=["0.5*x1 + 2*tanh(u/2)"])
    plant = MultiAgentSystem([NonlinearAgent.from_dynamics(sat, [0.0])], N)
    slope = 1 / np.cosh(u0 / 2) ** 2                            # d/du 2 tanh(u/2)
    np.testing.assert_allclose(np.diag(identify(plant, u0[None], 1e-6).lifted[0]), slope, rtol=1e-5)
    secant = (2 * np.tanh((u0 + 1) / 2) - 2 * np.tanh(u0 / 2))
    np.testing.assert_allclose(np.diag(identify(plant, u0[None], 1.0).lifted[0]), secant, rtol=1e-12)


def test_relative_degree_two_is_refused_by_identification():
    """y = x1 with x1(t+1) = x1 + 0.1 x2, x2(t+1) = x2 + 0.1 u: ∂y(t+1)/∂u(t) = 0 (the first Markov parameter)."""
    kind = FormulaDynamics("x1", x=["x1 + 0.1*x2 + 0.1*sin(x2)", "x2 + 0.1*u"])
    plant = MultiAgentSystem([NonlinearAgent.from_dynamics(kind, [0.0, 0.0])] * 2, 10)
    with pytest.raises(IdentificationError):
        identify(plant, np.zeros((2, 10)), 1.0)


# ---------------------------------------------------------------- scenario files

SCENARIO = NONLINEAR_SCENARIO


def _write(tmp_path, text):
    path = tmp_path / "s.toml"
    path.write_text(text)
    return str(path)


def test_scenario_nonlinear_agents_run_and_equal_the_python_agent(tmp_path):
    from masilc.scenario import load_scenario

    sc = load_scenario(_write(tmp_path, SCENARIO))
    u = RNG.normal(size=(2, 2, 20))
    step = lambda t, x, ut: [0.9 * x[0] + 0.1 * x[1], 0.8 * x[1] + 2 * math.tanh(ut / 2)]
    want = loop_discrete(step, lambda t, x: x[0] + 0.5 * x[1], [0.0, 0.0], u[1, 0])
    np.testing.assert_allclose(sc.plant().run_trials(u)[1, 0], want, rtol=1e-13, atol=1e-14)
    assert main(["run", _write(tmp_path, SCENARIO), "--out", str(tmp_path / "out")]) == 0
    assert main(["check", _write(tmp_path, SCENARIO), "--predict"]) == 0


@pytest.mark.parametrize("old, new, match", [
    ('y = "x1 + k*x2", ', "", "nonlinear.y: required key is missing"),
    ("x0 = [0.0, 0.0]", "x0 = [0.0]", "x0: expected 2 numbers"),
    ('"x1 + k*x2"', '"x1 + q*x2"', "name 'q' is not allowed"),
    ('"x1 + k*x2"', '"x1 + u"', "name 'u' is not allowed"),
    ('"x1 + k*x2"', '"x3"', "name 'x3' is not allowed"),
    ('"0.9*x1 + 0.1*x2"', '"0.9*x1 +"', "syntax error"),
    ('"0.9*x1 + 0.1*x2"', "\"__import__('os').system('id')\"", "attribute access is not allowed"),
    ('"0.9*x1 + 0.1*x2"', '"log(x1)"', "not finite"),
    ('"0.9*x1 + 0.1*x2"', '"x1 + 1e400"', "not finite"),
    ('x = [', 'dx = [', "nonlinear.dt: required key is missing"),
    ('params = { k = 0.5 }', 'params = { u = 0.5 }', "reserved"),
    ('params = { k = 0.5 }', 'params = { k = "a" }', "params.k: expected a number"),
    ('params = { k = 0.5 }', 'params = { k = 0.5 }, dx = ["x2"]', "exactly one of x"),
    ('params = { k = 0.5 }', 'params = { k = 0.5 }, substeps = 3', "substeps: only for dx"),
    ('x = ["0.9*x1 + 0.1*x2", "0.8*x2 + 2*tanh(u/2)"]', 'x = "x1"', "x0: expected 1 numbers"),
    ('x = ["0.9*x1 + 0.1*x2", "0.8*x2 + 2*tanh(u/2)"]', "x = [1, 2]", "expected a list of formula strings"),
    ('nonlinear = {', 'A = [[1.0]]\nnonlinear = {', "not several"),
    ('params = { k = 0.5 }', 'params = { k = 0.5 }, w = 1', "nonlinear.w: unknown key"),
])
@pytest.mark.parametrize("command", ["check", "run"])
def test_bad_nonlinear_tables_exit_2_with_one_line(tmp_path, capsys, old, new, match, command):
    assert old in SCENARIO
    path = _write(tmp_path, SCENARIO.replace(old, new, 1))
    args = [command, path] + (["--out", str(tmp_path / "out")] if command == "run" else [])
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert "Traceback" not in err
    import re
    assert re.search(match, err), err
    assert not (tmp_path / "out").exists()


def test_relative_degree_two_scenario_exits_2(tmp_path, capsys):
    text = SCENARIO.replace('x = ["0.9*x1 + 0.1*x2", "0.8*x2 + 2*tanh(u/2)"], y = "x1 + k*x2"',
                            'x = ["0.9*x1 + 0.1*x2", "0.8*x2 + 2*tanh(u/2)"], y = "x1 + 0*k"')
    assert main(["run", _write(tmp_path, text), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "IOCP" in err or "Assumption 2" in err, err


def test_shipped_saturating_example_reaches_the_tolerance_in_the_trials_measured_in_issue_15():
    """Issue 15 measured the paper's law on Example 1's agents with the actuator 2*tanh(u/2): 1e-3 in 177
    trials in all (81 identification + 96 learning); the shipped scenario is that plant, run here by the
    paper's method as printed (no supervision, no safeguard)."""
    from masilc.experiment import paper_experiment
    from masilc.scenario import builtin_scenario_path, load_scenario

    sc = load_scenario(builtin_scenario_path("example1_saturating"))
    h = paper_experiment(sc).run(analysis=False)
    assert h.identification.trials + h.learning_trials == 177
    assert h.error_max[-1].max() <= 1e-3 < h.error_max[-2].max()
    assert h.true_error_max[-1].max() <= 1e-3


# ---------------------------------------------------------------- the rest of masilc, unchanged

NOISY = SCENARIO.replace('iterations = 3', 'iterations = 4') + """
[noise]
kind = "gaussian"
std = 0.001
seed = 5
"""


def test_campaign_resume_with_nonlinear_agents_is_exact(tmp_path):
    from masilc import Campaign, IdentificationSpec, RunOptions, run
    from masilc.scenario import load_scenario

    sc = load_scenario(_write(tmp_path, NOISY))
    settings = {"identification": IdentificationSpec(delta=0.5), "options": RunOptions(iterations=4)}
    reference = run(sc.plant(), sc.problem(), **settings)
    plant = sc.plant()
    camp = Campaign(sc.problem(), checkpoint=tmp_path / "camp", **settings)
    for _ in range(23):                                    # past identification (21 trials), into learning
        camp.record(plant.run_trials(camp.next_input()[None])[0])
    del camp
    camp = Campaign.resume(tmp_path / "camp")
    assert camp.trials == 23
    while not camp.done:
        camp.record(plant.run_trials(camp.next_input()[None])[0])
    h = camp.history()
    np.testing.assert_array_equal(h.inputs, reference.inputs)
    np.testing.assert_array_equal(h.outputs, reference.outputs)


def test_plant_faults_wrap_nonlinear_agents_and_initial_shifts_are_refused(tmp_path, capsys):
    from masilc.scenario import load_scenario

    text = SCENARIO + "\n[faults]\nseed = 1\nsaturation = { limit = 0.3 }\n"
    sc = load_scenario(_write(tmp_path, text))
    u = np.full((1, 2, 20), 2.0)
    clipped = np.full((1, 2, 20), 0.3)
    np.testing.assert_array_equal(sc.plant().run_trials(u), MultiAgentSystem(sc.agents, 20).run_trials(clipped))
    text = SCENARIO + "\n[faults]\nseed = 1\ninitial_shift = { std = 0.01 }\n"
    path = _write(tmp_path, text)
    assert main(["check", path]) == 0
    assert "not computed for nonlinear agents" in capsys.readouterr().out
    assert main(["run", path, "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "initial_shift" in err and "nonlinear" in err, err


def test_compare_and_a_sweep_point_run_nonlinear_agents(tmp_path, capsys):
    import json
    import tomllib

    from masilc.study.point import run_point

    path = _write(tmp_path, NOISY)
    assert main(["compare", path, "--laws", "paper,gradient", "--out", str(tmp_path / "cmp")]) == 0
    result = json.loads((tmp_path / "cmp" / "comparison.json").read_text())
    assert [r["law"] for r in result["laws"]] == ["paper", "gradient"]
    row = run_point(tomllib.loads(NOISY), path, {"seed": 3})
    assert row["status"] == "ok", row["error"]
    assert row["iocp_max_abs_error"] is None                 # no true IOCPs to compare with
    assert row["identification_trials"] == 21


HOSTILE = [
    ("9**9**9**9**9", "not finite"),                       # a power tower: float powers, refused at once
    ("x1" + "*x1" * 40, None),                             # long, 40 levels deep: legal, runs
    ("-(" * 60 + "x1" + ")" * 60, "nested too deeply"),
    ("x1 + " + "1" * 1200, "too long"),
    ("().__class__.__bases__[0]", "subscripting is not allowed"),
    ("x1.real", "attribute access is not allowed"),
    ("__import__('os').system('touch pwned')", "attribute access is not allowed"),
    ("open('/etc/passwd')", "function 'open' is not allowed"),
    ("lambda: x1", "a lambda is not allowed"),
    ("u if x1 else 0", "a conditional expression is not allowed"),
    ("__builtins__", "name '__builtins__' is not allowed"),
    ("np", "name 'np' is not allowed"),
    ("_f_sin(x1)", "function '_f_sin' is not allowed"),
    ("v_x1", "name 'v_x1' is not allowed"),
    ("x1; x2", "syntax error"),
    ("x1 # comment", None),
    ("'x1'", "str literal"),
]


@pytest.mark.parametrize("formula, match", HOSTILE)
def test_hostile_formulas_in_a_nonlinear_table(tmp_path, capsys, monkeypatch, formula, match):
    import re
    import time

    monkeypatch.chdir(tmp_path)
    assert '"' not in formula and "\\" not in formula
    text = SCENARIO.replace('"0.9*x1 + 0.1*x2"', '"' + formula + '"', 1)
    path = _write(tmp_path, text)
    t0 = time.perf_counter()
    rc = main(["check", path])
    assert time.perf_counter() - t0 < 5.0
    err = capsys.readouterr().err.strip()
    assert not (tmp_path / "pwned").exists()
    if match is None:
        assert rc == 0, err
        return
    assert rc == 2
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    assert re.search(re.escape(match), err), err


@pytest.mark.parametrize("params, match", [
    ("{ _secret = 1.0 }", "underscore"),
    ("{ lambda = 1.0 }", "expected an identifier"),
    ("{ x1 = 1.0 }", "reserved"),
    ("{ sin = 1.0 }", "reserved"),
    ("{ k = 1e400 }", "params.k"),
    ("{ k = true }", "params.k"),
])
def test_bad_parameter_names_and_values(tmp_path, capsys, params, match):
    path = _write(tmp_path, SCENARIO.replace("{ k = 0.5 }", params))
    assert main(["check", path]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and match in err, err


def _compiled_tanh(z):
    kind = FormulaDynamics("x1", x=["tanh(u)"])
    return MultiAgentSystem([NonlinearAgent.from_dynamics(kind, [0.0])], z.size, backend="numba").run_trials(
        z[None, None])[0, 0]


def test_compiled_tanh_is_within_a_few_ulp():
    """The compiled kernel computes tanh itself (expm1's reduction and rational, no libm call) against numpy's
    (glibc's): over its branches (|z| <= 0.3 and above, each reduction k), tiny and signed-zero arguments."""
    if not _kernel.available():
        pytest.skip("numba is not installed")   # the test extra installs it: CI runs this
    k = np.arange(0, 56) * np.log(2) / 2                          # where the reduction's k changes
    z = np.r_[np.linspace(-25, 25, 4001), np.random.default_rng(3).uniform(-2, 2, 4000), k, np.nextafter(k, 0),
              np.nextafter(k, 99), np.geomspace(1e-300, 1, 300), -np.geomspace(1e-300, 1, 300), 5e-324,
              0.3, np.nextafter(0.3, 1), np.nextafter(0.3, 0), 19.1, 400.0, -400.0, np.inf, -np.inf]
    got, want = _compiled_tanh(z), np.tanh(z)
    assert np.max(np.abs(got - want) / np.spacing(np.abs(want))) <= 3.0
    np.testing.assert_allclose(got, want, rtol=5e-16, atol=0)
    zeros = _compiled_tanh(np.array([0.0, -0.0]))
    assert zeros.tolist() == [0.0, 0.0] and np.signbit(zeros).tolist() == [False, True]


def test_compiled_tanh_saturates_to_exactly_one():
    """Exactly +-1 for |z| >= 19 (2 exp(-2|z|) < 2**-54 rounds away), within an ulp of libm's just below;
    NaN stays NaN."""
    if not _kernel.available():
        pytest.skip("numba is not installed")   # the test extra installs it: CI runs this
    z = np.r_[np.linspace(18.5, 19.5, 4001), np.nextafter(19.0, 0), 19.0, 25.0, 1e300, np.inf]
    z = np.r_[z, -z, np.nan]
    y = _compiled_tanh(z)
    a = np.abs(z)
    assert np.all(y[a >= 19.0] == np.sign(z[a >= 19.0]))
    below = a < 19.0
    assert np.all(np.abs(y[below] - np.tanh(z[below])) <= np.spacing(1.0))
    assert np.isnan(y[-1])
