"""Hidden models: random stable LTV agents on random directed graphs, never tuned on.

Auto (identification ``auto`` and the law ``auto``)
must never let the true error rise above its initial value and must never
need more plant trials than the paper's method (N-step + eq. 3.14) to
reach the tolerance.
"""

import numpy as np
import pytest

from conftest import hidden_case

from masilc import IdentificationSpec, RunOptions, run
from masilc.identification.auto import AutoDesign
from masilc.identification.design import NStepDesign
from masilc.laws.base import make_law
from masilc.laws.reciprocal import ReciprocalIOCPLaw


def trials_to(hist, tol):
    e = hist.true_error_max.max(axis=1)
    first = hist.identification_trials + hist.learning_trials - hist.iterations
    hit = np.flatnonzero(e <= tol)
    return None if not hit.size else int(first + hit[0])


@pytest.mark.parametrize("seed", range(4))
def test_auto_on_hidden_models(seed):
    plant, problem = hidden_case(seed)
    K, tol = 120, 1e-3
    paper = run(plant, problem, law=ReciprocalIOCPLaw(),
                identification=IdentificationSpec(design=NStepDesign(delta=1.0)),
                options=RunOptions(iterations=K, tolerance=tol, analysis=False))
    law = make_law("auto", iterations=K, tolerance=tol)
    auto = run(plant, problem, law=law, identification=IdentificationSpec(design=AutoDesign(delta=1.0)),
               options=RunOptions(iterations=K, tolerance=tol, analysis=False))
    e = auto.true_error_max.max(axis=1)
    assert np.all(np.isfinite(e)) and e.max() <= e[0] * (1 + 1e-9)          # never above the initial error
    assert auto.identification_trials <= problem.horizon + 1                  # never more than N-step
    tp, ta = trials_to(paper, tol), trials_to(auto, tol)
    if tp is not None:   # the paper's method reaches the tolerance: auto reaches it too, with no more trials
        assert ta is not None and ta <= tp
    else:                # it does not within K (seed 1): auto ends no worse after as many trials
        assert e[-1] <= paper.true_error_max.max(axis=1)[-1]
