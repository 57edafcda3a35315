"""The tuning layer sits above laws and analysis: imports run downward, with no circle."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

import masilc

SRC = Path(masilc.__file__).parent

#: package -> the masilc packages it must never import (at module level or inside a function).
FORBIDDEN = {
    "laws": ("masilc.analysis", "masilc.tuning", "masilc.running", "masilc.experiment"),
    "analysis": ("masilc.laws", "masilc.tuning", "masilc.running"),
    "identification": ("masilc.tuning", "masilc.analysis", "masilc.running"),
    "tuning": ("masilc.running.campaign", "masilc.running.runner", "masilc.cli", "masilc.experiment"),
}


def imported_modules(path: Path) -> list[tuple[int, str]]:
    """Every module an ``import`` or ``from ... import`` in ``path`` names (relative imports resolved)."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    package = ".".join(("masilc", *path.relative_to(SRC).parent.parts))
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.extend((node.lineno, a.name) for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.rsplit(".", node.level - 1)[0] if node.level > 1 else package
                name = f"{base}.{node.module}" if node.module else base
            else:
                name = node.module
            out.append((node.lineno, name))
    return out


def test_the_import_scanner_sees_function_local_and_relative_imports(tmp_path):
    probe = SRC / "laws" / "_probe_for_test.py"
    assert not probe.exists()
    try:
        probe.write_text("def f():\n    from masilc.tuning import recommend\n    from ..analysis import forecast\n")
        assert imported_modules(probe) == [(2, "masilc.tuning"), (3, "masilc.analysis")]
    finally:
        probe.unlink()


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_lower_layers_never_import_upward(package):
    bad = []
    for path in sorted((SRC / package).rglob("*.py")):
        for line, name in imported_modules(path):
            if any(name == f or name.startswith(f + ".") for f in FORBIDDEN[package]):
                bad.append(f"{path.relative_to(SRC)}:{line} imports {name}")
    assert bad == []


def test_the_law_auto_is_registered_from_the_tuning_layer():
    from masilc.laws.base import BUILTIN_LAWS, law_class

    assert BUILTIN_LAWS["auto"] == "masilc.tuning.auto_law"
    assert law_class("auto").__module__ == "masilc.tuning.auto_law"


def test_importing_analysis_loads_no_law_and_no_tuning():
    code = ("import importlib, pkgutil, sys\nimport masilc.analysis as A\n"
            "for m in pkgutil.iter_modules(A.__path__):\n    importlib.import_module('masilc.analysis.' + m.name)\n"
            "print(sorted(m for m in sys.modules if m.startswith(('masilc.laws', 'masilc.tuning', 'masilc.running'))))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=120)
    assert out.stdout.strip() == "[]"
