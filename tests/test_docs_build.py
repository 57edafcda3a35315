"""The documentation builds with zero warnings and documents every public name.

The build is Sphinx with warnings as errors (``-W``), as CI runs it; its
object inventory is then read back (independently of the directive that
generates the API page) to check that every name of ``masilc.__all__`` has
an entry, and the scenario reference against the parser.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

import masilc

DOCS = Path(__file__).resolve().parents[1] / "docs"

pytest.importorskip("sphinx")


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    if not DOCS.is_dir():
        pytest.skip("docs/ is not beside the tests")
    out = tmp_path_factory.mktemp("docs_html")
    proc = subprocess.run([sys.executable, "-m", "sphinx", "-W", "--keep-going", "-q", "-b", "html",
                           str(DOCS), str(out)], capture_output=True, text=True, timeout=300)
    return proc, out


def test_docs_build_without_warnings(built):
    proc, out = built
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "WARNING" not in proc.stderr and "ERROR" not in proc.stderr, proc.stderr[-3000:]
    for page in ("index", "reproducing", "own_plant", "laws", "report", "scenarios", "conventions", "api",
                 "scenario_reference"):
        assert (out / f"{page}.html").is_file(), page


def test_every_public_name_has_a_documented_entry(built):
    from sphinx.util.inventory import InventoryFile

    proc, out = built
    assert proc.returncode == 0, proc.stderr[-3000:]
    with open(out / "objects.inv", "rb") as fh:
        inv = InventoryFile.load(fh, "", lambda base, uri: uri)
    names = {name for domain in inv.data.values() for name in domain} if hasattr(inv, "data") else \
        {name for domain in inv.values() for name in domain}
    missing = [n for n in masilc.__all__ if f"masilc.{n}" not in names]
    assert missing == [], f"public names without a documentation entry: {missing}"
    api = (out / "api.html").read_text()
    for n in masilc.__all__:
        obj = getattr(masilc, n)
        if callable(obj):
            assert (obj.__doc__ or "").strip(), f"masilc.{n} has no docstring"
        assert f'id="masilc.{n}"' in api, n


def test_scenario_reference_page_lists_every_accepted_key(built):
    from masilc.scenario_reference import accepted_keys, check

    assert check() == []
    proc, out = built
    page = (out / "scenario_reference.html").read_text()
    for table, keys in accepted_keys().items():
        for key in keys:
            assert f'<span class="pre">{key}</span>' in page, (table, key)
