"""Failed trials on hardware: raising, hanging, NaN or misshapen trials; retries; resume after the fix."""

import shutil
import time

import numpy as np
import pytest

from masilc import Campaign, GaussianNoise, ILCProblem, MasilcError, MultiAgentSystem, TrialFunctionPlant, run
from masilc import IdentificationSpec, RunOptions
from masilc.system.attempts import TrialFailedError

SETTINGS = dict(identification=IdentificationSpec(delta=5.0, repeats=1), options=RunOptions(iterations=8))


class Hardware:
    """Example 1 driven one trial at a time, with measurement noise drawn per *successful* trial
    (a failed attempt does not touch the noise), and scripted failures on given trial numbers."""

    def __init__(self, ex1, failures=None, seed=3):
        self.sim = MultiAgentSystem(ex1.agents, ex1.N)
        self.seed = seed
        self.failures = dict(failures or {})   # trial -> "raise" | "nan" | "hang" | "shape"
        self.done = 0                          # successful trials so far
        self.calls = 0

    def __call__(self, u):
        self.calls += 1
        kind = self.failures.pop(self.done, None)
        if kind == "raise":
            raise RuntimeError("motor driver lost")
        if kind == "hang":
            time.sleep(0.5)
        y = self.sim.noise_free_outputs(u[None])[0]
        if kind == "nan":
            y = y.copy()
            y[2, 10:] = np.nan
            return y
        if kind == "shape":
            return y[:, :-1]
        noise = np.random.default_rng([self.seed, self.done]).normal(0.0, 0.01, y.shape)
        self.done += 1
        return y + noise


@pytest.fixture
def problem(ex1):
    return ILCProblem(ex1.reference, ex1.topology, ex1.u0)


def clean_run(ex1, problem):
    return run(TrialFunctionPlant(Hardware(ex1), 4, ex1.N), problem, **SETTINGS)


def same_numbers(h1, h2):
    for name in ("inputs", "outputs", "consensus"):
        np.testing.assert_array_equal(getattr(h1, name), getattr(h2, name))
    np.testing.assert_array_equal(h1.identification.iocp, h2.identification.iocp)


def test_trial_function_plant_names_the_trial_and_the_agent(ex1):
    plant = TrialFunctionPlant(Hardware(ex1, {2: "nan"}), 4, ex1.N)
    U = np.zeros((4, 4, ex1.N))
    with pytest.raises(TrialFailedError, match=r"trial 2 failed on 1 attempt\(s\); last: agent 3 returned nan at t = 11 "
                                              r"\(70 non-finite samples\)") as info:
        plant.run_trials(U)
    assert info.value.trial == 2 and info.value.index == 2 and info.value.completed.shape == (2, 4, ex1.N)
    assert plant.failures == info.value.failures and plant.failures[0]["agent"] == 3
    plant = TrialFunctionPlant(Hardware(ex1, {0: "raise"}), 4, ex1.N)
    with pytest.raises(TrialFailedError, match="trial 0 failed on 1 attempt.*raised RuntimeError: motor driver lost"):
        plant.run_trials(U)
    plant = TrialFunctionPlant(Hardware(ex1, {1: "shape"}), 4, ex1.N)
    with pytest.raises(TrialFailedError, match=r"returned outputs of shape \(4, 79\), expected \(4, 80\)"):
        plant.run_trials(U)


def test_timeout_and_retries(ex1):
    seen = []
    hw = Hardware(ex1, {1: "hang", 3: "raise"})
    plant = TrialFunctionPlant(hw, 4, ex1.N, timeout=0.2, retries=1, on_failure=seen.append)
    Y = plant.run_trials(np.zeros((5, 4, ex1.N)))
    assert Y.shape == (5, 4, ex1.N) and np.all(np.isfinite(Y))
    assert [(r["trial"], r["attempt"], r["kind"]) for r in seen] == [(1, 1, "timeout"), (3, 1, "raised")]
    assert seen == plant.failures and "did not return within 0.2 s" in seen[0]["detail"]
    reference = TrialFunctionPlant(Hardware(ex1), 4, ex1.N).run_trials(np.zeros((5, 4, ex1.N)))
    np.testing.assert_array_equal(Y, reference)


def test_bad_plant_arguments(ex1):
    with pytest.raises(MasilcError, match="timeout: must be > 0"):
        TrialFunctionPlant(Hardware(ex1), 4, ex1.N, timeout=0)
    with pytest.raises(MasilcError, match="retries: must be >= 0"):
        TrialFunctionPlant(Hardware(ex1), 4, ex1.N, retries=-1)


def test_retries_give_the_clean_numbers_and_record_the_failures(tmp_path, ex1, problem):
    reference = clean_run(ex1, problem)
    hw = Hardware(ex1, {7: "raise", 12: "nan"})
    camp = Campaign(problem, checkpoint=tmp_path / "c", **SETTINGS)
    camp.drive(TrialFunctionPlant(hw, 4, ex1.N, retries=1))
    history = camp.history()
    same_numbers(history, reference)
    assert hw.calls == camp.trials + 2
    kinds = [(r["trial"], r["attempt"], r["kind"], r["agent"]) for r in history.metadata["failed_attempts"]]
    assert kinds == [(7, 1, "raised", None), (12, 1, "non-finite", 3)]
    names = sorted(p.name for p in (tmp_path / "c").glob("failed_*"))
    assert names == ["failed_000007_1.json", "failed_000012_1.json", "failed_000012_1.npy"]
    # the same with the campaign's own retries around a plant that does not retry
    hw = Hardware(ex1, {7: "raise", 12: "nan"})
    camp = Campaign(problem, **SETTINGS)
    camp.drive(TrialFunctionPlant(hw, 4, ex1.N), retries=1)
    same_numbers(camp.history(), reference)


def test_no_retries_stops_with_a_clear_error_and_resume_carries_on(tmp_path, ex1, problem):
    reference = clean_run(ex1, problem)
    path = tmp_path / "c"
    hw = Hardware(ex1, {7: "raise", 12: "nan"})
    plant = TrialFunctionPlant(hw, 4, ex1.N)
    camp = Campaign(problem, checkpoint=path, **SETTINGS)
    with pytest.raises(TrialFailedError, match=r"trial 7 \(identification\) failed on attempt 1: raised RuntimeError: "
                                              r"motor driver lost .*; what was measured is in .*c: fix the cause, "
                                              r"then Campaign.resume it"):
        camp.drive(plant)
    assert camp.trials == 7                 # nothing measured is lost
    camp.close()
    camp = Campaign.resume(path)            # the driver is fixed (its failure was one-off)
    assert camp.trials == 7 and [r["trial"] for r in camp.failures] == [7]
    with pytest.raises(TrialFailedError, match=r"trial 12 \(identification\) failed on attempt 1: agent 3 returned nan "
                                              r"at t = 11"):
        camp.drive(plant)
    assert camp.trials == 12
    assert (path / "failed_000012_1.npy").exists()
    np.testing.assert_array_equal(np.load(path / "failed_000012_1.npy")[2, 10:], np.nan)
    camp.drive(plant)                       # the same campaign goes on once the sensor is back
    same_numbers(camp.history(), reference)
    assert [r["trial"] for r in camp.history().metadata["failed_attempts"]] == [7, 12]


def test_recording_by_hand_a_failed_trial_is_not_consumed(tmp_path, ex1, problem):
    camp = Campaign(problem, checkpoint=tmp_path / "c", **SETTINGS)
    hw = Hardware(ex1)
    for _ in range(3):
        camp.record(hw(camp.next_input()))
    bad = np.full((4, ex1.N), 1.0)
    bad[1, 0] = np.inf
    with pytest.raises(TrialFailedError, match=r"trial 3 \(identification\) failed on attempt 1: agent 2 returned inf at t = 1$"):
        camp.record(bad)
    assert camp.trials == 3
    with pytest.raises(TrialFailedError, match="failed on attempt 2"):
        camp.record(bad)
    camp.record(hw(camp.next_input()))
    assert camp.trials == 4
    # a batch whose third trial is bad: the first two are kept
    U = camp.pending_inputs()[:3]
    Y = np.stack([hw(u) for u in U[:2]] + [bad])
    with pytest.raises(TrialFailedError, match="trial 6") as info:
        camp.record(Y)
    assert camp.trials == 6 and info.value.completed.shape == (2, 4, ex1.N)


def test_corrupted_foreign_and_different_checkpoints_are_refused_by_name(tmp_path, ex1, problem):
    path = tmp_path / "c"
    camp = Campaign(problem, checkpoint=path, **SETTINGS)
    with pytest.raises(TrialFailedError):
        camp.drive(TrialFunctionPlant(Hardware(ex1, {20: "raise"}), 4, ex1.N))
    camp.close()
    other = tmp_path / "other"
    camp2 = Campaign(problem, checkpoint=other, **SETTINGS)
    camp2.drive(TrialFunctionPlant(Hardware(ex1, {5: "nan"}), 4, ex1.N), retries=1)
    # a byte flipped in a trial
    damaged = tmp_path / "damaged"
    shutil.copytree(path, damaged)
    f = damaged / "trial_000004.masilc"
    data = bytearray(f.read_bytes())
    data[len(data) // 2] ^= 0x01
    f.write_bytes(bytes(data))
    with pytest.raises(MasilcError, match=r"trial_000004.masilc: checksum mismatch"):
        Campaign.resume(damaged)
    # a truncated trial
    cut = tmp_path / "cut"
    shutil.copytree(path, cut)
    (cut / "trial_000009.masilc").write_bytes((cut / "trial_000009.masilc").read_bytes()[:40])
    with pytest.raises(MasilcError, match=r"trial_000009.masilc: truncated"):
        Campaign.resume(cut)
    # a trial of another campaign (same problem, same index)
    foreign = tmp_path / "foreign"
    shutil.copytree(path, foreign)
    shutil.copy(other / "trial_000003.masilc", foreign / "trial_000003.masilc")
    with pytest.raises(MasilcError, match=r"trial_000003.masilc: belongs to campaign"):
        Campaign.resume(foreign)
    # a damaged failed-attempt record
    broken = tmp_path / "broken"
    shutil.copytree(path, broken)
    (broken / "failed_000020_1.json").write_text("{not json")
    with pytest.raises(MasilcError, match=r"failed_000020_1.json: not a failed-attempt record"):
        Campaign.resume(broken)
    # a different problem
    moved = ILCProblem(ex1.reference + 0.1, ex1.topology, ex1.u0)
    with pytest.raises(MasilcError, match=r"holds a different problem: reference differs"):
        Campaign.resume(path, problem=moved)
    camp = Campaign.resume(path, problem=problem)   # the same problem: accepted
    assert camp.trials == 20
    camp.close()
