"""Law auto under supervision: its record and its measured model error across local re-identifications."""

import numpy as np

import pytest

from masilc import IdentificationSpec, ILCProblem, MultiAgentSystem, RunOptions, TrialFunctionPlant
from masilc.running.campaign import Campaign
from masilc.tuning.auto_law import AutoLaw

UMAX = 0.04   # a saturating actuator: the agent receives UMAX·tanh(u/UMAX)


def saturating(uav):
    sim = MultiAgentSystem([uav.agent] * 4, uav.N)
    return lambda u: sim.run_trials((UMAX * np.tanh(np.asarray(u) / UMAX))[None])[0]


def campaign(uav, path, K):
    problem = ILCProblem(uav.reference, uav.topology, 0.03)
    return Campaign(problem, law=AutoLaw(iterations=K), identification=IdentificationSpec(delta=0.005),
                    checkpoint=path, options=RunOptions(iterations=K, analysis=False))


def drive(camp, respond, until=None, watch=None):
    while not camp.done and (until is None or camp.trials < until):
        camp.record(respond(camp.next_input()))
        if watch is not None:
            watch(camp)


def test_reidentification_keeps_every_choice_record_and_resume_repeats_them(tmp_path, uav):
    respond, K = saturating(uav), 120
    whole = campaign(uav, tmp_path / "a", K)
    trusted = {}   # after each re-identification: the trust region's ε_j and the miss that triggered it

    def watch(camp):
        sup = None if camp.loop is None else camp.loop.supervisor
        if sup is not None and sup.reidentified and sup.reidentified not in trusted:
            trigger = [d for d in sup.decisions if d.action == "reidentify"][-1]
            trusted[sup.reidentified] = (sup.trust.model_error.copy(), trigger.miss)

    drive(whole, respond, watch=watch)
    hist = whole.history()
    sup, choice = hist.metadata["supervision"], hist.metadata["law_choice"]
    done = [d["k"] for d in sup["decisions"] if d["action"] == "reidentified"]
    assert done, "the saturating actuator should make the supervisor identify again"
    decisions = choice["decisions"]
    ks = [int(d.split(":")[0].removeprefix("k = ")) for d in decisions]
    again = [d for d in decisions if "identified again" in d]
    # the validations of the first model come before the first re-identification, and stay
    assert any("validation" in d for d in decisions[:ks.index(done[0])])
    assert len(again) == len(done) and ks == sorted(ks)
    # the run measured a large error: the choice after each re-identification is made on plants within it
    assert all("drawn within the model error the run measured" in d for d in again)
    assert choice["first"]["law"] != choice["law"]
    # the trust region holds the new model to at least the miss of the old one's predictions that triggered it
    assert trusted and all(np.all(eps >= miss) for eps, miss in trusted.values())
    # resumed from a checkpoint cut after the first re-identification: the same record
    part = campaign(uav, tmp_path / "b", K)
    drive(part, respond, until=hist.identification_trials + done[0] + 3)
    part.close()
    resumed = Campaign.resume(tmp_path / "b")
    drive(resumed, respond)
    again_hist = resumed.history()
    assert again_hist.metadata["law_choice"] == choice
    assert again_hist.metadata["supervision"] == sup
    assert again_hist.inputs.tobytes() == hist.inputs.tobytes()


# ------------------------------------------------------------------ method auto: a model with a zero IOCP

def test_method_auto_refuses_a_zero_first_markov_parameter_and_a_reidentification_that_finds_one_is_recorded(ex1, ex1_plant):
    """The refusal stays for a plant whose u(0) of agent 1 never reaches its output; a local re-identification
    (method auto) around an input where it stops reaching it is a failed re-identification, not a crash."""
    from masilc import run
    from masilc.errors import IdentificationError
    from masilc.identification.auto import AutoDesign

    problem = ILCProblem(ex1.reference, ex1.topology, ex1.u0)
    spec = IdentificationSpec(design=AutoDesign(delta=1.0))

    def deaf(u):   # agent 1's input at t = 0 held at u0: its first Markov parameter there is zero
        u = np.array(u, dtype=float)
        u[0, 0] = ex1.u0
        return u

    with pytest.raises(IdentificationError, match=r"agent 1, t = 0: identified IOCP .* is zero or near zero"):
        run(TrialFunctionPlant(lambda u: ex1_plant.run_trials(deaf(u)[None])[0], 4, ex1.N), problem,
            identification=spec, options=RunOptions(iterations=5, analysis=False))

    base = ex1_plant.run_trials(np.full((1, 4, ex1.N), ex1.u0))[0]
    ident = []

    def respond(i, u):   # after its identification the plant answers the wrong way and agent 1's u(0) is lost
        if not ident or i < ident[0]:
            return ex1_plant.run_trials(u[None])[0]
        return 2 * base - ex1_plant.run_trials(deaf(u)[None])[0]

    camp = Campaign(problem, identification=spec, options=RunOptions(iterations=200, analysis=False))
    sent = 0
    while not camp.done:
        if camp.phase != "identification" and not ident:
            ident.append(camp.trials)
        camp.record(respond(sent, camp.next_input()))
        sent += 1
    hist = camp.history()
    sup = hist.metadata["supervision"]
    failed = [d for d in sup["decisions"] if "failed" in d["text"] and "is zero or near zero" in d["text"]]
    assert failed and sup["reidentifications"] == 0
    assert any(d["action"] == "reidentify" for d in sup["decisions"])
    # a design that failed around an input is not run there again (it would spend its trials for the same refusal)
    around = [hist.inputs[d["best_k"]] for d in sup["decisions"] if d["action"] == "reidentify"]
    assert all(not np.array_equal(a, b) for i, a in enumerate(around) for b in around[:i])
    assert sent == hist.identification_trials + hist.learning_trials


def test_a_choice_after_a_reidentification_is_made_within_the_misses_that_triggered_it(uav):
    """With no validation error on record, the supervisor's miss decides: large, the choice is made on plants
    drawn within it; none, the choice is the one a fresh auto makes on the new model."""
    from masilc.identification import identify

    sim = MultiAgentSystem([uav.agent] * 4, uav.N)
    problem = ILCProblem(uav.reference, uav.topology, 0.0)
    model = identify(sim, problem.u0, 1.0)
    law = AutoLaw(iterations=40)
    previous = law.init(problem, model)
    fresh = law.renewed(previous, problem, model, start=0, k=0)
    assert fresh.law == previous.law and fresh.recommendation.robust is None
    assert fresh.decisions[-1].startswith("k = 0: identified again") and "on the new model" in fresh.decisions[-1]
    missed = law.renewed(previous, problem, model, start=3, k=5, missed=(4, 0.75))
    rec = missed.recommendation
    assert rec.model_error.relative == 0.75 and rec.model_error.validated_at == 4 and rec.robust is not None
    assert "missed by 0.75 of the predicted change at trial 4" in missed.decisions[-1]
    assert missed.offset == 3 and missed.context is not None and "y_prev" not in missed.context
