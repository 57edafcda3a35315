"""The documentation builds with zero warnings and documents every public name.

The build is Sphinx with warnings as errors (``-W``), as CI runs it; its
object inventory is then read back (independently of the directive that
generates the API pages) to check that every name of ``masilc.__all__`` has
an entry, and the scenario reference against the parser.  The examples
gallery is executed by the build: every example's page must show the
figures it drew.  Math is MathML written at build time: no page loads a
script from the network.  The CLI reference lists every subcommand of the
parser, and the troubleshooting page quotes only messages masilc can print.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

import masilc

DOCS = Path(__file__).resolve().parents[2] / "docs"

pytest.importorskip("sphinx")


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    if not DOCS.is_dir():
        pytest.skip("docs/ is not beside the tests")
    out = tmp_path_factory.mktemp("docs_html")
    proc = subprocess.run([sys.executable, "-m", "sphinx", "-W", "--keep-going", "-q", "-b", "html",
                           str(DOCS), str(out)], capture_output=True, text=True, timeout=900)
    return proc, out


@pytest.mark.slow
def test_docs_build_without_warnings(built):
    proc, out = built
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "WARNING" not in proc.stderr and "ERROR" not in proc.stderr, proc.stderr[-3000:]
    for page in ("index", "install", "reproducing", "own_plant", "hardware", "laws", "faults", "studies", "report",
                 "scenarios", "conventions", "cli", "api", "scenario_reference", "troubleshooting", "changelog",
                 "auto_examples/index"):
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
    topics = "".join(p.read_text() for p in (out / "api").glob("*.html"))
    summary = (out / "api.html").read_text()
    for n in masilc.__all__:
        obj = getattr(masilc, n)
        if callable(obj):
            assert (obj.__doc__ or "").strip(), f"masilc.{n} has no docstring"
        assert f'id="masilc.{n}"' in topics, n                    # its entry, on a topic page
        assert f'#masilc.{n}"' in summary, n                      # and a link to it from a summary table
    assert "<property object" not in (out / "laws.html").read_text()


def test_gallery_is_executed_with_its_figures(built):
    import re

    proc, out = built
    assert proc.returncode == 0, proc.stderr[-3000:]
    scripts = sorted((DOCS / "examples").glob("plot_*.py"))
    assert len(scripts) >= 7
    for script in scripts:
        page = (out / "auto_examples" / f"{script.stem}.html").read_text()
        images = re.findall(r'src="(\.\./_images/sphx_glr_' + script.stem + r'_\d{3}\.png)"', page)
        assert images, f"{script.name}: no figure on its page"
        for src in images:
            assert (out / "auto_examples" / src).stat().st_size > 5000, src


def test_math_is_mathml_and_pages_load_nothing_remote(built):
    import re

    proc, out = built
    assert proc.returncode == 0, proc.stderr[-3000:]
    index = (out / "index.html").read_text()
    assert index.count("<math") >= 3 and "<mfrac>" in index
    for page in out.rglob("*.html"):
        text = page.read_text()
        remote = re.findall(r'<(?:script|link)[^>]+(?:src|href)="(https?:)?//', text)
        assert not remote, (page.name, remote)
        assert "mathjax" not in text.lower(), page.name


def test_cli_reference_lists_every_command(built):
    from masilc.cli import build_parser

    proc, out = built
    assert proc.returncode == 0, proc.stderr[-3000:]
    page = (out / "cli.html").read_text()
    sub = next(a for a in build_parser()._actions if a.dest == "command")
    for name, parser in sub.choices.items():
        assert f">{name}<" in page, name
        for action in parser._actions:
            for flag in action.option_strings:
                if flag.startswith("--") and flag != "--help":
                    assert flag in page, (name, flag)


def test_troubleshooting_quotes_real_messages():
    """Each heading of the troubleshooting page is a fixed part of a message in masilc's source."""
    import re

    text = (DOCS / "troubleshooting.rst").read_text()
    headings = re.findall(r"^``(.+?)``\n   \S", text, re.M)
    assert len(headings) >= 20
    source = "\n".join(p.read_text() for p in (DOCS.parent / "src" / "masilc").rglob("*.py"))
    missing = [h for h in headings if h not in source]
    assert missing == [], missing


def test_scenario_reference_page_lists_every_accepted_key(built):
    from masilc.scenario_reference import accepted_keys, check

    assert check() == []
    proc, out = built
    page = (out / "scenario_reference.html").read_text()
    for table, keys in accepted_keys().items():
        for key in keys:
            assert f'<span class="pre">{key}</span>' in page, (table, key)


def test_pages_fit_a_phone(built):
    """At 390 px wide (a phone) no page scrolls sideways, and the MathML is laid out by the browser.

    Chromium comes from the system as for the report's browser test (CI installs it); outside CI the
    test skips when it is missing.
    """
    import os
    import shutil

    chromium = os.environ.get("MASILC_CHROMIUM", "/usr/bin/chromium")
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        sync_playwright = None
    if sync_playwright is None or not (Path(chromium).exists() or shutil.which(chromium)):
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail("the docs' phone test needs playwright and Chromium in CI")
        pytest.skip("playwright or Chromium not installed")
    proc, out = built
    assert proc.returncode == 0, proc.stderr[-3000:]
    pages = ["index", "install", "hardware", "cli", "api", "api/running", "troubleshooting",
             "auto_examples/index", "auto_examples/plot_05_hardware_campaign"]
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=chromium, headless=True,
                                     args=["--no-sandbox", "--disable-gpu", "--disable-background-networking"])
        page = browser.new_page(viewport={"width": 390, "height": 844})
        wide = {}
        for name in pages:
            page.goto((out / f"{name}.html").as_uri())
            overflow = page.evaluate("document.documentElement.scrollWidth - window.innerWidth")
            if overflow > 0:
                wide[name] = overflow
        page.goto((out / "index.html").as_uri())
        widths = page.evaluate("Array.from(document.querySelectorAll('math')).map(m => m.getBoundingClientRect().width)")
        browser.close()
    assert wide == {}, f"pages wider than the screen (px): {wide}"
    assert len(widths) >= 3 and min(widths) > 10, widths


def test_module_pages_do_not_repeat_public_names():
    """A public name is documented once, as ``masilc.X``; a module's automodule entry that listed it again
    would make every unqualified reference to it ambiguous (a -W error)."""
    import importlib
    import re

    text = (DOCS / "api" / "modules.rst").read_text()
    repeated = []
    for m in re.finditer(r"\.\. automodule:: (\S+)\n((?:   :.*\n)*)", text):
        options = m.group(2)
        listed = re.search(r":members:(.*)", options).group(1).split(",") if ":members:" in options else []
        listed = {n.strip() for n in listed if n.strip()}
        excluded = set(re.search(r":exclude-members:(.*)", options).group(1).replace(" ", "").split(",")) \
            if ":exclude-members:" in options else set()
        module = importlib.import_module(m.group(1))
        for name in masilc.__all__:
            obj = getattr(masilc, name)
            if getattr(obj, "__module__", None) != module.__name__ or name in excluded:
                continue
            if not listed or name in listed:
                repeated.append(f"{m.group(1)}.{name}")
    assert repeated == [], f"add these to the automodule's :exclude-members: {repeated}"
