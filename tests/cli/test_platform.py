"""Small cuts of the command line, and the non-Linux paths forced on Linux.

- ``masilc scenarios`` lists every shipped file with its own description
  (read here with tomllib, independently of the command);
- a mistyped scenario name gets a "did you mean";
- result folders follow the user's umask;
- user-facing text carries no Python literals (None, True, [..]);
- without ``flock`` (Windows) locks are :mod:`filelock` and the result set's
  lock lives beside the folder; without an atomic exchange the old set is
  renamed aside; without /proc and rlimits the memory figure comes from
  the OS or is unknown.
"""

from __future__ import annotations

import os
import re
import stat
import tomllib
from importlib import resources

import pytest

from masilc import _io, _locks
from masilc.cli import build_parser, main
from masilc.errors import MasilcError
from masilc.running import budget
from masilc.running.checkpoint import CheckpointError, CheckpointFolder


def shipped_files():
    folder = resources.files("masilc").joinpath("scenarios")
    return {p.name[:-5]: tomllib.loads(p.read_text()) for p in folder.iterdir() if p.name.endswith(".toml")}


def test_scenarios_lists_every_shipped_file_with_its_description(capsys):
    assert main(["scenarios"]) == 0
    lines = capsys.readouterr().out.splitlines()
    files = shipped_files()
    assert len(lines) == len(files) >= 6
    for line in lines:
        name, text = line.split(None, 1)
        assert text.strip() == files[name]["description"]


def test_a_mistyped_name_gets_a_suggestion(capsys):
    assert main(["run", "exmaple1", "--out", "never"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "did you mean example1" in err and "masilc scenarios" in err
    assert not os.path.exists("never")
    assert main(["check", "zzzz"]) == 2
    err = capsys.readouterr().err
    assert "no such file" in err and "did you mean" not in err


def test_the_parser_is_public_and_knows_every_command():
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    assert {"run", "check", "compare", "sweep", "robustness", "reproduce", "scenarios"} <= set(sub.choices)


@pytest.mark.parametrize("umask", [0o022, 0o027])
def test_result_folders_follow_the_umask(tmp_path, umask, capsys):
    from conftest import SMALL_SCENARIO, write_scenario

    path = write_scenario(tmp_path, SMALL_SCENARIO)
    old = os.umask(umask)
    try:
        assert main(["run", path, "--out", str(tmp_path / "out")]) == 0
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "out").stat().st_mode) == 0o777 & ~umask
    assert stat.S_IMODE((tmp_path / "out" / "summary.json").stat().st_mode) == 0o666 & ~umask


PYTHONISMS = re.compile(r"\bNone\b|\bTrue\b|\bFalse\b|\[\d+ values\]|= \[|\{'|\"\w+\": ")


@pytest.mark.parametrize("name", ["example1", "example2", "example1_packet_loss"])
def test_check_output_has_no_python_literals(name, capsys):
    assert main(["check", name]) == 0
    out = capsys.readouterr().out
    assert not PYTHONISMS.search(out), PYTHONISMS.search(out)


def test_law_descriptions_have_no_python_literals(tmp_path, capsys):
    from conftest import SMALL_SCENARIO, write_scenario

    seen = []
    for table in ('[law]\nkind = "auto"\nfamilies = ["paper", "p-type"]\n',
                  '[law]\nkind = "constrained"\nbase = "norm-optimal"\nschedule = [1, 1, 0.5, 0.5]\n'):
        assert main(["check", write_scenario(tmp_path, SMALL_SCENARIO + table)]) == 0
        law = next(line for line in capsys.readouterr().out.splitlines() if line.startswith("law:"))
        assert not PYTHONISMS.search(law), law
        seen.append(law)
    assert "families = paper / p-type" in seen[0] and "limit" not in seen[0]      # unset: not shown
    assert "schedule list (1, 1, 0.5, 0.5)" in seen[1]


# -- platforms: the fallback paths, forced ----------------------------------------------------------

@pytest.fixture
def no_flock(monkeypatch):
    pytest.importorskip("filelock")
    monkeypatch.setattr(_locks, "FLOCK", False)


def test_locks_without_flock_exclude_each_other(tmp_path, no_flock):
    first = _locks.try_lock(tmp_path / "x.lock")
    assert first is not None and first.held
    assert _locks.try_lock(tmp_path / "x.lock") is None
    first.release()
    again = _locks.try_lock(tmp_path / "x.lock")
    assert again is not None
    again.release(remove=True)
    assert not (tmp_path / "x.lock").exists()


def _publish(target, text):
    rs = _io.ResultSet(target).claim()
    rs.path("a.txt").write_text(text)
    return rs.publish()


@pytest.mark.parametrize("flock", [True, False])
def test_result_sets_without_flock_or_exchange(tmp_path, monkeypatch, flock):
    pytest.importorskip("filelock")
    monkeypatch.setattr(_locks, "FLOCK", flock)
    monkeypatch.setattr(_io, "EXCHANGE", False)
    target = tmp_path / "out"
    _publish(target, "one")
    held = _io.ResultSet(target).claim()
    with pytest.raises(MasilcError, match="another masilc run is writing this folder"):
        _io.ResultSet(target).claim()
    held.release()
    _publish(target, "two")                         # over an existing set: renamed aside, then replaced
    assert (target / "a.txt").read_text() == "two"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]      # no lock file, no old set left
    stale = tmp_path / ".out.masilc-partial"         # left by a killed run: removed at the next claim
    stale.mkdir()
    (stale / "half").write_text("x")
    _publish(target, "three")
    assert (target / "a.txt").read_text() == "three" and not stale.exists()


def test_checkpoint_lock_without_flock(tmp_path, no_flock):
    import numpy as np

    folder = CheckpointFolder.create(tmp_path / "c", {"note": 1}, {"x": np.zeros(2)})
    with pytest.raises(CheckpointError, match="in use by another campaign"):
        CheckpointFolder.open(tmp_path / "c")
    folder.close()
    CheckpointFolder.open(tmp_path / "c").close()


def test_memory_figure_without_proc_or_rlimits(monkeypatch):
    real_exists, real_sysconf = os.path.exists, os.sysconf
    monkeypatch.setattr(budget.os.path, "exists", lambda p: False if p == "/proc/meminfo" else real_exists(p))
    monkeypatch.setattr(budget.os, "sysconf", lambda name: {"SC_AVPHYS_PAGES": 1000, "SC_PAGE_SIZE": 4096}[name]
                        if name in ("SC_AVPHYS_PAGES", "SC_PAGE_SIZE") else real_sysconf(name))
    monkeypatch.setattr(budget, "resource", None)
    monkeypatch.setattr(budget, "_cgroup_left", lambda: None)
    monkeypatch.delenv("MASILC_MEMORY_LIMIT", raising=False)
    assert budget.available_memory() == (4096 * 1000, "available RAM")
    assert budget._address_space_left() is None
    monkeypatch.setattr(budget.os, "sysconf", lambda name: (_ for _ in ()).throw(ValueError(name)))
    assert budget.available_memory() == (None, "unknown")     # the OS tells nothing: not checked


def test_sweep_folder_lock_without_flock(tmp_path, no_flock):
    from masilc.study.sweep import _Folder

    with _Folder(tmp_path / "study") as first:
        with pytest.raises(MasilcError, match="another masilc sweep is writing"):
            _Folder(tmp_path / "study").__enter__()
        assert first.out.is_dir()
    assert not (tmp_path / "study" / _Folder.LOCK).exists()
    with _Folder(tmp_path / "study"):          # free again
        pass
