"""The public API carries type hints that ``mypy --strict`` accepts on a typed program using it.

mypy follows masilc's own modules silently (their inner typing is not
under test here) and reports on the example; a second program with a
deliberate type error must be rejected, which shows that mypy sees
masilc's real types rather than ``Any``.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

import masilc

pytest.importorskip("mypy")
EXAMPLE = Path(__file__).resolve().parent / "typing" / "typed_example.py"


def mypy(path: Path, cache: Path) -> subprocess.CompletedProcess:
    env = dict(os.environ)
    root = Path(masilc.__file__).resolve().parents[1]
    if "site-packages" not in root.parts:      # an editable install: point mypy at the source tree
        env["MYPYPATH"] = str(root)
    return subprocess.run([sys.executable, "-m", "mypy", "--strict", "--follow-imports=silent",
                           "--cache-dir", str(cache), "--no-error-summary", str(path)],
                          capture_output=True, text=True, env=env, timeout=300)


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    """One mypy cache for both runs (numpy's stubs are analysed once)."""
    return tmp_path_factory.mktemp("mypy_cache")


def test_typed_example_passes_mypy_strict(cache):
    proc = mypy(EXAMPLE, cache)
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_typed_example_runs(tmp_path):
    proc = subprocess.run([sys.executable, str(EXAMPLE)], capture_output=True, text=True, cwd=tmp_path, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]


def test_mypy_sees_masilc_types(tmp_path, cache):
    bad = tmp_path / "bad.py"
    bad.write_text(
        "import masilc\n"
        "def f(h: masilc.History, t: masilc.Topology) -> None:\n"
        "    k: str = h.iterations\n"
        "    masilc.ILCProblem(reference=[1.0, 2.0], topology='graph', u0=0.0)\n"
        "    rho: str = t.rho\n")
    proc = mypy(bad, cache)
    assert proc.returncode == 1
    out = proc.stdout
    assert 'bad.py:3: error: Incompatible types in assignment (expression has type "int"' in out, out
    assert 'bad.py:4: error: Argument "topology" to "ILCProblem" has incompatible type "str"' in out, out
    assert 'bad.py:5: error: Incompatible types in assignment (expression has type "float"' in out, out
