"""The blocked kernel of continuous formula kinds (pairs innermost, vectorised) gives the interleaved kernel's
bits: on every branch of its own tanh, sin and cos, nested libm calls, functions of t, a diverging agent, a
partial last block and two threads."""

from __future__ import annotations

import numpy as np
import pytest

from masilc import MultiAgentSystem
from masilc.errors import MasilcError
from masilc.system import _kernel
from masilc.system.nonlinear import NonlinearAgent
from masilc.system.nonlinear_formula import BLOCK

from conftest import ARM, MIXED

pytestmark = pytest.mark.skipif(not _kernel.available(), reason="numba is not installed")  # the test extra has it


def _both(kind, x0, params, u):
    m = u.shape[1]
    # a writable copy, as the simulator passes x0: numba compiles a read-only array (a broadcast view) as a
    # signature of its own, which would compile each kernel twice
    x0 = np.array(np.broadcast_to(np.asarray(x0, dtype=float), (m, kind.n)))
    out = {}
    for layout in ("interleaved", "blocked"):
        y = np.full(u.shape, -1.0)
        assert kind.compiled(x0, params, u, y, force=True, layout=layout)
        out[layout] = y
    return out["interleaved"], out["blocked"]


def test_robot_arm_on_every_branch_of_tanh_and_sin():
    """Inputs from tiny (velocities below tanh's 0.3 / 0.01 and its exp branch) to large (saturated friction,
    angles over many turns); 3 trials x 37 agents is a full block and a partial one."""
    rng = np.random.default_rng(11)
    m = 37
    params = {"m": rng.uniform(0.5, 1.5, m), "l": rng.uniform(0.2, 0.4, m), "Jm": np.full(m, 0.01),
              "b": rng.uniform(0.0, 0.1, m), "fc": rng.uniform(0.0, 0.2, m)}
    scale = np.array([1e-4, 0.05, 3.0])[:, None, None] * rng.uniform(0.5, 2.0, (1, m, 1))
    u = scale * rng.normal(size=(3, m, 150))
    a, b = _both(ARM, rng.uniform(-0.1, 0.1, (m, 2)), params, u)
    assert 3 * m > BLOCK
    assert a.tobytes() == b.tobytes()
    assert np.all(np.isfinite(a))
    v = np.abs(np.diff(a, axis=2)) / 0.01 / 0.01   # |x2| / 0.01, roughly: the tanh argument
    assert np.any(v < 0.3) and np.any((v > 1) & (v < 19)) and np.any(v > 19)


@pytest.mark.slow
def test_nested_calls_functions_of_t_powers_and_input_functions():
    rng = np.random.default_rng(12)
    m = 9
    params = {"k": rng.uniform(0.5, 2.0, m), "c": rng.uniform(0.0, 0.3, m), "v": np.zeros(m), "w": np.zeros(m)}
    u = rng.normal(size=(2, m, 80))
    a, b = _both(MIXED, rng.uniform(-1, 1, (m, 3)), params, u)
    assert a.tobytes() == b.tobytes()
    one = {"k": 1.0, "c": 0.1, "v": 0.0, "w": 0.0}
    plant = [NonlinearAgent.from_dynamics(MIXED, [0.1, 0.0, 0.2], one)]
    y = MultiAgentSystem(plant, 80, backend="numba").run_trials(u[:, :1])
    want = MultiAgentSystem(plant, 80, backend="numpy").run_trials(u[:, :1])
    np.testing.assert_allclose(y, want, rtol=1e-12, atol=1e-13)   # libm's tanh and sin against the kernel's own


def test_sin_beyond_its_reduction_range_and_a_diverging_agent():
    """sin of states past 1e5 (libm's, by the scalar pass), and an agent whose state overflows to inf and
    NaN: the same bits, every NaN numpy's."""
    m = 6
    params = {"k": np.ones(m), "c": np.full(m, 0.1), "v": np.array([3e7, -2e7, 0.0, 5e6, 0.0, 0.0]),
              "w": np.array([0.0, 0.0, 0.0, 0.0, 50.0, 0.0])}
    u = np.random.default_rng(14).normal(size=(2, m, 60))
    a, b = _both(MIXED, np.full((m, 3), 0.5), params, u)
    assert a.tobytes() == b.tobytes()
    assert set(a[np.isnan(a)].view(np.uint64).tolist()) == {np.array(np.nan).view(np.uint64).item()}  # numpy's NaN
    assert np.isnan(a[:, 4]).any() and np.isfinite(a[:, 2]).all() and np.isfinite(a[:, 0]).all()


def test_two_threads_give_the_bits_of_one(monkeypatch):
    rng = np.random.default_rng(13)
    m = 40
    params = {"m": rng.uniform(0.5, 1.5, m), "l": np.full(m, 0.3), "Jm": np.full(m, 0.01),
              "b": np.full(m, 0.05), "fc": np.full(m, 0.1)}
    u = rng.normal(size=(8, m, 200))
    x0 = np.zeros((m, 2))
    ys = []
    for threads in (1, 2):
        monkeypatch.setattr(_kernel, "usable_threads", lambda threads=threads: threads)
        y = np.empty(u.shape)
        ARM.compiled(x0, params, u, y, force=True)
        ys.append(y)
    assert ys[0].tobytes() == ys[1].tobytes()
    assert ys[0].tobytes() == _both(ARM, x0, params, u)[0].tobytes()


def test_unknown_layout_is_refused():
    with pytest.raises(MasilcError, match="layout: expected one of blocked, interleaved"):
        ARM.compiled(np.zeros((1, 2)), {p: np.ones(1) for p in ARM.param_names}, np.zeros((1, 1, 3)),
                     np.empty((1, 1, 3)), force=True, layout="simd")
