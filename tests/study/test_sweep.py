"""masilc sweep on a 2-worker LocalCluster: same numbers as serial runs, resume, failures, bad study files."""

from __future__ import annotations

import json

import pytest

pytest.importorskip("dask.distributed")
pytest.importorskip("pyarrow")

from masilc.cli import main  # noqa: E402
from masilc.study.point import run_point  # noqa: E402
from masilc.study.spec import load_study, point_id  # noqa: E402
from masilc.study.sweep import read_table, sweep  # noqa: E402

FIGURES = ("final_error_max", "final_true_error_max", "initial_error_max", "iocp_max_abs_error",
           "asymptotic_rate", "monotonic_norm", "identification_trials", "learning_trials")


@pytest.fixture(scope="module")
def cluster():
    from dask.distributed import LocalCluster

    c = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None)
    yield c
    c.close()


def write(tmp_path, text, name="study.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


SMALL = '''
base = "example2"
[grid]
"identification.repeats" = [1, 3]
iterations = [6]
seed = { range = [1, 2] }
'''


def test_sweep_equals_serial_runs_and_resumes(tmp_path, cluster):
    study = load_study(write(tmp_path, SMALL))
    assert study.n_points == 4
    res = sweep(study, tmp_path / "out", scheduler=cluster.scheduler_address, progress=False)
    assert (res.ran, res.skipped, res.failed) == (4, 0, 0)
    assert res.table.exists() and res.csv.exists() and res.figure.exists()
    rows = {r["point"]: r for r in read_table(res.table)}
    assert len(rows) == 4
    for p in study.points():
        serial = run_point(study.base_data, str(study.base_path), p)
        got = rows[point_id(p)]
        assert got["status"] == "ok", got["error"]
        for f in FIGURES:
            assert got[f] == serial[f], f
    # resume: nothing runs again; a new grid value runs only the new points
    again = sweep(study, tmp_path / "out", scheduler=cluster.scheduler_address, progress=False)
    assert (again.ran, again.skipped) == (0, 4)
    bigger = load_study(write(tmp_path, SMALL.replace("[1, 3]", "[1, 3, 2]")))
    more = sweep(bigger, tmp_path / "out", scheduler=cluster.scheduler_address, progress=False)
    assert (more.ran, more.skipped) == (2, 4)
    assert len(read_table(more.table)) == 6
    csv_lines = (tmp_path / "out" / "results.csv").read_text().strip().splitlines()
    assert len(csv_lines) == 7 and csv_lines[0].startswith('"point"')


def test_point_on_dask_equals_masilc_run(tmp_path, cluster, capsys):
    study = load_study(write(tmp_path, 'base = "example2"\n[grid]\nseed = [3]\n'))
    res = sweep(study, tmp_path / "out", scheduler=cluster.scheduler_address, progress=False, figure=False)
    row = res.rows[0]
    assert main(["run", "example2", "--out", str(tmp_path / "run"), "--seed", "3"]) == 0
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert row["final_error_max"] == max(summary["final_error_max"])
    assert row["monotonic_norm"] == summary["monotonic_norm"]
    assert row["identification_trials"] == summary["identification_trials"]


def test_failing_point_is_recorded_and_the_rest_completes(tmp_path, cluster):
    # delta = 1e-4 against noise of std 0.01: the IOCP estimates change sign (Assumption 2) at run time
    text = ('base = "example2"\n[grid]\n"identification.delta" = [10.0, 1e-4]\n'
            '"identification.repeats" = [3]\niterations = [4]\n')
    study = load_study(write(tmp_path, text))
    res = sweep(study, tmp_path / "out", scheduler=cluster.scheduler_address, progress=False)
    assert (res.ran, res.failed) == (2, 1)
    by = {r["identification.delta"]: r for r in read_table(res.table)}
    assert by[10.0]["status"] == "ok" and by[10.0]["final_error_max"] > 0
    assert by[1e-4]["status"] == "error" and "IdentificationError" in by[1e-4]["error"]
    assert by[1e-4]["final_error_max"] is None
    # a resume does not run the failed point again unless asked
    assert sweep(study, tmp_path / "out", scheduler=cluster.scheduler_address, progress=False).ran == 0
    retry = sweep(study, tmp_path / "out", scheduler=cluster.scheduler_address, progress=False, retry_failed=True)
    assert (retry.ran, retry.failed) == (1, 1)


def test_cli_sweep_on_a_scheduler(tmp_path, cluster, capsys):
    p = write(tmp_path, 'base = "example1"\n[grid]\niterations = [3, 5]\n')
    assert main(["sweep", str(p), "--out", str(tmp_path / "o"), "--scheduler", cluster.scheduler_address]) == 0
    out = capsys.readouterr().out
    assert "2 points, 2 run now" in out
    rows = read_table(tmp_path / "o" / "results.parquet")
    assert len(rows) == 2
    page = (tmp_path / "o" / "report.html").read_text()      # the study's page: every point in its table
    assert "2 of 2 points ran" in page and page.count('<script type="application/json" data-figure=') == 1


@pytest.mark.parametrize("text, needle", [
    ('base = "example2"\ngrids = {}\n', "grids: unknown key"),
    ('base = "example2"\n[grid]\n', "grid: is empty"),
    ('base = "example2"\n[grid]\n"noise.std" = []\n', "grid.noise.std: is empty"),
    ('base = "example2"\n[grid]\n"noise.std" = ["loud"]\n', "grid.noise.std"),
    ('base = "example2"\n[grid]\n"noise.sdt" = [0.1]\n', "grid.noise.sdt"),
    ('base = "example2"\n[grid]\n"noise.std" = 0.1\n', "expected a list"),
    ('base = "example2"\n[grid]\nseed = { range = [5, 1] }\n', "is empty"),
    ('base = "example2"\n[grid]\nseed = [1.5]\n', "grid.seed"),
    ('base = "nosuch"\n[grid]\nseed = [1]\n', "base"),
    ('base = "example2"\n[grid]\nseed = [1]\n[figure]\ny = "speed"\n', "figure.y"),
])
def test_bad_study_file_exits_2_with_one_line(tmp_path, capsys, text, needle):
    p = write(tmp_path, text)
    assert main(["sweep", str(p), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and needle in err, err
    assert not (tmp_path / "o").exists()
