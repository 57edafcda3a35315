"""Start-up stays light (lazy imports) and BLAS-heavy analysis runs under a thread cap."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

import masilc
from masilc._threads import blas_thread_cap, blas_threads

HEAVY = ("scipy.signal", "scipy.stats", "matplotlib", "numba", "dask", "distributed", "pyarrow", "plotly")


#: Not needed to load a scenario or check a small one (~0.25 s of imports between them).
SOLVERS = ("scipy.optimize", "scipy.linalg")


def heavy_modules_after(code: str, heavy=HEAVY) -> list[str]:
    probe = code + f"\nimport sys\nprint(','.join(m for m in {tuple(heavy)!r} if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True)
    return [m for m in out.stdout.strip().splitlines()[-1].split(",") if m] if out.stdout.strip() else []


def test_import_masilc_is_light():
    assert heavy_modules_after("import masilc") == []


def test_version_and_check_are_light():
    code = ("import contextlib, io\nfrom masilc.cli import main\n"
            "with contextlib.redirect_stdout(io.StringIO()):\n"
            "    try:\n        main(['--version'])\n    except SystemExit:\n        pass\n"
            "    assert main(['check', 'example2']) == 0\n")
    assert heavy_modules_after(code) == []


def test_scenario_loading_and_check_import_no_solver():
    # the laws' solvers (least squares, Cholesky) are imported by the step that uses them
    assert heavy_modules_after("import masilc.scenario", SOLVERS) == []
    code = ("import contextlib, io\nfrom masilc.cli import main\n"
            "with contextlib.redirect_stdout(io.StringIO()):\n"
            "    assert main(['check', 'example1']) == 0\n")
    assert heavy_modules_after(code, HEAVY + SOLVERS) == []
    # and the path that needs one still gets it
    code = ("import numpy as np\nfrom masilc.laws.optimal import NormOptimalLaw\n"
            "K = NormOptimalLaw(weight=1.0).build(None, np.eye(3)[None])\n"
            "assert np.allclose(K[0], np.eye(3) / 2)\n")
    assert heavy_modules_after(code, ("scipy.linalg",)) == ["scipy.linalg"]


def test_every_public_name_resolves():
    for name in masilc.__all__:
        assert getattr(masilc, name) is not None, name
    assert set(masilc.__all__) <= set(dir(masilc))
    from masilc import MultiAgentSystem
    from masilc.system.simulator import MultiAgentSystem as direct
    assert MultiAgentSystem is direct
    with pytest.raises(AttributeError):
        masilc.no_such_name  # noqa: B018


def test_blas_threads_caps_the_pools(monkeypatch):
    threadpoolctl = pytest.importorskip("threadpoolctl")
    monkeypatch.delenv("MASILC_BLAS_THREADS", raising=False)
    assert blas_thread_cap() == 1
    np.linalg.eigvals(np.eye(3))  # make sure BLAS is loaded
    with blas_threads():
        blas = [p for p in threadpoolctl.threadpool_info() if p["user_api"] == "blas"]
        assert blas and all(p["num_threads"] == 1 for p in blas)
    monkeypatch.setenv("MASILC_BLAS_THREADS", "0")
    assert blas_thread_cap() is None
    monkeypatch.setenv("MASILC_BLAS_THREADS", "3")
    assert blas_thread_cap() == 3
