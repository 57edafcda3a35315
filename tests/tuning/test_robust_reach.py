"""Robust scoring when the measured model error is a multiple of the model: steps sized to it, and the fallback.

The plants are Example 1's agents with their input gain b scaled (the plant is that factor times the identified
model, exactly), simulated by the plant itself, not by the forecast that made the choice.
"""

import numpy as np
import pytest

from masilc import ILCProblem, LTVAgent, MultiAgentSystem, RunOptions, identify, run
from masilc.identification.model_error import ModelError
from masilc.laws import ReciprocalIOCPLaw
from masilc.tuning import recommend
from masilc.tuning.robust import conservative_variants, robust_choice, step_factors
from conftest import EX1_B, ex1_A, ex1_c

K = 30


def scaled(ex1, factor):
    return MultiAgentSystem([LTVAgent(A=ex1_A, b=factor * EX1_B, c=(lambda t, j=j: ex1_c(j, t))) for j in range(4)],
                            ex1.N)


@pytest.fixture(scope="module")
def ex1_model(ex1):
    return identify(MultiAgentSystem(ex1.agents, ex1.N), ex1.u0)


def true_errors(ex1, factor, law, model):
    problem = ILCProblem(ex1.reference, ex1.topology, ex1.u0)
    h = run(scaled(ex1, factor), problem, law=law, identification=model, supervision=False,
            options=RunOptions(iterations=K, analysis=False))
    return np.asarray(h.true_error_max, dtype=float).max(axis=1)


def test_step_factors_reach_the_measured_gain():
    assert step_factors() == (0.5, 0.25)
    assert step_factors(1.8) == (0.5, 0.25)
    assert step_factors(8.0) == (0.5, 0.25, 0.125, 0.0625)
    gains = sorted(v.gain for _, v in conservative_variants(ReciprocalIOCPLaw(gain=1.0), reach=10.0))
    assert gains == pytest.approx([0.05, 0.1, 0.25, 0.5])


def test_a_validated_gain_error_of_several_times_the_model_is_learnt_through(ex1, ex1_model):
    """ε = 2 at the validation (the plant's change up to 1 + 2·2 = 5 times the predicted): the choice must keep the
    error within 1.05 x the initial on a plant of 5 x the model's gain, and still learn on the model itself."""
    problem = ILCProblem(ex1.reference, ex1.topology, ex1.u0)
    error = ModelError(noise_std=0.0, standard_error=np.zeros((4, ex1.N)), validation=np.full(4, 2.0),
                       validation_sigma=np.zeros(4), validated_at=1)
    rec = recommend(problem, ex1_model, iterations=K, tolerance=1e-3, model_error=error)
    assert rec.robust is not None and "robust on all" in rec.reason
    on_model = recommend(problem, ex1_model, iterations=K, tolerance=1e-3).choice
    fast = true_errors(ex1, 5.0, on_model, ex1_model)
    assert not (np.all(np.isfinite(fast)) and fast.max() <= 1.05 * fast[0])     # the fastest law does not survive it
    high = true_errors(ex1, 5.0, rec.choice, ex1_model)
    assert np.all(np.isfinite(high)) and high.max() <= 1.05 * high[0]
    nominal = true_errors(ex1, 1.0, rec.choice, ex1_model)
    assert nominal.max() <= 1.05 * nominal[0] and nominal[-1] < 0.5 * nominal[0]


def test_when_no_candidate_is_robust_the_one_that_lasts_longest_is_chosen(ex1, ex1_model):
    """All three gains of the paper's law diverge on a plant of 8 x the model's gain (γ·8·λ_max(P) > 2); the smallest
    gain diverges last and is chosen, whatever the order of the candidates."""
    problem = ILCProblem(ex1.reference, ex1.topology, ex1.u0)
    cands = [(f"paper {g:g}", ReciprocalIOCPLaw(gain=g)) for g in (2.0, 1.0, 0.5)]
    rc = robust_choice(cands, problem, ex1_model, 20, np.zeros((4, ex1.N)), relative=np.full(4, 3.5))
    assert not any(ok for *_, ok in rc.scored)
    assert rc.label == "paper 0.5" and "stays within the bound longest" in rc.reason
    # the plant agrees: the smaller gain's true error leaves the bound later
    def left_at(g):
        e = true_errors(ex1, 8.0, ReciprocalIOCPLaw(gain=g), ex1_model)
        out = ~(np.isfinite(e) & (e <= 1.05 * e[0]))
        return int(np.argmax(out)) if out.any() else len(e)
    assert left_at(0.5) >= left_at(1.0) >= left_at(2.0)
