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
