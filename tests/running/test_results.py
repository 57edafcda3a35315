"""The result set of a run (class 4) and the history file (class 7).

- The set is atomic: after any failure, Ctrl-C or SIGTERM at any moment the --out folder is as it was
  before, or it is complete (every file listed in the manifest with its sha256); never a mix.
- History.load of damaged, truncated, foreign or inconsistent files: refused by name, or exactly
  the original history.
"""

import errno
import hashlib
import json
import os
import signal
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest

import masilc
from masilc import History, MasilcError
from masilc._io import MANIFEST, ResultSet
from masilc.cli import main
from masilc.running.npzfile import DIGEST_KEY, array_digest

from conftest import pair_scenario
from harden_cli import judge, snapshot
from harden_counts import record

SCENARIO = pair_scenario("small", 8, 4, 'expr = "sin(t/2)"', """
[noise]
kind = "gaussian"
std = 0.001
seed = 3
""")


@pytest.fixture
def scenario(tmp_path):
    p = tmp_path / "small.toml"
    p.write_text(SCENARIO)
    return p


def complete(folder: Path) -> bool:
    """A published set: the manifest lists every file with its sha256, and nothing else is there."""
    try:
        manifest = json.loads((folder / MANIFEST).read_text())
    except (OSError, ValueError):
        return False
    files = {str(p.relative_to(folder)) for p in folder.rglob("*") if p.is_file() and p.name != MANIFEST}
    return files == set(manifest["files"]) and all(
        hashlib.sha256((folder / f).read_bytes()).hexdigest() == h for f, h in manifest["files"].items()) \
        and {"summary.json", "history.npz"} <= files


def no_strays(parent: Path) -> bool:
    return not [p for p in parent.iterdir() if ".masilc-" in p.name or p.name.endswith(".tmp")]


def test_a_run_publishes_a_complete_set_and_replaces_an_old_one(tmp_path, scenario, capsys):
    out = tmp_path / "out"
    assert main([str(a) for a in ["run", scenario, "--out", out]]) == 0
    assert complete(out) and no_strays(tmp_path)
    first = snapshot(out)
    assert main([str(a) for a in ["run", scenario, "--out", out, "--seed", "9"]]) == 0
    assert complete(out) and no_strays(tmp_path) and snapshot(out) != first
    record("4 result set", 2, 2)


def test_failures_while_writing_leave_the_folder_as_before(tmp_path, scenario, capsys, monkeypatch):
    """Disk full / permission errors at each write: exit 2, the target file named, --out as before."""
    out = tmp_path / "out"
    assert main([str(a) for a in ["run", scenario, "--out", out]]) == 0
    import masilc._io as io

    real = io.atomic_write
    outcomes = []
    for fail_at in range(8):
        for err in (errno.ENOSPC, errno.EACCES):
            calls = {"n": 0}

            def failing(path, write, *, binary=True, _fail=fail_at, _err=err, _calls=calls):
                _calls["n"] += 1
                if _calls["n"] - 1 == _fail:
                    raise OSError(_err, os.strerror(_err), str(Path(path).parent / f".{Path(path).name}.x1.tmp"))
                return real(path, write, binary=binary)

            for mod in ("masilc._io", "masilc.results", "masilc.plotting", "masilc.running.history",
                        "masilc.report_html", "masilc.reports.page"):
                if mod in sys.modules and hasattr(sys.modules[mod], "atomic_write"):
                    monkeypatch.setattr(sys.modules[mod], "atomic_write", failing)
            ok, detail = judge(["run", scenario, "--out", out], capsys, watch=tmp_path, expect=str(out))
            if calls["n"] <= fail_at:       # fewer writes than that: the run succeeded
                ok = complete(out)
            else:
                ok = ok and os.strerror(err) in detail and ".tmp" not in detail and ".masilc-partial" not in detail
            outcomes.append((fail_at, err, ok, detail))
            monkeypatch.undo()
    record("4 result set", len(outcomes), sum(o[2] for o in outcomes))
    assert all(o[2] for o in outcomes), [o for o in outcomes if not o[2]]


def test_interrupt_at_each_write_leaves_the_folder_as_before(tmp_path, scenario, capsys, monkeypatch):
    out = tmp_path / "out"
    assert main([str(a) for a in ["run", scenario, "--out", out]]) == 0
    before = snapshot(tmp_path)
    import masilc._io as io

    real_write, real_replace = io.atomic_write, os.replace
    outcomes = []
    for stage in range(10):
        calls = {"n": 0}

        def interrupt(*args, _stage=stage, _calls=calls, **kw):
            _calls["n"] += 1
            if _calls["n"] - 1 == _stage:
                raise KeyboardInterrupt
            return real_replace(*args, **kw)

        monkeypatch.setattr(os, "replace", interrupt)
        capsys.readouterr()
        rc = main(["run", str(scenario), "--out", str(out)])
        monkeypatch.undo()
        err = capsys.readouterr().err
        if calls["n"] <= stage:
            ok = rc == 0 and complete(out)
        else:
            ok = rc == 130 and snapshot(tmp_path) == before and len(err.splitlines()) == 1
        outcomes.append((stage, ok, rc, err))
    record("4 result set", len(outcomes), sum(o[1] for o in outcomes))
    assert all(o[1] for o in outcomes), [o for o in outcomes if not o[1]]


def test_out_is_checked_before_computing(tmp_path, scenario, capsys, monkeypatch):
    import masilc.running.runner as runner

    def no_run(*a, **k):
        raise AssertionError("computed before checking --out")

    monkeypatch.setattr(runner, "run", no_run)
    cases = []
    busy = tmp_path / "busy"
    busy.mkdir()
    (busy / "notes.txt").write_text("mine")
    cases.append((busy, "is not empty and holds no masilc results"))
    afile = tmp_path / "afile"
    afile.write_text("x")
    cases.append((afile, "is not a directory"))
    cases.append((afile / "sub", "is not a directory"))
    # a parent folder that refuses new entries (even to root): the message names the target, no temp name
    cases.append((Path("/proc/masilc-out"), "/proc/masilc-out: cannot write"))
    held = ResultSet(tmp_path / "held").claim()          # another run writing there
    cases.append((tmp_path / "held", "another masilc run is writing"))
    outcomes = []
    for target, expect in cases:
        ok, detail = judge(["run", scenario, "--out", target], capsys, watch=tmp_path, expect=expect)
        outcomes.append((target.name, ok, detail))
    held.release()
    record("4 result set", len(outcomes), sum(o[1] for o in outcomes))
    assert all(o[1] for o in outcomes), outcomes
    assert (busy / "notes.txt").read_text() == "mine"


def test_a_stale_staging_folder_is_removed(tmp_path, scenario, capsys):
    stale = tmp_path / ".out.masilc-partial"
    stale.mkdir()
    (stale / ".lock").write_text("")
    (stale / "history.npz").write_bytes(b"half")
    assert main([str(a) for a in ["run", scenario, "--out", tmp_path / "out"]]) == 0
    ok = complete(tmp_path / "out") and no_strays(tmp_path)
    record("4 result set", 1, ok)
    assert ok


def wait_for_signal_handlers(p: subprocess.Popen, timeout: float = 60.0) -> bool:
    """Wait until process ``p`` catches SIGTERM (the SigCgt mask of /proc/PID/status); False without /proc.

    The ``masilc`` command puts in its SIGINT and SIGTERM handlers together, first thing in
    ``import masilc``; before that the interpreter's defaults answer a signal.
    """
    status = Path(f"/proc/{p.pid}/status")
    if not Path("/proc/self/status").is_file():
        return False
    bit = 1 << (signal.SIGTERM - 1)
    end = time.monotonic() + timeout
    while time.monotonic() < end and p.poll() is None:
        caught = [int(line.split()[1], 16) for line in status.read_text().splitlines() if line.startswith("SigCgt:")]
        if caught and caught[0] & bit:
            return True
        time.sleep(0.002)
    raise AssertionError(f"the masilc command caught no SIGTERM within {timeout} s (exit status {p.poll()})")


@pytest.mark.slow
def test_signals_at_many_moments(tmp_path, scenario):
    """SIGINT or SIGTERM to the real command at moments from the imports to the last write."""
    exe = Path(sys.executable).with_name("masilc")
    if not exe.exists():
        pytest.skip("the masilc executable is not installed beside python")
    out = tmp_path / "out"
    subprocess.run([str(exe), "run", str(scenario), "--out", str(out)], check=True, capture_output=True, timeout=120)
    before = snapshot(out)
    t0 = time.monotonic()
    subprocess.run([str(exe), "run", str(scenario), "--out", str(tmp_path / "timing")], check=True,
                   capture_output=True, timeout=120)
    full = time.monotonic() - t0
    # A signal during the interpreter's own start-up (site, .pth files) reaches Python's default
    # handler before any masilc code runs, so the early moments count from the moment `import masilc`
    # has put in its start-up handlers (seen in /proc where there is one; elsewhere estimated as
    # twice the slowest of three bare interpreter start-ups on this machine, now).
    startup = []
    for _ in range(3):
        t1 = time.monotonic()
        subprocess.run([sys.executable, "-c", "pass"], check=True, timeout=60)
        startup.append(time.monotonic() - t1)
    start = 2 * max(startup)
    outcomes = []
    moments = [("handlers", d) for d in (0.0, 0.02, 0.05, 0.1, 0.2)]
    moments += [("start", full * f) for f in (0.3, 0.5, 0.6, 0.7, 0.8, 0.9, 0.95)]
    for i, (since, delay) in enumerate(moments):
        sig = signal.SIGINT if i % 2 == 0 else signal.SIGTERM
        p = subprocess.Popen([str(exe), "run", str(scenario), "--out", str(out), "--seed", str(100 + i)],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        if since == "handlers" and not wait_for_signal_handlers(p):
            delay += start
        time.sleep(delay)
        p.send_signal(sig)
        _, err = p.communicate(timeout=120)
        now = snapshot(out)
        as_before = now == before
        ok = (as_before or complete(out)) and "Traceback" not in err and no_strays(tmp_path)
        ok = ok and (p.returncode == 0 and complete(out) or p.returncode in (130, 143, -sig) and
                     (as_before or complete(out)))
        if not as_before:
            before = now                      # the run got through: the new set is the one to keep
        strays = sorted(q.name for q in tmp_path.iterdir() if ".masilc-" in q.name or q.name.endswith(".tmp"))
        outcomes.append((round(delay, 2), sig.name, p.returncode, ok, err[-300:],
                         {"as before": as_before, "complete": complete(out), "strays": strays}))
    record("4 result set", len(outcomes), sum(o[3] for o in outcomes))
    assert all(o[3] for o in outcomes), [o for o in outcomes if not o[3]]


# -- class 7: History files ---------------------------------------------------------------------

@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    base = tmp_path_factory.mktemp("hist")
    plant = masilc.MultiAgentSystem([masilc.LTVAgent([[0.5]], [1.0], [1.0])] * 2, horizon=6,
                                    noise=masilc.GaussianNoise(1e-3), rng=1)
    topo = masilc.Topology([[0.0, 0.0], [-0.5, 0.5]], [0.8, 0.0])
    problem = masilc.ILCProblem(np.sin(np.arange(1, 7)), topo, 0.0)
    h = masilc.run(plant, problem, identification=masilc.IdentificationSpec(repeats=2),
                   options=masilc.RunOptions(iterations=3))
    h.save(base / "h.npz")
    h2 = masilc.run(plant, problem, identification=masilc.IdentificationSpec(repeats=2),
                    options=masilc.RunOptions(iterations=3))
    h2.save(base / "other.npz")
    return base, h


def judge_history(path, original):
    try:
        loaded = History.load(path)
    except MasilcError as exc:
        return "refused" if str(path) in str(exc) and "\n" not in str(exc) else "badmessage"
    except Exception as exc:
        return f"escaped {type(exc).__name__}"
    return "equal" if loaded.equals(original) else "different"


def test_history_flipped_bytes(saved, tmp_path):
    base, original = saved
    data = (base / "h.npz").read_bytes()
    offsets = sorted(set(np.linspace(0, len(data) - 1, 60).astype(int)))
    outcomes = []
    for off in offsets:
        p = tmp_path / f"f{off}.npz"
        b = bytearray(data)
        b[off] ^= 0xFF
        p.write_bytes(bytes(b))
        outcomes.append(judge_history(p, original))
        p.unlink()
    clean = sum(o in ("refused", "equal") for o in outcomes)
    record("7 persistence", len(outcomes), clean)
    assert clean == len(outcomes), [o for o in outcomes if o not in ("refused", "equal")]


def test_history_truncated_empty_foreign(saved, tmp_path):
    base, original = saved
    data = (base / "h.npz").read_bytes()
    cases = {f"cut{n}": data[:n] for n in (0, 1, 10, 100, len(data) // 2, len(data) - 22, len(data) - 1)}
    cases["zeros"] = b"\0" * 1000
    cases["text"] = b"hello, this is not an npz\n"
    cases["pickle"] = b"\x80\x04\x95" + b"\0" * 50
    np.save(tmp_path / "single.npy", np.arange(4))
    cases["npy"] = (tmp_path / "single.npy").read_bytes()
    np.savez(tmp_path / "foreign.npz", x=np.arange(3))
    cases["foreign"] = (tmp_path / "foreign.npz").read_bytes()
    np.savez(tmp_path / "obj.npz", metadata_json=np.array([{"a": 1}], dtype=object))
    cases["object"] = (tmp_path / "obj.npz").read_bytes()
    outcomes = []
    for name, content in cases.items():
        p = tmp_path / f"{name}.npz"
        p.write_bytes(content)
        outcomes.append((name, judge_history(p, original)))
    outcomes.append(("dir", judge_history(tmp_path, original)))
    outcomes.append(("missing", judge_history(tmp_path / "missing.npz", original)))
    record("7 persistence", len(outcomes), sum(o == "refused" for _, o in outcomes))
    assert all(o == "refused" for _, o in outcomes), outcomes


def _rewrite(src: Path, dst: Path, change, *, reseal: bool):
    with np.load(src, allow_pickle=False) as d:
        arrays = {k: d[k] for k in d.files}
    change(arrays)
    if reseal:
        arrays[DIGEST_KEY] = np.array(array_digest(arrays))
    np.savez_compressed(dst, **arrays)


def test_history_swapped_and_inconsistent(saved, tmp_path):
    base, original = saved
    with np.load(base / "other.npz") as d:
        other = {k: d[k] for k in d.files}

    def meta_edit(arrays, **kw):
        meta = json.loads(str(arrays["metadata_json"]))
        meta.update(kw)
        arrays["metadata_json"] = np.array(json.dumps(meta))

    changes = {
        "swap-outputs": lambda a: a.__setitem__("outputs", other["outputs"]),
        "swap-iocp": lambda a: a.__setitem__("iocp", other["iocp"]),
        "edit-reference": lambda a: a.__setitem__("reference", a["reference"] * 1.0000001),
        "drop-consensus": lambda a: a.pop("consensus"),
        "edit-trials": lambda a: meta_edit(a, learning_trials=99),
    }
    resealed = {
        "short-outputs": lambda a: a.__setitem__("outputs", a["outputs"][:-1]),
        "wrong-agents": lambda a: a.__setitem__("iocp", a["iocp"][:1]),
        "nan-inputs": lambda a: a["inputs"].__setitem__((0, 0, 0), np.nan),
        "string-reference": lambda a: a.__setitem__("reference", np.array(["a"] * 6)),
        "kept-backwards": lambda a: a.__setitem__("kept", np.array([3, 2, 1, 0])),
        "negative-trials": lambda a: meta_edit(a, learning_trials=-1),
        "metadata-list": lambda a: meta_edit(a, metadata=[1, 2]),
        "no-identification": lambda a: meta_edit(a, identification=None),
        "bad-json": lambda a: a.__setitem__("metadata_json", np.array("{not json")),
        "other-format": lambda a: meta_edit(a, format="something-else"),
        "future-version": lambda a: meta_edit(a, version=99),
    }
    outcomes = []
    for name, change in changes.items():
        p = tmp_path / f"{name}.npz"
        _rewrite(base / "h.npz", p, change, reseal=False)
        outcomes.append((name, judge_history(p, original)))
    for name, change in resealed.items():
        p = tmp_path / f"{name}.npz"
        _rewrite(base / "h.npz", p, change, reseal=True)
        outcomes.append((name, judge_history(p, original)))
    record("7 persistence", len(outcomes), sum(o == "refused" for _, o in outcomes))
    assert all(o == "refused" for _, o in outcomes), outcomes


@pytest.mark.parametrize("exchange", [True, False])
def test_a_signal_during_publication_waits_until_the_set_is_published(tmp_path, monkeypatch, exchange):
    """Ctrl-C that arrives while the old set is being removed (after the rename) is raised after it."""
    from masilc import _io

    if not exchange:   # the two-rename path of file systems without an atomic exchange
        monkeypatch.setattr(_io, "_exchange", lambda a, b: False)
    target = tmp_path / "out"
    for text in ("old", "new"):
        rs = ResultSet(target).claim()
        for name in ("summary.json", "history.npz"):
            rs.path(name).write_text(text)
        if text == "new":
            removing = _io._remove_tree

            def interrupted(path):     # the signal comes while the old set is being removed
                signal.raise_signal(signal.SIGINT)
                removing(path)

            monkeypatch.setattr(_io, "_remove_tree", interrupted)
            previous = signal.signal(signal.SIGINT, signal.default_int_handler)
            try:
                with pytest.raises(KeyboardInterrupt):
                    rs.publish()
            finally:
                signal.signal(signal.SIGINT, previous)
        else:
            rs.publish()
    assert complete(target) and no_strays(tmp_path), sorted(p.name for p in target.iterdir())
    assert (target / "summary.json").read_text() == "new"
