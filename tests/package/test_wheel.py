"""The built wheel installs in a fresh virtual environment and runs ``masilc reproduce`` from there.

One ``python -m build`` per session makes the sdist and, from it, the
wheel; the wheel goes into a new venv (its own interpreter, no source tree
on its path), and ``masilc reproduce`` runs in an empty folder.  Its
verdicts and numbers must be those of the suite's own reproduce run: a
check that the wheel holds the same code and data.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tarfile
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

pytest.importorskip("build")


def sh(*args, cwd=None, timeout=600) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    proc = subprocess.run([str(a) for a in args], capture_output=True, text=True, cwd=cwd, timeout=timeout, env=env)
    assert proc.returncode == 0, f"{args} exited {proc.returncode}:\n{proc.stdout[-2000:]}\n{proc.stderr[-3000:]}"
    return proc


@pytest.fixture(scope="module")
def dist(tmp_path_factory):
    if not (ROOT / "pyproject.toml").exists():
        pytest.skip("not in a source tree")
    out = tmp_path_factory.mktemp("dist")
    sh(sys.executable, "-m", "build", "--outdir", out, ROOT)
    return out


def test_sdist_and_wheel_contents(dist):
    import masilc

    (wheel,) = dist.glob("masilc-*.whl")
    (sdist,) = dist.glob("masilc-*.tar.gz")
    assert wheel.name.startswith(f"masilc-{masilc.__version__}-")
    names = zipfile.ZipFile(wheel).namelist()
    for member in ("masilc/py.typed", "masilc/scenarios/example1.toml", "masilc/report_html.py", "masilc/reports/templates/page.html", "masilc/_version.py"):
        assert member in names, member
    meta = zipfile.ZipFile(wheel).read(next(n for n in names if n.endswith(".dist-info/METADATA"))).decode()
    assert f"Version: {masilc.__version__}" in meta
    assert "Provides-Extra: html" in meta and "Provides-Extra: control" in meta
    members = tarfile.open(sdist).getnames()
    top = f"masilc-{masilc.__version__}"
    for member in ("pyproject.toml", "README.md", "docs/conf.py", "docs/index.rst", "src/masilc/py.typed",
                   "tests/conftest.py"):
        assert f"{top}/{member}" in members, member


@pytest.mark.slow
def test_wheel_installs_in_a_fresh_venv_and_reproduces(dist, tmp_path, request):
    (wheel,) = dist.glob("masilc-*.whl")
    venv = tmp_path / "venv"
    sh(sys.executable, "-m", "venv", venv)
    py = venv / "bin" / "python"
    sh(py, "-m", "pip", "install", "-q", "--disable-pip-version-check", wheel)
    where = sh(py, "-c", "import masilc, sys; print(masilc.__file__); print(masilc.__version__)", cwd=tmp_path).stdout
    location, version = where.split()
    assert Path(location).is_relative_to(venv) and not Path(location).is_relative_to(ROOT)
    out = sh(venv / "bin" / "masilc", "--version", cwd=tmp_path).stdout
    assert out.strip() == f"masilc {version}"
    run_dir = tmp_path / "work"
    run_dir.mkdir()
    sh(venv / "bin" / "masilc", "reproduce", "--out", "r", cwd=run_dir)
    report = json.loads((run_dir / "r" / "report.json").read_text())
    assert len(list((run_dir / "r").glob("fig*.png"))) == 9
    # The installed code gives the same verdicts and, to rounding (the venv may lack the optional
    # compiled kernel), the same measurements as the source tree's run.
    # The session's reproduce is asked for only now: under pytest-xdist it may be running on the
    # other worker meanwhile, and this test's own install and run need not wait for it.
    _, source_report = request.getfixturevalue("reproduced")
    assert [c["verdict"] for c in report["claims"]] == [c["verdict"] for c in source_report["claims"]]
    a, b = report["numbers"]["example1"], source_report["numbers"]["example1"]
    assert a["rho"] == pytest.approx(b["rho"], rel=1e-12)
    assert a["error_max_iteration_40"] == pytest.approx(b["error_max_iteration_40"], rel=1e-6)
    assert report["numbers"]["example2"]["by_delta"]["10"]["variance_ratio"] == pytest.approx(
        source_report["numbers"]["example2"]["by_delta"]["10"]["variance_ratio"], rel=1e-6)
