"""LTVAgent.from_statespace against python-control and scipy on Example 3's UAV (eq. 5.9).

The references are python-control's own c2d and forced_response and scipy's
dlsim: masilc's discretisation and simulation must agree with them to
rounding level.  The continuous UAV model and its expm-based ZOH come from
conftest (written from the paper).
"""

from __future__ import annotations

import os

import numpy as np
import pytest
from scipy import signal

from masilc import LTVAgent, MasilcError, MultiAgentSystem

# python-control is in the test extra: CI must run these tests, elsewhere they may skip.
if os.environ.get("CI", "").lower() == "true":
    import control
else:
    control = pytest.importorskip("control")


def simulate(agent, u):
    """masilc's simulator, one agent, one trial: y[i] = y(i+1)."""
    return MultiAgentSystem([agent], len(u)).run_trials(np.asarray(u, float)[None, None, :])[0, 0]


@pytest.fixture
def inputs():
    return np.random.default_rng(5).normal(size=20)


def test_continuous_control_model_matches_c2d_and_forced_response(uav, inputs):
    sysc = control.ss(uav.Ac, uav.Bc[:, None], uav.Cc[None, :], 0)
    agent = LTVAgent.from_statespace(sysc, dt=uav.Ts)
    sysd = control.c2d(sysc, uav.Ts, method="zoh")
    A, b, c = agent.matrices(uav.N)
    scale = np.abs(sysd.A).max()
    assert np.max(np.abs(A[0] - sysd.A)) <= 1e-12 * scale
    np.testing.assert_allclose(b[0], np.asarray(sysd.B).ravel(), rtol=1e-12)
    np.testing.assert_array_equal(c[0], np.asarray(sysd.C).ravel())
    # The expm-based ZOH of conftest, written independently from the paper.
    np.testing.assert_allclose(A[0], uav.Ad, rtol=1e-11, atol=1e-13)
    # forced_response gives y(t) for t = 0..N with u(t); masilc's y[i] is y(i+1).
    T = np.arange(uav.N + 1) * uav.Ts
    ref = control.forced_response(sysd, T=T, U=np.append(inputs, 0.0)).outputs
    y = simulate(agent, inputs)
    np.testing.assert_allclose(y, ref[1:], rtol=1e-10, atol=1e-10 * np.abs(ref).max())


def test_discrete_control_model_is_used_as_is(uav, inputs):
    sysd = control.ss(uav.Ad, uav.Bd[:, None], uav.Cc[None, :], 0, uav.Ts)
    agent = LTVAgent.from_statespace(sysd)
    np.testing.assert_array_equal(agent.matrices(3)[0][0], uav.Ad)
    ref = control.forced_response(sysd, T=np.arange(uav.N + 1) * uav.Ts, U=np.append(inputs, 0.0)).outputs
    np.testing.assert_allclose(simulate(agent, inputs), ref[1:], rtol=1e-10, atol=1e-10 * np.abs(ref).max())
    # The IOCP is c b (the first Markov parameter), as in eq. 3.1.
    assert agent.iocp(4) == pytest.approx([uav.iocp] * 4, rel=1e-14)
    # A dt that agrees is accepted, one that contradicts the model is refused.
    LTVAgent.from_statespace(sysd, dt=uav.Ts)
    with pytest.raises(MasilcError, match="discrete with dt = 0.05"):
        LTVAgent.from_statespace(sysd, dt=0.1)


def test_control_transfer_function_is_converted(uav):
    tf = control.ss2tf(control.ss(uav.Ad, uav.Bd[:, None], uav.Cc[None, :], 0, uav.Ts))
    agent = LTVAgent.from_statespace(tf)
    np.testing.assert_allclose(agent.lifted(uav.N), uav.G1, rtol=1e-8, atol=1e-8 * np.abs(uav.G1).max())


def test_scipy_continuous_and_discrete(uav, inputs):
    lti = signal.StateSpace(uav.Ac, uav.Bc[:, None], uav.Cc[None, :], [[0.0]])
    agent = LTVAgent.from_statespace(lti, dt=uav.Ts)
    np.testing.assert_allclose(agent.matrices(2)[0][0], uav.Ad, rtol=1e-11, atol=1e-13)
    dl = lti.to_discrete(uav.Ts)
    agent_d = LTVAgent.from_statespace(dl)
    _, yout, _ = signal.dlsim(dl, np.append(inputs, 0.0))
    np.testing.assert_allclose(simulate(agent_d, inputs), yout[1:, 0], rtol=1e-10, atol=1e-10 * np.abs(yout).max())
    # A dlti given as a transfer function: 1 / (z - 0.5) has the Markov parameters 0.5^k.
    tf = signal.dlti([1.0], [1.0, -0.5], dt=0.1)
    G = LTVAgent.from_statespace(tf).lifted(5)
    np.testing.assert_allclose(G[:, 0], 0.5 ** np.arange(5), rtol=1e-14)


def test_per_time_models_make_an_ltv_agent(helpers):
    """N + 1 discrete models for t = 0..N: A(t), b(t) from models 0..N-1, c(t) from models 1..N."""
    N = 12
    A, b, c = helpers.stack_matrices(helpers.ex1_A, lambda t: [0, 0, 0.009], lambda t: helpers.ex1_c(0, t), N)
    models = []
    for t in range(N + 1):
        At = np.asarray(helpers.ex1_A(t), float)
        models.append(control.ss(At, [[0.0], [0.0], [0.009]], helpers.ex1_c(0, t)[None, :], 0, True))
    agent = LTVAgent.from_statespace(models)
    np.testing.assert_allclose(agent.lifted(N), helpers.lifted_by_products(A, b, c), rtol=1e-13, atol=1e-15)
    with pytest.raises(MasilcError, match="stacked over 12 time steps"):
        agent.lifted(N + 1)


def test_mimo_and_other_models_refused(uav):
    mimo = control.ss(uav.Ac, np.column_stack([uav.Bc, uav.Bc]), uav.Cc[None, :], np.zeros((1, 2)))
    with pytest.raises(MasilcError, match="SISO.*2 input"):
        LTVAgent.from_statespace(mimo, dt=0.05)
    two_out = signal.StateSpace(uav.Ac, uav.Bc[:, None], np.vstack([uav.Cc, uav.Cc]), np.zeros((2, 1)))
    with pytest.raises(MasilcError, match="1 input.*2 output"):
        LTVAgent.from_statespace(two_out, dt=0.05)
    with pytest.raises(MasilcError, match="continuous; give the sample time dt"):
        LTVAgent.from_statespace(control.ss(uav.Ac, uav.Bc[:, None], uav.Cc[None, :], 0))
    with pytest.raises(MasilcError, match="feedthrough"):
        LTVAgent.from_statespace(control.ss([[0.5]], [[1.0]], [[1.0]], [[2.0]], True))
    with pytest.raises(MasilcError, match="expected a python-control"):
        LTVAgent.from_statespace(np.eye(2))
    with pytest.raises(MasilcError, match="different state sizes"):
        LTVAgent.from_statespace([control.ss([[0.5]], [[1]], [[1]], 0, True),
                                  control.ss(np.eye(2) * 0.5, [[1], [0]], [[1, 0]], 0, True)])
    with pytest.raises(MasilcError, match="dt .sample time.: must be > 0"):
        LTVAgent.from_statespace(control.ss(uav.Ac, uav.Bc[:, None], uav.Cc[None, :], 0), dt=-1.0)
