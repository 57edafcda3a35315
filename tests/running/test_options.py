"""run()'s and Campaign's arguments: one identification spec, one run-options object.

The facts checked come from outside the code under test: the trial count
Q·(N+1) + K of the paper's N-step identification (Theorem 3, Remark 4),
the same run built along two paths (a spec's δ and Q, or the design
given whole), and a refinement asked for by the spec equal to the law
wrapped by hand.
"""

from __future__ import annotations

import inspect

import numpy as np
import pytest

from masilc import (Campaign, IdentificationSpec, ILCProblem, LTVAgent, MasilcError, MultiAgentSystem, RunOptions,
                    Topology, TrialFunctionPlant, identify, run)
from masilc.identification.comb import CombDesign
from masilc.identification.design import NStepDesign
from masilc.laws.adaptive import AdaptiveLaw
from masilc.laws.reciprocal import ReciprocalIOCPLaw

N = 6
TOPO = Topology([[0.0, 0.0], [-0.5, 0.5]], [0.8, 0.0])   # leader -> 1 -> 2


def plant():
    return MultiAgentSystem([LTVAgent([[0.3]], [1.0], [1.0]), LTVAgent([[0.5]], [0.8], [1.2])], horizon=N)


def problem():
    return ILCProblem(np.sin(np.arange(1, N + 1)), TOPO, u0=0.0)


def test_run_and_campaign_take_at_most_ten_parameters():
    assert len(inspect.signature(run).parameters) <= 10
    assert len(inspect.signature(Campaign.__init__).parameters) - 1 <= 10   # self aside


def test_the_spec_runs_q_times_n_plus_one_identification_trials():
    h = run(plant(), problem(), identification=IdentificationSpec(delta=0.5, repeats=3),
            options=RunOptions(iterations=7, analysis=False), supervision=False)
    assert h.identification_trials == 3 * (N + 1)
    assert h.learning_trials == 7 and h.iterations == 7


def test_shorthand_and_design_give_the_same_run():
    a = run(plant(), problem(), identification=IdentificationSpec(delta=0.5, repeats=2),
            options=RunOptions(iterations=5))
    b = run(plant(), problem(), identification=IdentificationSpec(design=NStepDesign(delta=0.5, repeats=2)),
            options=RunOptions(iterations=5))
    np.testing.assert_array_equal(a.inputs, b.inputs)
    np.testing.assert_array_equal(a.identification.iocp, b.identification.iocp)


def test_spec_attributes_read_the_design():
    spec = IdentificationSpec(design=CombDesign(spacing=2, delta=0.25, repeats=2))
    assert (spec.method, spec.delta, spec.repeats) == ("comb", 0.25, 2)
    assert IdentificationSpec().method == "n-step" and IdentificationSpec().repeats == 1


def test_a_reused_model_costs_no_identification_trial():
    model = identify(plant(), problem().u0, delta=0.5)
    sim, sent = plant(), []

    def trial(u):
        sent.append(u)
        return sim.run_trials(u[None])[0]

    h = run(TrialFunctionPlant(trial, n_agents=2, horizon=N), problem(), identification=model,
            options=RunOptions(iterations=4))
    assert len(sent) == h.learning_trials == 4 + 1   # iteration 0 is a trial of its own, no identification trial
    assert h.identification is model


def test_the_spec_refinement_wraps_the_law():
    spec = IdentificationSpec(delta=0.5, refine="rls", forgetting=0.9)
    camp = Campaign(problem(), identification=spec, options=RunOptions(iterations=3))
    assert camp.law == AdaptiveLaw(base=ReciprocalIOCPLaw(), refine="rls", forgetting=0.9)
    by_spec = run(plant(), problem(), identification=spec, options=RunOptions(iterations=6))
    by_hand = run(plant(), problem(), law=AdaptiveLaw(base=ReciprocalIOCPLaw(), refine="rls", forgetting=0.9),
                  identification=IdentificationSpec(delta=0.5), options=RunOptions(iterations=6))
    np.testing.assert_array_equal(by_spec.inputs, by_hand.inputs)
    assert by_spec.metadata["law"] == "adaptive"


@pytest.mark.parametrize("make, field", [
    (lambda: RunOptions(iterations=-1), "options.iterations"),
    (lambda: RunOptions(iterations=2.5), "options.iterations"),
    (lambda: RunOptions(tolerance=float("nan")), "options.tolerance"),
    (lambda: RunOptions(analysis="yes"), "options.analysis"),
    (lambda: RunOptions(allow_large=1), "options.allow_large"),
    (lambda: RunOptions(metadata=[1]), "options.metadata"),
    (lambda: RunOptions(metadata={"x": object()}), "options.metadata"),
    (lambda: RunOptions(keep=0), "options.keep"),
    (lambda: RunOptions(stream=3), "options.stream"),
    (lambda: RunOptions(retries=-1), "options.retries"),
    (lambda: IdentificationSpec(memory=0), "identification.memory"),
    (lambda: IdentificationSpec(batch_memory="1G"), "identification.batch_memory"),
    (lambda: IdentificationSpec(lifted="some"), "identification.lifted"),
    (lambda: IdentificationSpec(refine="kalman"), "identification.refine"),
    (lambda: IdentificationSpec(forgetting=1.5), "identification.forgetting"),
    (lambda: IdentificationSpec(design="n-step"), "identification.design"),
    (lambda: IdentificationSpec(design=NStepDesign(), delta=2.0), "identification.delta"),
    (lambda: run(plant(), problem(), options={"iterations": 3}), "options"),
    (lambda: run(plant(), problem(), identification=NStepDesign()), "identification"),
    (lambda: Campaign(problem(), options=40), "options"),
])
def test_bad_arguments_are_refused_naming_the_field(make, field):
    with pytest.raises(MasilcError) as info:
        make()
    assert str(info.value).startswith(field + ":") or str(info.value).startswith(field + " ")


def test_options_keep_their_own_metadata():
    meta = {"case": 1}
    opts = RunOptions(metadata=meta)
    meta["case"] = 2
    assert opts.metadata == {"case": 1}
