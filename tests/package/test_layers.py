"""The layer stack of the package (README, Layout): every import runs downward, no private name crosses a module.

The imports are read from the source with :mod:`ast` (module level and
function level alike), so a cycle dodged by a function-local import still
counts.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

import masilc

SRC = Path(masilc.__file__).parent

#: The layers from the ground up; a module may import its own layer or one below.
LAYERS = [
    ("ground", ("errors", "_validation", "_io", "_locks", "_threads", "_text", "_lazy", "_version", "_batched", "_csr",
                "_deferred", "_cputime", "_html", "formula", "numerics", "plotting")),
    ("system", ("system",)),
    ("problem", ("problem",)),
    ("identification", ("identification",)),
    ("analysis", ("analysis",)),
    ("laws", ("laws",)),
    ("tuning", ("tuning",)),
    ("running", ("running",)),
    ("scenario", ("scenario", "scenario_faults", "scenario_reference")),
    ("experiment", ("experiment",)),
    ("apps", ("cli", "study", "compare", "robustness", "reproduce", "beyond", "beyond_nonlinear", "results", "report_html",
              "reports", "deploy", "notebook", "__main__")),
]
LEVEL = {top: i for i, (_, tops) in enumerate(LAYERS) for top in tops}


def module_name(path: Path) -> str:
    rel = path.relative_to(SRC.parent).with_suffix("")
    parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
    return ".".join(parts)


def modules() -> dict[str, Path]:
    return {module_name(p): p for p in sorted(SRC.rglob("*.py"))}


def imports(path: Path, name: str):
    """``(line, imported module, imported names)`` of every import in the file (relative ones resolved)."""
    tree = ast.parse(path.read_text(), str(path))
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield node.lineno, alias.name, ()
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*anchor, base] if base else anchor)
            yield node.lineno, base, tuple(a.name for a in node.names)


def layer_of(module: str) -> int | None:
    parts = module.split(".")
    if parts[0] != "masilc" or len(parts) < 2:
        return None
    return LEVEL.get(parts[1])


def _is_type_checking_only(path: Path) -> set[int]:
    """Lines of imports under ``if TYPE_CHECKING:`` (annotations only, never run)."""
    tree = ast.parse(path.read_text(), str(path))
    lines = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and isinstance(node.test, ast.Name) and node.test.id == "TYPE_CHECKING":
            for sub in ast.walk(node):
                if isinstance(sub, (ast.Import, ast.ImportFrom)):
                    lines.add(sub.lineno)
    return lines


def test_every_module_has_a_layer():
    missing = [name for name in modules() if name != "masilc" and layer_of(name) is None]
    assert missing == []


def upward_imports() -> list[str]:
    found = []
    for name, path in modules().items():
        if name == "masilc":       # the package's face: its names are imported on first use
            continue
        own = layer_of(name)
        skip = _is_type_checking_only(path)
        for line, target, _ in imports(path, name):
            level = layer_of(target)
            if line not in skip and level is not None and level > own:
                found.append(f"{name}:{line} imports {target} ({LAYERS[own][0]} -> {LAYERS[level][0]})")
    return found


def test_imports_run_downward():
    assert upward_imports() == []


def test_no_private_name_crosses_a_module():
    found = []
    for name, path in modules().items():
        for line, target, names in imports(path, name):
            if not target.startswith("masilc") or target == name:
                continue
            package = name if path.name == "__init__.py" else name.rpartition(".")[0]
            # a private submodule (system._kernel) serves the modules of its own package
            private = [n for n in names if n.startswith("_") and not n.startswith("__")
                       and not (target == package and f"{target}.{n}" in modules())]
            if private:
                found.append(f"{name}:{line} imports {', '.join(private)} from {target}")
    assert found == []


def _own_private_names(tree: ast.AST) -> set[str]:
    """Private names a module defines: functions, classes, attributes it assigns (``self._x = ...``,
    ``__slots__``, ``object.__setattr__(self, "_x", ...)``)."""
    own = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            own.add(node.name)
        elif isinstance(node, ast.Attribute) and isinstance(node.ctx, ast.Store):
            own.add(node.attr)
        elif isinstance(node, ast.Name) and isinstance(node.ctx, ast.Store):
            own.add(node.id)
        elif isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            own.add(node.target.id)
        elif isinstance(node, ast.Constant) and isinstance(node.value, str):   # __slots__, object.__setattr__
            own.add(node.value)
    return {n for n in own if n.startswith("_")}


#: Private-looking names of the standard library that are documented for use.
DOCUMENTED = {"_exit", "_asdict", "_replace", "_fields", "_make"}


def private_attribute_reads() -> list[str]:
    """``obj._name`` where ``_name`` is none of the module's own private names."""
    found = []
    for name, path in modules().items():
        tree = ast.parse(path.read_text(), str(path))
        own = _own_private_names(tree) | DOCUMENTED
        for node in ast.walk(tree):
            if (isinstance(node, ast.Attribute) and node.attr.startswith("_") and not node.attr.startswith("__")
                    and node.attr not in own):
                found.append(f"{name}:{node.lineno} reads {ast.unparse(node)}")
    return found


def test_no_private_attribute_of_another_module_is_read():
    assert private_attribute_reads() == []


def test_the_scan_sees_an_upward_and_a_private_import(tmp_path, monkeypatch):
    """The checks above can fail: a fake module of the system layer that imports laws and a private name."""
    fake = SRC / "system" / "bad.py"
    source = ("from masilc.laws.base import _REGISTRY\n\ndef f(net):\n    from masilc.running import runner\n"
              "    return net._rows\n")
    monkeypatch.setattr(Path, "read_text", lambda self, *a, **k: source if self == fake else _read(self))
    monkeypatch.setattr(Path, "rglob", lambda self, pattern: iter([fake]) if self == SRC else _rglob(self, pattern))
    assert upward_imports() == ["masilc.system.bad:1 imports masilc.laws.base (system -> laws)",
                                "masilc.system.bad:4 imports masilc.running (system -> running)"]
    with pytest.raises(AssertionError):
        test_no_private_name_crosses_a_module()
    assert private_attribute_reads() == ["masilc.system.bad:5 reads net._rows"]


_read = Path.read_text
_rglob = Path.rglob


#: Pairs that must never import each other downward either: a law is analysed, it does not analyse.
NEVER = [("laws", "analysis"), ("laws", "tuning"), ("identification", "laws"), ("analysis", "tuning")]


@pytest.mark.parametrize("lower, upper", NEVER)
def test_layer_pairs_that_never_import(lower, upper):
    found = []
    for name, path in modules().items():
        if name.split(".")[1:2] != [lower]:
            continue
        skip = _is_type_checking_only(path)
        for line, target, _ in imports(path, name):
            if line not in skip and target.split(".")[1:2] == [upper]:
                found.append(f"{name}:{line} imports {target}")
    assert found == []
