"""Function-local imports (README, Layout): only for a start-up cost or an optional dependency, and said so.

A module imports at its top.  An import inside a function is kept only where
importing at the top would cost start-up time that was measured
(tests/test_scale_startup.py, benchmarks/bench_startup.py) or would need an
optional dependency; its comment says which, with ``start-up`` or
``optional``, on the import's own line or on the comment lines directly above
its block of imports.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import masilc

SRC = Path(masilc.__file__).parent
REASON = re.compile(r"\bstart-up\b|\boptional\b")
IMPORT_LINE = re.compile(r"\s*(import |from \S+ import )")


def local_imports(tree: ast.AST):
    """Every import statement inside a function (nested functions included), once."""
    seen = set()
    for fn in ast.walk(tree):
        if isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
            for node in ast.walk(fn):
                if isinstance(node, (ast.Import, ast.ImportFrom)) and node.lineno not in seen:
                    seen.add(node.lineno)
                    yield node


def has_reason(lines: list[str], node: ast.stmt) -> bool:
    """A comment with the reason on the import's lines, or directly above its block of imports."""
    for i in range(node.lineno - 1, node.end_lineno):
        if "#" in lines[i] and REASON.search(lines[i].split("#", 1)[1]):
            return True
    i = node.lineno - 2
    while i >= 0 and IMPORT_LINE.match(lines[i]):
        i -= 1
    while i >= 0 and lines[i].lstrip().startswith("#"):
        if REASON.search(lines[i]):
            return True
        i -= 1
    return False


def unexplained(source: str) -> list[int]:
    """Lines of the function-local imports of ``source`` that say no reason."""
    lines = source.splitlines()
    return sorted(node.lineno for node in local_imports(ast.parse(source)) if not has_reason(lines, node))


def test_every_function_local_import_says_why():
    found = {}
    for path in sorted(SRC.rglob("*.py")):
        bad = unexplained(path.read_text())
        if bad:
            found[str(path.relative_to(SRC))] = bad
    assert found == {}


def test_the_scan_finds_an_import_without_a_reason():
    source = '''
import os


def light():
    import json   # start-up: measured

    # optional: the html extra
    import jinja2
    from plotly import io
    return json, jinja2, io


def dodged():
    """A cycle dodged, with a comment that gives no reason the rule accepts."""
    # the other module imports this one
    from masilc import cli

    def inner():
        import sys
        return sys
    return cli, inner
'''
    assert unexplained(source) == [17, 20]
