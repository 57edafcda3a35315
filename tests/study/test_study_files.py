"""Study files and sweeps (class 13): stale points, locks, odd tables and grids, messages, exit status."""

from __future__ import annotations

import json
import threading
import time
import tomllib
from pathlib import Path

import pytest

pytest.importorskip("dask.distributed")
pytest.importorskip("pyarrow")

from conftest import SMALL_SCENARIO  # noqa: E402
from harden_cli import judge, snapshot  # noqa: E402
from harden_counts import record  # noqa: E402
from masilc.cli import main  # noqa: E402
from masilc.errors import MasilcError  # noqa: E402
from masilc.study.point import run_point  # noqa: E402
from masilc.study.spec import StudyError, load_study, point_id  # noqa: E402
from masilc.study.sweep import _write_table, read_table, sweep  # noqa: E402


@pytest.fixture(scope="module")
def cluster():
    from dask.distributed import LocalCluster

    c = LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None)
    yield c
    c.close()


def _files(tmp_path, base=SMALL_SCENARIO, grid='iterations = [2, 3]\nseed = [1, 2]\n', name="study.toml"):
    (tmp_path / "base.toml").write_text(base)
    study = tmp_path / name
    study.write_text(f'base = "base.toml"\n[grid]\n{grid}')
    return study


def test_editing_the_base_between_two_sweeps_reruns_the_stale_points(tmp_path, cluster):
    study_path = _files(tmp_path)
    out = tmp_path / "out"
    first = sweep(load_study(study_path), out, scheduler=cluster.scheduler_address, figure=False)
    assert (first.ran, first.stale) == (4, 0)
    # another reference: every point's numbers change
    (tmp_path / "base.toml").write_text(SMALL_SCENARIO.replace("values = [1, 1, 1, 1, 1, 1]",
                                                               "values = [2, 2, 2, 2, 2, 2]"))
    study = load_study(study_path)
    second = sweep(study, out, scheduler=cluster.scheduler_address, figure=False)
    rows = {r["point"]: r for r in read_table(out / "results.parquet")}
    serial = {point_id(p): run_point(study.base_data, str(study.base_path), p) for p in study.points()}
    outcomes = [(second.ran, second.stale, second.skipped) == (4, 4, 0), len(rows) == 4]
    outcomes += [rows[k]["final_error_max"] == serial[k]["final_error_max"] and rows[k]["base"] == study.fingerprint
                 for k in serial]
    # the same base again: nothing stale, nothing run
    third = sweep(study, out, scheduler=cluster.scheduler_address, figure=False)
    outcomes.append((third.ran, third.stale, third.skipped) == (0, 0, 4))
    record("13 study files", len(outcomes), sum(outcomes))
    assert all(outcomes), outcomes


def test_two_concurrent_sweeps_into_one_folder_one_is_refused(tmp_path, cluster, monkeypatch):
    import masilc.study.sweep as sw

    study = load_study(_files(tmp_path))
    out = tmp_path / "out"
    entered, release = threading.Event(), threading.Event()
    real = sw._sweep

    def slow(*args):
        entered.set()
        release.wait(60)
        return real(*args)

    monkeypatch.setattr(sw, "_sweep", slow)
    result = {}
    t = threading.Thread(target=lambda: result.setdefault("a", sweep(study, out, scheduler=cluster.scheduler_address,
                                                                       figure=False)))
    t.start()
    assert entered.wait(60)
    try:
        with pytest.raises(MasilcError, match="another masilc sweep is writing"):
            sweep(study, out, scheduler=cluster.scheduler_address, figure=False)
        refused = True
    finally:
        release.set()
        t.join(120)
    rows = read_table(out / "results.parquet")
    outcomes = [refused, result["a"].ran == 4, len(rows) == 4, not (out / ".masilc-sweep.lock").exists()]
    record("13 study files", len(outcomes), sum(outcomes))
    assert all(outcomes), outcomes


def test_odd_grids_keep_every_point_and_draw(tmp_path, cluster):
    grid = ('"law.schedule" = ["constant", [1.0, 0.5, 0.5, 0.5]]\n'
            '"agents.0.c" = [[1.0], ["1 + 0.01*t"]]\n')
    study = load_study(_files(tmp_path, grid=grid))
    assert study.figure_x == "law.schedule"
    res = sweep(study, tmp_path / "out", scheduler=cluster.scheduler_address)
    rows = read_table(tmp_path / "out" / "results.parquet")
    csv = (tmp_path / "out" / "results.csv").read_text()
    outcomes = [res.ran == 4 and res.failed == 0, len(rows) == 4, csv.count("\n") == 5,
                {r["point"] for r in rows} == {point_id(p) for p in study.points()},
                res.figure is not None and res.figure.exists(), res.notes == ()]
    # a table with every kind of value in one column round-trips through parquet
    odd = [{"point": str(i), "status": "ok", "v": v} for i, v in enumerate([1, "a", [1, 2], True, None, 2**70, 1.5])]
    _write_table(odd, tmp_path)
    back = read_table(tmp_path / "results.parquet")
    outcomes.append([r["point"] for r in back] == [str(i) for i in range(7)])
    record("13 study files", len(outcomes), sum(outcomes))
    assert all(outcomes), outcomes


def test_swept_iterations_keep_their_value_beside_the_count_run(tmp_path, cluster):
    base = SMALL_SCENARIO.replace("iterations = 4", "iterations = 4\ntolerance = 0.4")
    study = load_study(_files(tmp_path, base=base, grid="iterations = [30, 40]\n"))
    sweep(study, tmp_path / "out", scheduler=cluster.scheduler_address, figure=False)
    rows = sorted(read_table(tmp_path / "out" / "results.parquet"), key=lambda r: r["iterations"])
    serial = run_point(study.base_data, str(study.base_path), {"iterations": 30})
    outcomes = [[r["iterations"] for r in rows] == [30, 40],
                all(r["iterations_run"] < 30 and r["stop_reason"] == "tolerance" for r in rows),
                rows[0]["iterations_run"] == serial["iterations_run"]]
    record("13 study files", len(outcomes), sum(outcomes))
    assert all(outcomes), outcomes


def test_every_point_failing_exits_2_and_keeps_the_table(tmp_path, cluster, capsys):
    # the identification's u0 + delta exceeds the input limit: every point fails at run time
    study = _files(tmp_path, base=SMALL_SCENARIO + "[safety]\ninput_limit = 0.5\n", grid="seed = [1, 2]\n")
    rc = main(["sweep", str(study), "--out", str(tmp_path / "out"), "--scheduler", cluster.scheduler_address])
    err = capsys.readouterr().err.splitlines()
    rows = read_table(tmp_path / "out" / "results.parquet")
    outcomes = [rc == 2, len(err) == 1 and err[0].startswith("masilc: error: every point of the study failed"),
                len(rows) == 2 and all(r["status"] == "error" for r in rows)]
    record("14 exit status", len(outcomes), sum(outcomes))
    assert all(outcomes), (rc, err)


def test_bad_study_inputs_are_refused_before_anything_is_created(tmp_path, capsys):
    deep = tmp_path / "deep.toml"
    deep.write_text('base = "base.toml"\n[grid]\nseed = [1]\n"x" = ' + "[" * 5000 + "]" * 5000 + "\n")
    good = _files(tmp_path)
    seed_only = _files(tmp_path, base=SMALL_SCENARIO.replace("pinning = [0.8, 0]", "pinning = [0.8, 0]\nbogus = 1"),
                       grid="seed = [1, 2]\n", name="seed_only.toml")
    (tmp_path / "base.toml").write_text(SMALL_SCENARIO)   # the other studies keep a good base
    (tmp_path / "b2.toml").write_text(SMALL_SCENARIO.replace("pinning = [0.8, 0]", "pinning = [0.8, 0]\nbogus = 1"))
    seed_only.write_text('base = "b2.toml"\n[grid]\nseed = [1, 2]\n')
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    import pyarrow as pa
    import pyarrow.parquet as pq

    pq.write_table(pa.table({"x": [1, 2]}), foreign / "results.parquet")
    out = tmp_path / "new"
    assert main(["run", str(tmp_path / "base.toml"), "--out", str(tmp_path / "a_run")]) == 0
    cases = [
        (["sweep", good, "--out", tmp_path / "a_run"], "holds the results of another masilc command"),
        (["sweep", deep, "--out", out], "nested too deeply"),
        (["sweep", seed_only, "--out", out], "topology.bogus"),
        (["sweep", good, "--out", out, "--scheduler", "ucx://127.0.0.1:1"], "--scheduler"),
        (["sweep", good, "--out", out, "--scheduler", "tls://127.0.0.1:1"], "--scheduler"),
        (["sweep", good, "--out", out, "--scheduler", "gopher://x:1"], "unknown protocol"),
        (["sweep", good, "--out", out, "--workers", "1000000000000"], "--workers: at most"),
        (["sweep", good, "--out", out, "--workers", "0"], "--workers"),
        (["sweep", good, "--out", foreign], "no 'point'"),
    ]
    outcomes = []
    for argv, needle in cases:
        clean, info = judge(argv, capsys, watch=tmp_path, expect=needle)
        outcomes.append((str(argv[1].name) + " " + " ".join(map(str, argv[3:])), clean and not out.exists(), info))
    record("13 study files", len(outcomes), sum(o[1] for o in outcomes))
    assert [o for o in outcomes if not o[1]] == []


def test_a_million_point_grid_is_validated_in_a_few_checks(tmp_path, monkeypatch):
    import masilc.scenario as scenario

    calls = []
    real = scenario.parse_scenario
    monkeypatch.setattr(scenario, "parse_scenario", lambda *a, **k: calls.append(1) or real(*a, **k))
    study = load_study(_files(tmp_path, grid="iterations = { range = [1, 1000] }\nseed = { range = [0, 999] }\n"))
    outcomes = [study.n_points == 10**6, len(calls) <= 3]
    # a bad end of a range is still found
    with pytest.raises(StudyError, match="grid.iterations"):
        load_study(_files(tmp_path, grid="iterations = { range = [-3, 10] }\n", name="neg.toml"))
    outcomes.append(True)
    record("9 messages", len(outcomes), sum(outcomes))
    assert all(outcomes), (outcomes, len(calls))


def test_interrupted_sweep_says_the_finished_points_are_kept(tmp_path, capsys, monkeypatch):
    import masilc.study.sweep as sw

    def interrupted(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(sw, "sweep", interrupted)
    rc = main(["sweep", str(_files(tmp_path)), "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err.splitlines()
    ok = rc == 130 and len(err) == 1 and "kept in" in err[0] and "no partial results" not in err[0]
    record("9 messages", 1, ok)
    assert ok, err


def test_dask_loggers_are_quiet_while_the_cluster_closes():
    """A heartbeat meeting a closed comm at shutdown logs a traceback although every point finished."""
    import io
    import logging

    from masilc.study.sweep import _quiet_shutdown

    stream = io.StringIO()
    handler = logging.StreamHandler(stream)
    log = logging.getLogger("distributed.core")
    logging.getLogger("distributed").addHandler(handler)
    before = logging.getLogger("distributed").level
    try:
        with _quiet_shutdown():
            log.error("Traceback (most recent call last): CommClosedError")
        quiet = stream.getvalue() == ""
        log.error("after")
        restored = "after" in stream.getvalue() and logging.getLogger("distributed").level == before
    finally:
        logging.getLogger("distributed").removeHandler(handler)
    record("9 messages", 1, quiet and restored)
    assert quiet and restored
