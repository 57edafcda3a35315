"""Data that must never be lost (class 4 result set, class 7 persistence, class 14 exit status)."""

import json
import signal

import numpy as np
import pytest

from conftest import SMALL_SCENARIO, write_scenario
from harden_cli import judge, snapshot
from harden_counts import record
from masilc._io import MANIFEST
from masilc import RunOptions
from masilc.cli import main


@pytest.fixture
def published(tmp_path):
    """A scenario and a result set of masilc run."""
    path = write_scenario(tmp_path, SMALL_SCENARIO)
    out = tmp_path / "out"
    assert main(["run", path, "--out", str(out)]) == 0
    return path, out


def test_the_manifest_is_verified_before_a_set_is_replaced(tmp_path, published, capsys):
    path, out = published
    cases = [
        ("notes.txt", lambda: (out / "notes.txt").write_text("mine"), "holds notes.txt"),
        ("sub/notes.txt", lambda: ((out / "sub").mkdir(), (out / "sub" / "notes.txt").write_text("x")),
         "holds sub/notes.txt"),
        ("results.parquet", lambda: (out / "results.parquet").write_bytes(b"PAR1 a sweep's table"),
         "holds results.parquet"),
        ("summary.json edited", lambda: (out / "summary.json").write_text(
            (out / "summary.json").read_text().replace('"small"', '"edited"')), "summary.json was changed"),
        ("manifest damaged", lambda: (out / MANIFEST).write_text("{not json"), "is unreadable"),
    ]
    outcomes = []
    for label, damage, needle in cases:
        keep = snapshot(out)
        damage()
        for command in (["run", path], ["compare", path, "--laws", "paper"]):
            clean, info = judge([*command, "--out", out], capsys, watch=tmp_path, expect=needle)
            outcomes.append((label, command[0], clean, info))
        # put the set back as masilc wrote it
        for p in sorted(out.rglob("*"), reverse=True):
            if str(p.relative_to(out)) not in keep:
                p.rmdir() if p.is_dir() else p.unlink()
        for name, data in keep.items():
            if data is not None:
                (out / name).write_bytes(data)
    # a listed file deleted by the user is no reason to refuse
    (out / "iocp.png").unlink()
    outcomes.append(("deleted", "run", main(["run", path, "--out", str(out)]) == 0, ""))
    record("4 result set", len(outcomes), sum(o[2] for o in outcomes))
    assert [o for o in outcomes if not o[2]] == []


def test_compare_and_robustness_exit_2_and_publish_nothing_when_every_law_failed(tmp_path, capsys):
    # an input limit below u0 + delta: identification of every model-based law is refused before a trial
    path = write_scenario(tmp_path, SMALL_SCENARIO + "[safety]\ninput_limit = 0.5\n")
    outcomes = []
    for argv, needle in [
        (["compare", path, "--laws", "paper,norm-optimal"], "every law failed"),
        (["robustness", path, "--laws", "paper", "--faults", "packet_loss=0:0.2"], "every run failed"),
    ]:
        clean, info = judge([*argv, "--out", tmp_path / "o"], capsys, watch=tmp_path, expect=needle)
        outcomes.append((argv[0], clean and not (tmp_path / "o").exists(), info))
    # one law that works is a result: exit 0, the failed law in the table
    assert main(["compare", path, "--laws", "paper,p-type", "--out", str(tmp_path / "p")]) == 0
    rows = json.loads((tmp_path / "p" / "comparison.json").read_text())["laws"]
    outcomes.append(("partial", "failed" in rows[0] and "failed" not in rows[1], ""))
    record("14 exit status", len(outcomes), sum(o[1] for o in outcomes))
    assert [o for o in outcomes if not o[1]] == []


def _feed(camp, plant, stop_after=None):
    """Drive ``camp`` as masilc.run does, with noise-free outputs; stop after ``stop_after`` trials."""
    from masilc.system.plant import run_trials

    n = 0
    while not camp.done and (stop_after is None or n < stop_after):
        phase = camp.phase
        U = camp.pending_inputs(1)
        camp.record(run_trials(plant, U))
        n += 1
        if phase == "learning":
            camp.record_noise_free(run_trials(plant, U, noise_free=True))
        elif camp.phase != "identification":
            camp.record_noise_free(run_trials(plant, camp.problem.u0[None], noise_free=True))


def test_noise_free_outputs_are_checkpointed_and_survive_a_resume(tmp_path):
    from masilc.running.campaign import Campaign
    from masilc.scenario import load_scenario

    sc = load_scenario(write_scenario(tmp_path, SMALL_SCENARIO + '[noise]\nkind = "gaussian"\nstd = 0.01\nseed = 4\n'))
    whole = Campaign(sc.problem(), options=RunOptions(iterations=6))
    _feed(whole, sc.plant())
    expected = whole.history().true_error_max

    camp = Campaign(sc.problem(), checkpoint=tmp_path / "ck", options=RunOptions(iterations=6))
    plant = sc.plant()
    _feed(camp, plant, stop_after=7 + 3)   # identification (N + 1 = 7) and three learning trials
    camp.close()
    resumed = Campaign.resume(tmp_path / "ck")
    _feed(resumed, plant)
    got = resumed.history().true_error_max
    outcomes = [got is not None and got.shape == expected.shape and np.array_equal(got, expected)]
    # a folder without them (as written before they were kept) refuses later ones instead of misfiling them
    for p in (tmp_path / "ck").glob("true_*.masilc"):
        p.unlink()
    (tmp_path / "ck2").mkdir()
    camp = Campaign(sc.problem(), checkpoint=tmp_path / "ck3", options=RunOptions(iterations=6))
    _feed(camp, sc.plant(), stop_after=9)
    camp.close()
    for p in (tmp_path / "ck3").glob("true_*.masilc"):
        p.unlink()
    old = Campaign.resume(tmp_path / "ck3")
    from masilc.errors import MasilcError

    try:
        old.record_noise_free(np.zeros((1, 2, 6)))
        outcomes.append(False)
    except MasilcError as exc:
        outcomes.append("cannot be filed under their iterations" in str(exc))
    record("7 persistence", len(outcomes), sum(outcomes))
    assert all(outcomes), outcomes
