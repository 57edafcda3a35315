"""The compiled formula kernel's tanh: exactly +-1 where (1 - w)/(1 + w) rounds to 1, without exp."""

from __future__ import annotations

import numpy as np
import pytest

from masilc import MultiAgentSystem
from masilc.system import _kernel
from masilc.system.nonlinear import NonlinearAgent
from masilc.system.nonlinear_formula import FormulaDynamics


def test_compiled_tanh_saturates_to_exactly_one_where_its_formula_does():
    if not _kernel.available():
        pytest.skip("numba is not installed")   # the test extra installs it: CI runs this
    z = np.r_[np.linspace(18.5, 19.5, 4001), np.nextafter(19.0, 0), 19.0, 25.0, 1e300, np.inf]
    z = np.r_[z, -z, np.nan]
    kind = FormulaDynamics("x1", x=["tanh(u)"])
    y = MultiAgentSystem([NonlinearAgent.from_dynamics(kind, [0.0])], z.size, backend="numba").run_trials(z[None, None])
    a = np.abs(z)
    w = np.exp(-2.0 * a)
    formula = np.copysign((1.0 - w) / (1.0 + w), z)   # the kernel's branch for |z| > 0.3, in numpy
    np.testing.assert_array_equal(y[0, 0], formula)
    assert np.all(np.abs(y[0, 0][a >= 19.0]) == 1.0)
    assert np.isnan(y[0, 0][-1])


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
