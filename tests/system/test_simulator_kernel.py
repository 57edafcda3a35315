"""The simulator's compiled kernel against the numpy path and the independent loop of conftest."""

from __future__ import annotations

import numpy as np
import pytest

from masilc import LTVAgent, MasilcError, MultiAgentSystem
from masilc.system import _kernel

needs_numba = pytest.mark.skipif(not _kernel.available(), reason="numba not installed")


def random_agents(rng, sizes, N):
    """Distinct random LTV agents with nonzero initial states, state sizes as given."""
    return [LTVAgent(0.9 * np.eye(n) + 0.05 * rng.standard_normal((N, n, n)), rng.standard_normal((N, n)),
                     rng.standard_normal((N, n)), x0=rng.standard_normal(n)) for n in sizes]


def loop_reference(helpers, agents, N, U):
    return helpers.loop_simulate_all([a.matrices(N) for a in agents], [a.x0 for a in agents], U)


@needs_numba
@pytest.mark.parametrize("sizes", [[3] * 7, [1, 2, 3, 4, 3, 1, 5, 2]])
def test_kernel_equals_numpy_and_loop(helpers, sizes):
    rng = np.random.default_rng(3)
    N = 30
    agents = random_agents(rng, sizes, N)
    U = rng.standard_normal((4, len(agents), N))
    y_numba = MultiAgentSystem(agents, N, backend="numba").noise_free_outputs(U)
    y_numpy = MultiAgentSystem(agents, N, backend="numpy").noise_free_outputs(U)
    y_loop = loop_reference(helpers, agents, N, U)
    assert np.abs(y_numba - y_numpy).max() <= 1e-12 * max(1.0, np.abs(y_loop).max())
    np.testing.assert_allclose(y_numba, y_loop, rtol=0, atol=1e-12 * max(1.0, np.abs(y_loop).max()))
    np.testing.assert_allclose(y_numpy, y_loop, rtol=0, atol=1e-12 * max(1.0, np.abs(y_loop).max()))


@needs_numba
def test_parallel_kernel_equals_serial(monkeypatch, helpers):
    rng = np.random.default_rng(4)
    N = 25
    agents = random_agents(rng, [3, 2, 3, 3, 2, 3], N)
    U = rng.standard_normal((3, len(agents), N))
    plant = MultiAgentSystem(agents, N, backend="numba")
    serial = plant.noise_free_outputs(U)
    monkeypatch.setattr(_kernel, "PARALLEL_MIN_WORK", 0)
    _kernel.set_threads(2)
    try:
        parallel = plant.noise_free_outputs(U)
    finally:
        _kernel.set_threads(None)
    np.testing.assert_array_equal(parallel, serial)
    np.testing.assert_allclose(parallel, loop_reference(helpers, agents, N, U), rtol=0, atol=1e-12)


@pytest.mark.parametrize("backend", ["numpy", pytest.param("numba", marks=needs_numba)])
def test_batch_equals_trial_by_trial(backend):
    rng = np.random.default_rng(5)
    N = 20
    agents = random_agents(rng, [2, 3, 3], N)
    plant = MultiAgentSystem(agents, N, backend=backend)
    U = rng.standard_normal((9, 3, N))
    batch = plant.noise_free_outputs(U)
    for k in range(U.shape[0]):
        np.testing.assert_array_equal(plant.noise_free_outputs(U[k]), batch[k])


@pytest.mark.parametrize("block, min_agents, steps, rows",
                         [(7, 1, 4, 3), (4, 2, 1, 512), (1, 1, 15, 1), (3, 3, 6, 2), (100, 50, 2, 7)])
def test_numpy_blocks_equal_one_block(monkeypatch, helpers, block, min_agents, steps, rows):
    """The numpy path cuts a batch into (trials x agents) blocks, time into chunks and
    each chunk's copies into pieces of rows; no cut changes a number."""
    from masilc.system import simulator

    rng = np.random.default_rng(6)
    N = 15
    agents = random_agents(rng, [3, 3, 1, 3, 2, 3, 3], N)
    U = rng.standard_normal((11, len(agents), N))
    plant = MultiAgentSystem(agents, N, backend="numpy")
    whole = plant.noise_free_outputs(U)
    assert whole.flags.c_contiguous
    monkeypatch.setattr(simulator, "_BLOCK", block)
    monkeypatch.setattr(simulator, "_MIN_AGENTS", min_agents)
    monkeypatch.setattr(simulator, "_STEPS", steps)
    monkeypatch.setattr(simulator, "_ROWS", rows)
    cut = plant.noise_free_outputs(U)
    assert cut.flags.c_contiguous
    np.testing.assert_array_equal(cut, whole)
    for k in (0, 5, 10):   # one trial at a time: blocks of agents only
        np.testing.assert_array_equal(plant.noise_free_outputs(U[k]), whole[k])
    np.testing.assert_allclose(whole, loop_reference(helpers, agents, N, U), rtol=0, atol=1e-12)


def test_numpy_block_shape_covers_the_batch(monkeypatch):
    from masilc.system import simulator

    monkeypatch.setattr(simulator, "_BLOCK", 64)
    monkeypatch.setattr(simulator, "_MIN_AGENTS", 8)
    assert simulator._block_shape(1, 1000) == (64, 1)      # one trial: agents only
    assert simulator._block_shape(4, 1000) == (16, 4)      # the whole batch, fewer agents
    assert simulator._block_shape(32, 1000) == (8, 8)      # at least 8 agents: trials cut
    assert simulator._block_shape(32, 5) == (5, 12)        # a small group: all its agents
    assert simulator._block_shape(1000, 1) == (1, 64)


def test_auto_falls_back_to_numpy_without_numba(monkeypatch, ex1):
    monkeypatch.setitem(_kernel._STATE, "ok", False)
    plant = MultiAgentSystem(ex1.agents, ex1.N)
    assert plant.backend == "numpy"
    with pytest.raises(MasilcError, match="numba"):
        MultiAgentSystem(ex1.agents, ex1.N, backend="numba")


def test_unknown_backend_refused(ex1):
    with pytest.raises(MasilcError, match="backend"):
        MultiAgentSystem(ex1.agents, ex1.N, backend="fortran")


@needs_numba
def test_example1_by_kernel_equals_loop(ex1, helpers):
    U = np.full((1, ex1.M, ex1.N), 0.1) + np.linspace(0, 1, ex1.N)
    y = MultiAgentSystem(ex1.agents, ex1.N, backend="numba").noise_free_outputs(U)
    np.testing.assert_allclose(y, helpers.loop_simulate_all(ex1.mats, ex1.x0s, U), rtol=0, atol=1e-12)
