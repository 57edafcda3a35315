"""BLAS thread capping: every BLAS-heavy call of masilc runs under the cap of masilc._threads.

The audit (tests/ground/blas_audit.py) runs the law builds, recommend, the analysis
(dense and sparse paths), identification and the fault analyses in a fresh
interpreter and records the BLAS threads each call into numpy.linalg,
scipy.linalg, scipy.sparse.linalg or scipy.optimize saw.  A static scan of
the source lists every such call site, so that a new one that the audit
does not reach fails here until it is capped and audited (or, if trivial,
listed below with the reason).
"""

from __future__ import annotations

import ast
import json
import os
import subprocess
import sys
import textwrap
import threading
from pathlib import Path

import numpy as np
import pytest
from threadpoolctl import ThreadpoolController

import masilc
from masilc._threads import blas_cap_active, blas_thread_cap, blas_threads

SRC = Path(masilc.__file__).parent
AUDIT = Path(__file__).with_name("blas_audit.py")
SCIPY_MODULES = ("scipy.linalg", "scipy.sparse.linalg", "scipy.optimize")

#: Call sites left uncapped on purpose: no BLAS call of any size is made there.
TRIVIAL = {
    "identification/secant.py::relative": "for inspection (no run calls it): norms and one matrix-vector product "
                                          "per agent",
    "compare.py::law_row": "norms along an axis of a (K+1, M*N) history: a sum of squares, no BLAS",
    "reproduce.py::_reproduce_into": "norms along an axis of the Example 1 history: no BLAS",
    "reproduce.py::_explain_example3": "one 80 x 80 solve for the text of the report",
    "system/statespace.py::discretise": "the exponential of one (n+1) x (n+1) matrix per agent (zero-order hold)",
}


def _blas_counts():
    return [c.num_threads for c in ThreadpoolController().lib_controllers if c.user_api == "blas"]


def _run_audit(tmp_path, *args, cap=None):
    env = {k: v for k, v in os.environ.items() if k != "MASILC_BLAS_THREADS"}
    if cap is not None:
        env["MASILC_BLAS_THREADS"] = cap
    out = tmp_path / "audit.json"
    subprocess.run([sys.executable, str(AUDIT), str(out), *args], check=True, env=env, cwd=tmp_path, timeout=300)
    return {site: {int(k): v for k, v in counts.items()} for site, counts in json.loads(out.read_text()).items()}


def _call_sites() -> set[str]:
    """``file::function`` of every call to np.linalg.*, to a name imported from SCIPY_MODULES, or to
    masilc._batched's matrix-vector products (np.matmul)."""
    sites = set()
    for path in sorted(SRC.rglob("*.py")):
        tree = ast.parse(path.read_text(encoding="utf-8"))
        names = {a.asname or a.name for node in ast.walk(tree) if isinstance(node, ast.ImportFrom)
                 and node.module in (*SCIPY_MODULES, "masilc._batched") for a in node.names if a.name[0].islower()}
        rel = path.relative_to(SRC).as_posix()

        def visit(node, where):
            for child in ast.iter_child_nodes(node):
                inner = where
                if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)):
                    inner = child.name
                elif isinstance(child, ast.GeneratorExp):
                    inner = "<genexpr>"
                if isinstance(child, ast.Call):
                    f = child.func
                    numpy_linalg = (isinstance(f, ast.Attribute) and isinstance(f.value, ast.Attribute)
                                    and f.value.attr == "linalg" and isinstance(f.value.value, ast.Name)
                                    and f.value.value.id == "np")
                    if numpy_linalg or (isinstance(f, ast.Name) and f.id in names):
                        sites.add(f"{rel}::{where}")
                visit(child, inner)

        visit(tree, "<module>")
    return sites


@pytest.fixture(scope="module")
def audit(tmp_path_factory):
    return _run_audit(tmp_path_factory.mktemp("audit"))


@pytest.mark.slow
def test_every_audited_blas_call_runs_on_one_thread(audit):
    escaped = {site: counts for site, counts in audit.items() if set(counts) != {1}}
    assert not escaped, f"BLAS calls outside the cap (threads: calls): {escaped}"


def test_the_audit_reaches_every_blas_call_site_of_the_package(audit):
    sites = _call_sites()
    assert "laws/optimal.py::build" in sites and "analysis/convergence.py::asymptotic_rate_bounds" in sites
    missing = sorted(sites - set(audit) - set(TRIVIAL))
    assert not missing, f"BLAS call sites the audit does not reach: {missing}"
    assert set(TRIVIAL) <= sites, f"stale entries in TRIVIAL: {sorted(set(TRIVIAL) - sites)}"


def test_the_audit_sees_calls_that_escape(tmp_path):
    # MASILC_BLAS_THREADS=0 turns the cap off: the same calls then run on the default two threads
    audit = _run_audit(tmp_path, "quick", cap="0")
    assert audit["laws/optimal.py::build"] == {2: audit["laws/optimal.py::build"][2]}
    assert all(set(counts) == {2} for counts in audit.values())


@pytest.fixture
def two_threads():
    """BLAS pools at 2 outside the blocks, whatever this machine's default, so that a cap of 1 shows."""
    with ThreadpoolController().limit(limits=2, user_api="blas"):
        yield


def test_blocks_nest_and_the_outermost_restores(two_threads):
    assert set(_blas_counts()) == {2} and not blas_cap_active()
    with blas_threads():
        assert set(_blas_counts()) == {1} and blas_cap_active()
        with blas_threads():
            assert set(_blas_counts()) == {1}
        assert set(_blas_counts()) == {1} and blas_cap_active()
    assert set(_blas_counts()) == {2} and not blas_cap_active()


def test_a_decorated_function_runs_capped_and_an_error_restores(two_threads):
    @blas_threads()
    def inside():
        assert set(_blas_counts()) == {1}
        raise ValueError("boom")

    with pytest.raises(ValueError, match="boom"):
        inside()
    assert set(_blas_counts()) == {2} and not blas_cap_active()


def test_interleaved_threads_keep_the_cap_until_the_last_block_closes(two_threads):
    first_in, second_in, first_out = threading.Event(), threading.Event(), threading.Event()
    seen = {}

    def first():
        with blas_threads():
            first_in.set()
            second_in.wait(10)
        first_out.set()

    def second():
        first_in.wait(10)
        with blas_threads():
            second_in.set()
            first_out.wait(10)
            seen["after the first closed"] = set(_blas_counts())

    threads = [threading.Thread(target=first), threading.Thread(target=second)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(20)
    assert seen == {"after the first closed": {1}}
    assert set(_blas_counts()) == {2} and not blas_cap_active()


@pytest.mark.parametrize(("value", "cap"), [(None, 1), ("2", 2), ("0", None), ("-3", None), ("x", 1)])
def test_the_cap_comes_from_the_environment(monkeypatch, value, cap):
    if value is None:
        monkeypatch.delenv("MASILC_BLAS_THREADS", raising=False)
    else:
        monkeypatch.setenv("MASILC_BLAS_THREADS", value)
    assert blas_thread_cap() == cap


def test_no_cap_leaves_the_pools_alone(two_threads, monkeypatch):
    monkeypatch.setenv("MASILC_BLAS_THREADS", "0")
    with blas_threads():
        assert set(_blas_counts()) == {2} and not blas_cap_active()


def test_a_library_loaded_inside_a_block_is_capped_by_the_next_block(tmp_path):
    # SciPy's own OpenBLAS loads with the first import of scipy.linalg: a cap opened before that
    # import does not cover it; the next block (opened after the import) does.
    script = textwrap.dedent("""
        import json, sys
        import numpy as np
        from threadpoolctl import ThreadpoolController
        from masilc._threads import blas_threads

        def threads():
            libs = [c for c in ThreadpoolController().lib_controllers if c.user_api == "blas"]
            return {("old" if c.filepath in known else "new"): c.num_threads for c in libs}

        assert "scipy.linalg" not in sys.modules
        known = {c.filepath for c in ThreadpoolController().lib_controllers}
        out = {}
        with blas_threads():
            import scipy.linalg
            for c in ThreadpoolController().lib_controllers:
                if c.user_api == "blas" and c.filepath not in known:
                    c.set_num_threads(2)   # what a new library starts at on two cores
            out["loaded inside"] = threads()
            with blas_threads():
                out["next block"] = threads()
        out["after"] = threads()
        json.dump(out, open(sys.argv[1], "w"))
    """)
    (tmp_path / "s.py").write_text(script)
    subprocess.run([sys.executable, str(tmp_path / "s.py"), str(tmp_path / "o.json")], check=True, timeout=120,
                   env={k: v for k, v in os.environ.items() if k != "MASILC_BLAS_THREADS"})
    out = json.loads((tmp_path / "o.json").read_text())
    if "new" not in out["loaded inside"]:
        pytest.skip("scipy.linalg shares numpy's BLAS library here")
    assert out["loaded inside"] == {"old": 1, "new": 2}     # the escape the next block closes
    assert out["next block"] == {"old": 1, "new": 1}
    assert out["after"]["new"] == 2                         # restored to what it started at


def test_capped_results_equal_uncapped_ones(two_threads):
    from masilc.laws import NormOptimalLaw

    rng = np.random.default_rng(5)
    G = np.tril(rng.normal(size=(3, 40, 40))) + 4 * np.eye(40)
    K = NormOptimalLaw(weight=0.1).build(None, G)
    ref = np.stack([np.linalg.solve(g.T @ g + 0.1 * np.eye(40), g.T) for g in G])
    np.testing.assert_allclose(K, ref, rtol=1e-10, atol=1e-12)


def test_analysis_warnings_still_point_at_the_caller():
    from masilc import ConvergenceWarning, Topology, analyze

    G = np.array([[[1.0, 0.0], [5.0, 1.0]]])          # T = I - 0.5 G: rate 0.5, ||T||_2 > 1
    with pytest.warns(ConvergenceWarning, match="not be monotone") as record:
        analyze(Topology([[0.0]], [0.5]), G, np.ones((1, 2)))
    assert record[0].filename == __file__
