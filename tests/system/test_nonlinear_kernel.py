"""The compiled formula kernels: their own sin and cos against libm's, and the interleaved (trial, agent)
pairs against each pair alone."""

from __future__ import annotations

import numpy as np
import pytest

from masilc import MultiAgentSystem
from masilc.system import _kernel
from masilc.system.nonlinear import NonlinearAgent
from masilc.system.nonlinear_formula import FormulaDynamics

from conftest import MIXED


@pytest.mark.parametrize("name, ref", [("sin", np.sin), ("cos", np.cos)])
def test_compiled_sin_and_cos_are_within_two_ulp_of_libm(name, ref):
    """The kernel's sin/cos (Cody-Waite reduction and polynomials) against numpy's (glibc's) over the range
    it computes itself, the quadrant boundaries and the arguments it hands to libm."""
    if not _kernel.available():
        pytest.skip("numba is not installed")   # the test extra installs it: CI runs this
    k = np.arange(-2000, 2001, dtype=float) * (np.pi / 4)
    z = np.r_[np.random.default_rng(5).uniform(-1e5, 1e5, 20000), np.linspace(-20, 20, 20001), k,
              np.nextafter(k, np.inf), np.nextafter(k, -np.inf), np.geomspace(1e-300, 1.0, 400),
              -np.geomspace(1e-300, 1.0, 400), 355.0, 103993.0, 1e5, np.nextafter(1e5, np.inf), 3e5, -7e8,
              5e-324, 0.0, -0.0, np.inf, -np.inf, np.nan]
    kind = FormulaDynamics("x1", x=[f"{name}(u)"])
    y = MultiAgentSystem([NonlinearAgent.from_dynamics(kind, [0.0])], z.size, backend="numba").run_trials(z[None, None])
    with np.errstate(invalid="ignore"):
        want = ref(z)
    got = y[0, 0]
    finite = np.isfinite(want)
    assert np.array_equal(np.isnan(got), np.isnan(want))
    ulp = np.spacing(np.abs(want[finite]))
    assert np.max(np.abs(got[finite] - want[finite]) / ulp) <= 2.0
    assert np.all(np.abs(got[np.abs(z) <= 20] - want[np.abs(z) <= 20]) <= ulp[np.abs(z[finite]) <= 20])   # 1 ulp
    assert np.array_equal(np.signbit(got[z == 0]), np.signbit(want[z == 0]))   # sin(-0.0) = -0.0


def test_interleaved_pairs_give_the_bits_of_each_pair_alone():
    """The compiled kernel runs (trial, agent) pairs LANES at a time; an odd count repeats the last pair.
    (The kind of tests/conftest.py, without its drift and overflow: its kernel is compiled once for both files.)"""
    if not _kernel.available():
        pytest.skip("numba is not installed")   # the test extra installs it: CI runs this
    kind = MIXED
    rng = np.random.default_rng(8)
    agents = [NonlinearAgent.from_dynamics(kind, rng.uniform(-0.2, 0.2, kind.n),
                                           {"k": float(rng.uniform(0.5, 1.5)), "c": float(rng.uniform(0.5, 1.5)),
                                            "v": 0.0, "w": 0.0}) for _ in range(5)]
    N, B = 30, 3                                   # 15 pairs: an odd number
    u = rng.normal(size=(B, 5, N))
    y = MultiAgentSystem(agents, N, backend="numba").run_trials(u)
    for j, a in enumerate(agents):
        alone = MultiAgentSystem([a], N, backend="numba")
        for k in range(B):
            np.testing.assert_array_equal(y[k, j], alone.run_trials(u[k:k + 1, j:j + 1])[0, 0])
    np.testing.assert_allclose(y, MultiAgentSystem(agents, N, backend="numpy").run_trials(u), rtol=1e-12, atol=1e-13)
