"""Every code block of the documentation runs, page by page, in order.

``.. code-block:: python`` blocks of one page share a namespace and run in
a fresh folder (``.. code-block:: toml`` blocks must parse); ``.. code-block:: console`` blocks run each ``$ masilc ...``
line with this interpreter (``python -m masilc``) in the same folder and
must exit 0 (``masilc reproduce --out DIR`` is the one command the suite
runs once per session, in the ``reproduced`` fixture: its output is copied
to DIR instead of running the same twelve seconds again).  A page whose blocks fail is reported with the block's source.
"""

from __future__ import annotations

import re
import shlex
import shutil
import subprocess
import sys
import textwrap
import warnings
from pathlib import Path

import pytest

DOCS = Path(__file__).resolve().parents[2] / "docs"
PAGES = sorted(p.name for p in DOCS.glob("*.rst")) if DOCS.is_dir() else []
BLOCK = re.compile(r"^\.\. code-block:: (\w+)\n((?:\n|[ \t]+.*\n)+)", re.M)


def blocks(text: str) -> list[tuple[str, str]]:
    """(language, code) of every code-block directive, dedented."""
    out = []
    for lang, body in BLOCK.findall(text + "\n"):
        lines = body.split("\n")
        while lines and not lines[0].strip():       # options would go here; none are used
            lines.pop(0)
        out.append((lang, textwrap.dedent("\n".join(lines)).strip("\n") + "\n"))
    return out


def test_pages_have_code():
    if not PAGES:
        pytest.skip("docs/ is not beside the tests")
    counted = {p: len(blocks((DOCS / p).read_text())) for p in PAGES}
    for page in ("reproducing.rst", "own_plant.rst", "laws.rst", "report.rst", "scenarios.rst", "conventions.rst"):
        assert counted[page] >= 1, page
    # Every code block is one of the two kinds this test runs, or TOML, which must parse.
    langs = {lang for p in PAGES for lang, _ in blocks((DOCS / p).read_text())}
    assert langs <= {"python", "console", "toml"}, langs
    import tomllib

    for page in PAGES:
        for n, (lang, src) in enumerate(blocks((DOCS / page).read_text())):
            if lang == "toml":
                try:
                    tomllib.loads(src)
                except tomllib.TOMLDecodeError as exc:
                    pytest.fail(f"{page}, TOML block {n} does not parse: {exc}\n{src}")


@pytest.mark.parametrize("page", [p for p in PAGES if blocks((DOCS / p).read_text())])
def test_page_code_runs(page, tmp_path, monkeypatch, request):
    code = blocks((DOCS / page).read_text())
    monkeypatch.chdir(tmp_path)
    ns: dict = {"__name__": f"docs_{page[:-4]}"}
    for n, (lang, src) in enumerate(code):
        if lang == "python":
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")        # pages that show warnings catch them themselves
                try:
                    exec(compile(src, f"{page} block {n}", "exec"), ns)
                except Exception as exc:  # noqa: BLE001 - reported with the block
                    pytest.fail(f"{page}, code block {n} failed: {type(exc).__name__}: {exc}\n{src}")
        elif lang == "console":
            for line in src.splitlines():
                if not line.startswith("$ "):
                    continue
                argv = shlex.split(line[2:])
                assert argv[0] == "masilc", f"{page}: console blocks run masilc only, got {line!r}"
                if argv[1:3] == ["reproduce", "--out"] and len(argv) == 4:
                    shutil.copytree(request.getfixturevalue("reproduced")[0], tmp_path / argv[3])
                    continue
                proc = subprocess.run([sys.executable, "-m", "masilc", *argv[1:]], capture_output=True, text=True,
                                      timeout=300)
                assert proc.returncode == 0, f"{page}: {line!r} exited {proc.returncode}: {proc.stderr[-2000:]}"
