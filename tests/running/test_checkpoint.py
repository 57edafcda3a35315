"""Checkpoint folders: integrity (flipped bytes, truncation, swapped files), locks, stale temporaries.

Every damaged folder is either refused with a MasilcError naming the damaged
file, or resumes to exactly the numbers of the undamaged run.
"""

import shutil

import numpy as np
import pytest

from masilc import Campaign, GaussianNoise, ILCProblem, LTVAgent, MasilcError, MultiAgentSystem, Topology
from masilc import IdentificationSpec, RunOptions

from harden_counts import record

N = 5
TOPO = Topology([[0.0, 0.0], [-0.5, 0.5]], [0.8, 0.0])


def make_plant(seed=3):
    agents = [LTVAgent([[0.4]], [1.0], [1.0]), LTVAgent([[0.2]], [0.7], [1.5])]
    return MultiAgentSystem(agents, N, noise=GaussianNoise(1e-3), rng=seed)


def problem(ref_scale=1.0):
    return ILCProblem(ref_scale * np.sin(np.arange(1, N + 1) / 2), TOPO, u0=0.0)


def drive(camp, plant, n=None):
    done = 0
    while not camp.done and (n is None or done < n):
        camp.record(plant.run_trials(camp.next_input()[None])[0])
        done += 1
    return camp


def started(folder, ref_scale=1.0, seed=3, trials=15):
    """A campaign checkpointed after ``trials`` trials (identification is 2 x 6 trials); its plant."""
    plant = make_plant(seed)
    camp = Campaign(problem(ref_scale), checkpoint=folder,
                    identification=IdentificationSpec(delta=1.0, repeats=2), options=RunOptions(iterations=6))
    drive(camp, plant, trials)
    camp.close()
    return plant


@pytest.fixture(scope="module")
def original(tmp_path_factory):
    base = tmp_path_factory.mktemp("ckpt")
    folder = base / "orig"
    plant = started(folder)
    state = plant.rng.bit_generator.state
    full = drive(Campaign(problem(), identification=IdentificationSpec(delta=1.0, repeats=2),
                          options=RunOptions(iterations=6)), make_plant())
    other = base / "other"          # another campaign of the same size, a different reference
    started(other, ref_scale=2.0, seed=4)
    return dict(folder=folder, other=other, state=state, history=full.history(), base=base)


def finish(folder, state):
    camp = Campaign.resume(folder)
    plant = make_plant()
    plant.rng.bit_generator.state = state
    return drive(camp, plant).history()


def same(h1, h2):
    return all(np.array_equal(getattr(h1, a), getattr(h2, a)) for a in ("inputs", "outputs", "consensus")) \
        and np.array_equal(h1.identification.iocp, h2.identification.iocp)


def judge(folder, damaged_name, original):
    """'refused' (by name), or 'equal' (exactly the original result); anything else fails the test."""
    try:
        h = finish(folder, original["state"])
    except MasilcError as exc:
        assert damaged_name in str(exc), str(exc)
        assert "\n" not in str(exc)
        return "refused"
    assert same(h, original["history"]), f"{damaged_name}: accepted with different numbers"
    return "equal"


def test_undamaged_folder_resumes_to_the_original(original, tmp_path):
    work = tmp_path / "w"
    shutil.copytree(original["folder"], work)
    assert same(finish(work, original["state"]), original["history"])


@pytest.mark.parametrize("name", ["setup.masilc", "trial_000000.masilc", "trial_000011.masilc", "trial_000014.masilc"])
def test_flipped_bytes_at_many_offsets(original, tmp_path, name):
    size = (original["folder"] / name).stat().st_size
    offsets = sorted(set(np.linspace(0, size - 1, 25).astype(int)) | {0, 15, 16, size - 33, size - 1})
    outcomes = []
    for off in offsets:
        work = tmp_path / f"w{off}"
        shutil.copytree(original["folder"], work)
        data = bytearray((work / name).read_bytes())
        data[off] ^= 0x5A
        (work / name).write_bytes(bytes(data))
        outcomes.append(judge(work, name, original))
        shutil.rmtree(work)
    record("7 persistence", len(outcomes), sum(o in ("refused", "equal") for o in outcomes))
    assert all(o == "refused" for o in outcomes)       # sha256: no flip goes unnoticed


@pytest.mark.parametrize("how", ["empty", "half", "one-byte-short", "appended"])
def test_truncated_and_extended_files(original, tmp_path, how):
    outcomes = []
    for name in ("setup.masilc", "trial_000003.masilc", "trial_000014.masilc"):
        work = tmp_path / f"{how}-{name}"
        shutil.copytree(original["folder"], work)
        data = (work / name).read_bytes()
        data = {"empty": b"", "half": data[:len(data) // 2], "one-byte-short": data[:-1],
                "appended": data + b"\0"}[how]
        (work / name).write_bytes(data)
        outcomes.append(judge(work, name, original))
    record("7 persistence", len(outcomes), outcomes.count("refused"))
    assert outcomes == ["refused"] * 3


def test_files_swapped_between_campaigns_and_trials(original, tmp_path):
    cases = [("setup.masilc", original["other"] / "setup.masilc"),
             ("trial_000004.masilc", original["other"] / "trial_000004.masilc"),
             ("trial_000013.masilc", original["other"] / "trial_000013.masilc"),
             ("trial_000004.masilc", original["folder"] / "trial_000005.masilc")]
    outcomes = []
    for k, (name, source) in enumerate(cases):
        work = tmp_path / f"s{k}"
        shutil.copytree(original["folder"], work)
        shutil.copyfile(source, work / name)
        outcomes.append(judge(work, name, original))
    record("7 persistence", len(outcomes), outcomes.count("refused"))
    assert outcomes == ["refused"] * len(cases)


def test_a_folder_in_use_is_locked(original, tmp_path):
    work = tmp_path / "w"
    shutil.copytree(original["folder"], work)
    first = Campaign.resume(work)
    with pytest.raises(MasilcError, match="in use by another campaign"):
        Campaign.resume(work)
    first.close()
    second = Campaign.resume(work)         # free again
    assert second.trials == 15
    second.close()
    record("7 persistence", 1, 1)


def test_stale_temporaries_are_removed(original, tmp_path):
    work = tmp_path / "w"
    shutil.copytree(original["folder"], work)
    (work / ".trial_000015.masilc.abc123.tmp").write_bytes(b"partial")
    camp = Campaign.resume(work)
    assert not list(work.glob("*.tmp")) and not list(work.glob(".*.tmp"))
    assert camp.trials == 15
    camp.close()
    record("7 persistence", 1, 1)


def test_checkpoint_path_that_is_a_file(tmp_path):
    f = tmp_path / "file"
    f.write_text("x")
    with pytest.raises(MasilcError, match="exists and is not a folder"):
        Campaign(problem(), checkpoint=f)
    with pytest.raises(MasilcError, match="exists and is not a folder"):
        Campaign.resume(f)
    assert f.read_text() == "x"
    record("8 api", 2, 2)
