"""Campaign: one trial at a time, checkpointed, resumed after a crash with identical numbers."""

import numpy as np
import pytest

from masilc import (Campaign, GaussianNoise, History, IdentificationError, ILCProblem, LTVAgent, MasilcError,
                    MultiAgentSystem, ReciprocalIOCPLaw, Safeguards, run)
from masilc import IdentificationSpec, RunOptions


def noisy_plant(ex1, seed=5):
    return MultiAgentSystem(ex1.agents, ex1.N, noise=GaussianNoise(0.01), rng=seed)


def assert_same(h1: History, h2: History):
    for name in ("inputs", "outputs", "consensus"):
        np.testing.assert_array_equal(getattr(h1, name), getattr(h2, name))
    for name in ("iocp", "variance", "lifted", "experiments"):
        np.testing.assert_array_equal(getattr(h1.identification, name), getattr(h2.identification, name))
    assert h1.learning_trials == h2.learning_trials
    assert h1.metadata["stop_reason"] == h2.metadata["stop_reason"]


SETTINGS = dict(identification=IdentificationSpec(delta=5.0, repeats=3), options=RunOptions(iterations=12))


@pytest.fixture
def problem(ex1):
    return ILCProblem(ex1.reference, ex1.topology, ex1.u0)


def test_one_trial_at_a_time_equals_run(ex1, problem):
    reference = run(noisy_plant(ex1), problem, **SETTINGS)
    plant = noisy_plant(ex1)
    camp = Campaign(problem, **SETTINGS)
    while not camp.done:
        camp.record(plant.run_trials(camp.next_input()[None])[0])
    assert camp.trials == 3 * 81 + 12 == reference.identification_trials + reference.learning_trials
    assert_same(camp.history(), reference)


@pytest.mark.parametrize("crash_after", [1, 100, 243, 244, 250])
def test_resume_after_a_crash_gives_the_uninterrupted_numbers(tmp_path, ex1, problem, crash_after):
    reference = run(noisy_plant(ex1), problem, **SETTINGS)
    path = tmp_path / "campaign"
    plant = noisy_plant(ex1)            # the hardware: its noise goes on across the crash
    camp = Campaign(problem, checkpoint=path, **SETTINGS)
    for _ in range(crash_after):
        camp.record(plant.run_trials(camp.next_input()[None])[0])
    del camp                            # crash
    camp = Campaign.resume(path)
    assert camp.trials == crash_after
    while not camp.done:
        camp.record(plant.run_trials(camp.next_input()[None])[0])
    assert_same(camp.history(), reference)
    again = Campaign.resume(path)       # the final checkpoint holds the whole run
    assert again.done and again.trials == camp.trials
    assert_same(again.history(), reference)
    names = sorted(p.name for p in path.iterdir())
    assert names == [".lock", "setup.masilc"] + [f"trial_{i:06d}.masilc" for i in range(camp.trials)]  # no temporaries


def test_batches_of_pending_trials(ex1, problem):
    plant = noisy_plant(ex1)
    camp = Campaign(problem, **SETTINGS)
    first = camp.pending_inputs()
    assert first.shape == (3 * 81, 4, 80)
    camp.record(plant.run_trials(first[:10]))
    np.testing.assert_array_equal(camp.pending_inputs(), first[10:])
    camp.record(plant.run_trials(camp.pending_inputs()))
    assert camp.phase == "learning" and camp.pending_inputs().shape == (1, 4, 80)


def test_identification_error_keeps_the_measurements(tmp_path, ex1):
    """A zero IOCP found from the last identification trial: the data is saved, resume says the same."""
    agent = LTVAgent([[0.5]], b=lambda t: [0.0 if t == 2 else 1.0], c=[1.0])
    plant = MultiAgentSystem([agent], 4)
    from masilc import Topology

    problem = ILCProblem(np.ones(4), Topology([[0.0]], [1.0]), 0.0)
    path = tmp_path / "c"
    camp = Campaign(problem, checkpoint=path, options=RunOptions(iterations=3))
    with pytest.raises(IdentificationError, match="t = 2"):
        camp.record(plant.run_trials(camp.pending_inputs()))
    with pytest.raises(IdentificationError, match="t = 2"):
        Campaign.resume(path)


def test_campaign_errors(tmp_path, ex1, problem):
    camp = Campaign(problem, options=RunOptions(iterations=0))
    with pytest.raises(MasilcError, match=r"outputs: expected shape \(4, 80\)"):
        camp.record(np.zeros((4, 79)))
    with pytest.raises(MasilcError, match=r"trial 0 \(identification\) failed on attempt 1: agent 1 returned nan at t = 1"):
        camp.record(np.full((4, 80), np.nan))
    with pytest.raises(MasilcError, match="identification is not complete"):
        camp.history()
    camp.record(MultiAgentSystem(ex1.agents, ex1.N).run_trials(camp.pending_inputs()))
    assert camp.done and camp.history().iterations == 0
    with pytest.raises(MasilcError, match="campaign is done"):
        camp.next_input()
    with pytest.raises(MasilcError, match="nothing more to record"):
        camp.record(np.zeros((4, 80)))

    class MyLaw(ReciprocalIOCPLaw):
        name = "mine"

    with pytest.raises(MasilcError, match="checkpoint: needs the default law"):
        Campaign(problem, law=MyLaw(), checkpoint=tmp_path / "x.npz")
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "setup.masilc").write_bytes(b"\x00" * 100)
    with pytest.raises(MasilcError, match="setup.masilc: truncated or not a masilc checkpoint file"):
        Campaign.resume(bad)
    with pytest.raises(MasilcError, match="is not empty"):
        Campaign(problem, checkpoint=bad)
    with pytest.raises(MasilcError, match="identification: u0 \\+ delta would send"):
        Campaign(problem, safeguards=Safeguards(input_limit=1.0), identification=IdentificationSpec(delta=10.0))


def test_a_lost_trial_file_is_reported(tmp_path, ex1, problem):
    path = tmp_path / "c"
    camp = Campaign(problem, checkpoint=path, **SETTINGS)
    camp.record(noisy_plant(ex1).run_trials(camp.pending_inputs()[:5]))
    camp.close()
    (path / "trial_000002.masilc").unlink()
    with pytest.raises(MasilcError, match="trial 2 is missing"):
        Campaign.resume(path)
