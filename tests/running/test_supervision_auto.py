"""Law auto under supervision: its record and its measured model error across local re-identifications."""

import numpy as np

from masilc import IdentificationSpec, ILCProblem, MultiAgentSystem, RunOptions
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


def drive(camp, respond, until=None):
    while not camp.done and (until is None or camp.trials < until):
        camp.record(respond(camp.next_input()))


def test_reidentification_keeps_every_choice_record_and_resume_repeats_them(tmp_path, uav):
    respond, K = saturating(uav), 120
    whole = campaign(uav, tmp_path / "a", K)
    drive(whole, respond)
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
    # the first validation measured a large error: the choice after each re-identification is made within it
    assert all("model error measured at trial" in d for d in again)
    assert choice["first"]["law"] != choice["law"]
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
