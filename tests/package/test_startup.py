"""Start-up stays light (lazy imports) and BLAS-heavy analysis runs under a thread cap."""

from __future__ import annotations

import importlib
import importlib.metadata
import pkgutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import masilc
import masilc.laws
from masilc._threads import blas_thread_cap, blas_threads
from masilc.errors import MasilcError
from masilc.laws.base import _REGISTRY, BUILTIN_LAWS, available_laws, law_class, register_law
from masilc.system.topology import Topology

HEAVY = ("scipy.signal", "scipy.stats", "matplotlib", "numba", "dask", "distributed", "pyarrow", "plotly")


#: Not needed to load a scenario or check a small one (~0.25 s of imports between them).
SOLVERS = ("scipy.optimize", "scipy.linalg")

#: Imported where they are used, not to load a scenario or check it: scipy.sparse (~0.1 s with
#: scipy's array-API layer), numpy.ma, the modules of laws other than the scenario's own, the
#: identification methods (only their designs are read) and the fault models of a [faults] table.
LAZY = ("scipy", "scipy.sparse", "numpy.ma", "masilc.analysis.convergence", "masilc.analysis.forecast",
        "masilc.tuning.recommendation", "masilc.tuning.noise_choice", "masilc.tuning.prediction",
        *sorted(set(BUILTIN_LAWS.values()) - {"masilc.laws.reciprocal"}),
        "masilc.identification.nstep", "masilc.identification.banded", "masilc.identification.session",
        "masilc.system.plant", "masilc.system.network", "masilc.system.faults")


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


def imported_by_command(*args: str) -> set[str]:
    """The modules in ``sys.modules`` when the ``masilc`` command (its ``__main__``) exits."""
    code = ("import atexit, runpy, sys\n"
            "atexit.register(lambda: sys.stderr.write('MODULES ' + ' '.join(sorted(sys.modules)) + '\\n'))\n"
            f"sys.argv = ['masilc', *{list(args)!r}]\n"
            "runpy.run_module('masilc', run_name='__main__', alter_sys=True)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.startswith(f"scenario: {args[-1]}")
    return set(out.stderr.splitlines()[-1].split()[1:])


def test_check_command_imports_nothing_lazy():
    modules = imported_by_command("check", "example1")
    assert "masilc.scenario" in modules and "masilc.laws.reciprocal" in modules   # the probe sees the path
    assert sorted(modules & set(LAZY + HEAVY + SOLVERS)) == []
    # Example 3's continuous agents are discretised by scipy.linalg's expm, without scipy.signal
    modules = imported_by_command("check", "example3")
    assert sorted(modules & set(LAZY + HEAVY + SOLVERS)) == ["numpy.ma", "scipy", "scipy.linalg"]
    # a [faults] table with switching graphs and packet loss: its fault models, still no scipy
    modules = imported_by_command("check", "example1_switching")
    assert "masilc.system.network" in modules and "scipy" not in modules
    # initial shifts: the predicted floor simulates the free response without the compiled kernel
    modules = imported_by_command("check", "example2_initial_shift")
    assert "masilc.analysis.faults" in modules and sorted(modules & set(HEAVY)) == []


def test_loading_a_scenario_imports_its_law_only():
    code = ("from masilc.scenario import builtin_scenario_path, load_scenario\n"
            "s = load_scenario(builtin_scenario_path('example1'))\n"
            "assert s.law.name == 'paper' and s.topology.unreachable() == []\n")
    assert heavy_modules_after(code, LAZY) == []
    # another kind imports its own module (and what that needs), and still no scipy.sparse
    code = ("import tomllib\nfrom masilc.scenario import builtin_scenario_path, parse_scenario\n"
            "data = tomllib.loads(builtin_scenario_path('example1').read_text())\n"
            "data['law'] = {'kind': 'norm-optimal', 'weight': 0.1}\n"
            "assert parse_scenario(data).law.name == 'norm-optimal'\n")
    assert heavy_modules_after(code, LAZY) == ["masilc.laws.optimal"]


def test_sparse_algebra_still_imports_scipy_sparse():
    code = ("import numpy as np\nfrom masilc.scenario import builtin_scenario_path, load_scenario\n"
            "s = load_scenario(builtin_scenario_path('example1'))\nassert s.topology.rho < 1\n")
    assert heavy_modules_after(code, ("scipy.sparse",)) == []
    code += "assert (s.topology.P_sparse @ np.ones(4)).shape == (4,)\n"
    assert heavy_modules_after(code, ("scipy.sparse",)) == ["scipy.sparse"]


def test_law_registry_names_the_module_of_every_shipped_law():
    import masilc.laws as laws_package
    import masilc.tuning as tuning_package
    for package in (laws_package, tuning_package):
        for info in pkgutil.iter_modules(package.__path__):
            importlib.import_module(f"{package.__name__}.{info.name}")
    shipped = {name: cls for name, cls in _REGISTRY.items() if cls.__module__.startswith(("masilc.laws.", "masilc.tuning."))}
    assert {name: cls.__module__ for name, cls in shipped.items()} == BUILTIN_LAWS
    assert set(available_laws()) >= set(BUILTIN_LAWS) and available_laws() == sorted(available_laws())
    for name, module in BUILTIN_LAWS.items():
        assert law_class(name) is getattr(sys.modules[module], law_class(name).__name__)


def test_lazy_law_registry_loads_on_first_use():
    code = ("import sys\nfrom masilc.laws import available_laws, make_law\n"
            f"assert available_laws() == {available_laws()!r}\n"
            "assert make_law('pd-type', gain=0.5).name == 'pd-type'\n")
    assert heavy_modules_after(code, LAZY) == ["masilc.laws.pd"]
    # an unknown name lists every shipped law without importing one
    code = ("from masilc.laws import make_law\nfrom masilc.errors import MasilcError\n"
            "try:\n    make_law('nope')\nexcept MasilcError as exc:\n    print(exc)\n")
    out = subprocess.run([sys.executable, "-c", code + f"import sys\nprint([m for m in {LAZY!r} if m in sys.modules])"],
                         capture_output=True, text=True, check=True).stdout.splitlines()
    assert out == [f"law: unknown kind 'nope' (available: {', '.join(sorted(BUILTIN_LAWS))})", "[]"]


def test_law_package_names_resolve():
    import masilc.laws as laws_package
    import masilc.tuning as tuning_package
    for package in (laws_package, tuning_package):
        for name in package.__all__:
            value = getattr(package, name)
            assert getattr(value, "__name__", name) == name
    assert laws_package.NormOptimalLaw is importlib.import_module("masilc.laws.optimal").NormOptimalLaw
    assert tuning_package.recommend is importlib.import_module("masilc.tuning.recommendation").recommend
    assert laws_package.polynomial is importlib.import_module("masilc.laws.polynomial")
    with pytest.raises(AttributeError):
        laws_package.no_such_law  # noqa: B018
    # the law 'auto' is registered by the tuning layer, reached through the registry
    code = ("from masilc.laws import *\nfrom masilc.laws.base import law_class\n"
            "assert law_class('auto').__module__ == 'masilc.tuning.auto_law'\n"
            "from masilc.tuning import AutoLaw\nassert law_class('auto') is AutoLaw\n")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)


def test_a_shipped_law_name_is_reserved():
    from dataclasses import dataclass

    from masilc.laws.base import Law

    @dataclass(frozen=True)
    class Other(Law):
        name = "gated"

    with pytest.raises(TypeError, match="gated"):
        register_law(Other)
    assert law_class("gated").__module__ == "masilc.laws.gated"


def test_unknown_law_kind_is_one_line_from_the_cli(tmp_path):
    text = (Path(masilc.__file__).parent / "scenarios" / "example1.toml").read_text()
    bad = tmp_path / "bad.toml"
    bad.write_text(text + '\n[law]\nkind = "fancy"\n')
    out = subprocess.run([sys.executable, "-m", "masilc", "check", str(bad)], capture_output=True, text=True, timeout=120)
    assert out.returncode == 2 and out.stdout == ""
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and "law.kind: unknown law kind 'fancy'" in lines[0]
    assert all(kind in lines[0] for kind in ("paper", "norm-optimal", "gated", "auto"))


# -- Topology built with numpy, scipy.sparse where sparse algebra is done -------------------

def _random_adjacency(rng, M, density):
    A = rng.random((M, M)) * (rng.random((M, M)) < density)
    np.fill_diagonal(A, 0.0)
    A[np.arange(1, M), np.arange(M - 1)] += 0.1 + rng.random(M - 1)   # a chain from agent 1
    return A


@pytest.mark.parametrize("M, density", [(4, 0.5), (17, 0.3), (60, 0.1), (250, 0.05)])
def test_topology_numbers_equal_the_scipy_construction(M, density):
    sp = pytest.importorskip("scipy.sparse")
    rng = np.random.default_rng(M)
    A = _random_adjacency(rng, M, density)
    s = np.zeros(M)
    s[0] = 0.5
    # the same graph given densely and as scipy.sparse arrays: the same bits everywhere
    dense, sparse = Topology.from_adjacency(A, s), Topology.from_adjacency(sp.csr_array(A), s)
    # the scipy construction written out: L = diag(row sums) - A, P = L + S
    Adj = sp.csr_array(A)
    L = (sp.diags_array(np.asarray(Adj.sum(axis=1)).ravel()) - Adj).tocsr()
    P = (L + sp.diags_array(s)).tocsr()
    for topo in (dense, sparse, Topology(L.toarray(), s), Topology(L, s)):
        assert np.array_equal(topo.laplacian, L.toarray()) and np.array_equal(topo.P, P.toarray())
        for got, want in ((topo.laplacian_sparse, L), (topo.P_sparse, P)):
            assert np.array_equal(got.indptr, want.indptr) and np.array_equal(got.indices, want.indices)
            assert np.array_equal(got.data, want.data)
        for j in range(M):
            idx, w = topo.neighbours(j)
            row = slice(L.indptr[j], L.indptr[j + 1])
            off = L.indices[row] != j
            assert np.array_equal(idx, L.indices[row][off]) and np.array_equal(w, -L.data[row][off])
        assert topo.rho == dense.rho and topo.spectral_radius == dense.spectral_radius
    if M <= 200:   # the dense figures of the paper
        assert dense.rho == np.linalg.norm(np.eye(M) - P.toarray(), 2)


def test_unreachable_agrees_with_a_graph_search():
    nx = pytest.importorskip("networkx")
    rng = np.random.default_rng(3)
    for trial in range(20):
        M = int(rng.integers(2, 30))
        A = rng.random((M, M)) * (rng.random((M, M)) < 0.08)
        np.fill_diagonal(A, 0.0)
        s = (rng.random(M) < 0.1) * rng.random(M)
        g = nx.DiGraph()
        g.add_nodes_from(range(M + 1))      # node M: the leader
        g.add_edges_from((i, j) for j, i in zip(*np.nonzero(A)))     # A[j, i] > 0: j receives from i
        g.add_edges_from((M, j) for j in np.flatnonzero(s))
        expected = sorted(set(range(M)) - nx.descendants(g, M))
        assert Topology.from_adjacency(A, s, check_reachable=False).unreachable() == expected


def test_network_links_equal_the_scipy_construction():
    sp = pytest.importorskip("scipy.sparse")
    from masilc.system.network import FaultyNetwork, Switching

    rng = np.random.default_rng(8)
    M = 12
    graphs = []
    for k in range(3):
        A = rng.random((M, M)) * (rng.random((M, M)) < 0.2)
        np.fill_diagonal(A, 0.0)
        s = np.zeros(M)
        s[k] = 0.5
        graphs.append(Topology.from_adjacency(A, s, check_reachable=False))
    # the union of the links and each graph's weights on it, written with scipy.sparse
    union = sum((abs(g.laplacian_sparse) for g in graphs), sp.csr_array((M, M))).tocoo()
    keep = union.row != union.col
    order = np.lexsort((union.col[keep], union.row[keep]))
    rows, cols = union.row[keep][order], union.col[keep][order]
    net = FaultyNetwork(Switching(graphs, "random", probabilities=[0.5, 0.25, 0.25]), packet_loss=0.2, seed=1)
    assert np.array_equal(net._rows, rows) and np.array_equal(net._cols, cols)
    for g, w, d in zip(graphs, net._w, net._diag):
        adj = (sp.diags_array(g.laplacian_sparse.diagonal()) - g.laplacian_sparse).tocsr()
        assert np.array_equal(w, np.asarray(adj[rows, cols]).ravel())
        assert np.array_equal(d, g.laplacian_sparse.diagonal() + g.pinning)
    # the union graph's reachability: the graph search of the union's adjacency
    union_adj = sum((abs(sp.diags_array(g.laplacian_sparse.diagonal()) - g.laplacian_sparse) for g in graphs),
                    sp.csr_array((M, M)))
    expected = Topology.from_adjacency(union_adj, sum(g.pinning for g in graphs), check_reachable=False).unreachable()
    assert net.switching.unreachable() == expected


def test_topology_validation_messages():
    sp = pytest.importorskip("scipy.sparse")
    cases = [
        ([[1, 0.5, -1.5], [0, 0, 0], [0, 0, 0]], "off-diagonal entries must be <= 0 .* got 0.5 at row 1, column 2"),
        ([[1, -0.5], [0, 0]], "row sums must be zero, row 1 sums to 0.5"),
        ([[1, -1, 0], [0, 0, 0]], r"square \(M, M\) matrix, got shape \(2, 3\)"),
    ]
    for L, msg in cases:
        for given in (L, sp.csr_array(np.array(L, dtype=float))):
            with pytest.raises(MasilcError, match=msg):
                Topology(given, np.ones(len(L)))
    with pytest.raises(MasilcError, match="laplacian: non-finite"):
        Topology(sp.csr_array(np.array([[np.nan, 0.0], [0.0, 0.0]])), [1.0, 0.0])
    for A, msg in [([[0, -1, 2], [0, 0, 0], [0, 0, 0]], r"weights must be >= 0, got -1.0"),
                   ([[0, 1, 0], [0, 2, 0], [0, 0, 5]], r"no self-loops\), row 2 has 2.0")]:
        for given in (A, sp.csr_array(np.array(A, dtype=float))):
            with pytest.raises(MasilcError, match=msg):
                Topology.from_adjacency(given, [1.0, 0.0, 0.0])


def test_every_public_name_resolves():
    for name in masilc.__all__:
        value = getattr(masilc, name)
        if name == "__version__":
            assert value == importlib.metadata.version("masilc")
        else:   # the class or function of that name, defined in masilc, not a module or a stand-in
            assert value.__name__ == name and value.__module__.startswith("masilc."), name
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
