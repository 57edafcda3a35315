"""Agents made from one python-control nlsys are one kind: simulated together, the float
parameters per agent, the same outputs as each agent alone and as an independent loop."""

from __future__ import annotations

import math

import numpy as np
import pytest

from masilc import MultiAgentSystem
from masilc.errors import MasilcError
from masilc.system.nonlinear import NonlinearAgent

control = pytest.importorskip("control")   # in the test extra: CI runs these


class Counting:
    """An nlsys right-hand side that counts its calls: a kind is one call per stage for all agents."""

    def __init__(self, elementwise: bool = True):
        self.calls = 0
        self.elementwise = elementwise

    def __call__(self, t, x, u, p):
        self.calls += 1
        if not self.elementwise and float(np.size(x[0])) > 1:   # written for one point only
            raise TypeError("one point at a time")
        J = p["m"] * p["l"] ** 2
        return np.array([x[1], (u[0] - p["m"] * 9.81 * p["l"] * np.sin(x[0]) - p["b"] * x[1]) / J])


def loop_rk4(m, x0, u, dt, substeps, l=0.3, b=0.05):
    """Zero-order-hold RK4 of the arm in plain Python floats (independent of masilc)."""
    def rhs(x, ut):
        return [x[1], (ut - m * 9.81 * l * math.sin(x[0]) - b * x[1]) / (m * l * l)]
    h = dt / substeps
    x = [float(v) for v in x0]
    y = []
    for ut in u:
        for _ in range(substeps):
            k1 = rhs(x, ut)
            k2 = rhs([a + h / 2 * c for a, c in zip(x, k1)], ut)
            k3 = rhs([a + h / 2 * c for a, c in zip(x, k2)], ut)
            k4 = rhs([a + h * c for a, c in zip(x, k3)], ut)
            x = [a + h / 6 * (p + 2 * q + 2 * r + s) for a, p, q, r, s in zip(x, k1, k2, k3, k4)]
        y.append(x[0])
    return np.array(y)


def arms(rhs, masses, substeps=3):
    sys = control.nlsys(rhs, lambda t, x, u, p: x[0], inputs=1, outputs=1, states=2, dt=0,
                        params={"m": 1.0, "l": 0.3, "b": 0.05})
    return [NonlinearAgent.from_nlsys(sys, 0.02, x0=[0.1 * j, 0.0], substeps=substeps, params={"m": m})
            for j, m in enumerate(masses)]


@pytest.mark.parametrize("elementwise", [True, False])
def test_agents_of_one_nlsys_run_together_with_their_own_parameters(elementwise):
    rhs = Counting(elementwise)
    masses = [0.8, 1.0, 1.25, 0.9, 1.1]
    agents = arms(rhs, masses)
    N, B = 12, 2
    u = np.random.default_rng(3).normal(size=(B, len(masses), N))
    plant = MultiAgentSystem(agents, N, backend="numpy")
    rhs.calls = 0
    y = plant.run_trials(u)
    for j, m in enumerate(masses):
        for k in range(B):
            np.testing.assert_allclose(y[k, j], loop_rk4(m, [0.1 * j, 0.0], u[k, j], 0.02, 3),
                                       rtol=1e-12, atol=1e-14)
    stages = N * 3 * 4
    if elementwise:
        assert rhs.calls == stages                       # one call per stage for all agents and trials
    else:
        assert rhs.calls == stages * B * len(masses)     # point by point, as python-control calls it


def test_one_kind_equals_each_agent_alone():
    masses = [0.7, 1.3, 1.0]
    agents = arms(Counting(), masses, substeps=2)
    N = 15
    u = np.random.default_rng(4).normal(size=(1, 3, N))
    together = MultiAgentSystem(agents, N, backend="numpy").run_trials(u)
    for j, a in enumerate(agents):
        np.testing.assert_array_equal(together[0, j], a.simulate(u[0, j]))


def test_different_systems_or_fixed_parameters_are_different_kinds():
    rhs = Counting()
    sys = control.nlsys(rhs, lambda t, x, u, p: x[0], inputs=1, outputs=1, states=2, dt=0,
                        params={"m": 1.0, "l": 0.3, "b": 0.05})
    same = NonlinearAgent.from_nlsys(sys, 0.02, params={"m": 2.0})
    other_l = NonlinearAgent.from_nlsys(sys, 0.02, params={"m": 2.0, "l": np.array(0.4)})   # not a float
    other_steps = NonlinearAgent.from_nlsys(sys, 0.02, substeps=5)
    base = NonlinearAgent.from_nlsys(sys, 0.02)
    assert same.dynamics.key == base.dynamics.key
    assert len({a.dynamics.key for a in (base, other_l, other_steps)}) == 3
    # the array-valued l is used as given
    u = np.ones(8)
    ref = loop_rk4(2.0, [0.0, 0.0], u, 0.02, 10, l=0.4)
    np.testing.assert_allclose(other_l.simulate(u), ref, rtol=1e-12, atol=1e-14)


def test_a_nonfinite_parameter_is_refused():
    with pytest.raises(MasilcError, match=r"params\['m'\]"):
        arms(Counting(), [float("nan")])
