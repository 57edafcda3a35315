"""An identified model is read through its attributes, never probed (README, Layout).

Every model type of :mod:`masilc.identification.model` (IdentificationResult,
DesignResult, NoIdentification) has the same attributes, so code that holds
a model reads ``model.delta``; a ``getattr(model, "delta", None)`` would hide
a model type that lacks one.  The scan reads src/masilc with :mod:`ast` and
refuses ``getattr``/``hasattr`` on a name that holds a model.
"""

from __future__ import annotations

import ast
import dataclasses
from pathlib import Path

import masilc
from masilc.identification.model import DesignResult, IdentificationResult, NoIdentification

SRC = Path(masilc.__file__).parent
#: The names masilc gives an identified model.
MODEL_NAMES = {"model", "identification", "ident", "identified", "base_model", "refined"}


def probes(source: str) -> list[int]:
    """Lines of ``getattr``/``hasattr`` calls on a name (or attribute) that holds a model."""
    found = []
    for node in ast.walk(ast.parse(source)):
        if (isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id in ("getattr", "hasattr")
                and node.args):
            target = node.args[0]
            name = target.id if isinstance(target, ast.Name) else target.attr if isinstance(target, ast.Attribute) else None
            if name in MODEL_NAMES:
                found.append(node.lineno)
    return found


def test_no_getattr_probe_on_a_model():
    found = {str(p.relative_to(SRC)): probes(p.read_text()) for p in sorted(SRC.rglob("*.py"))}
    assert {k: v for k, v in found.items() if v} == {}


def test_every_model_type_has_the_attributes_read():
    names = {f.name for f in dataclasses.fields(IdentificationResult)}
    for cls in (DesignResult, NoIdentification):
        assert names <= {f.name for f in dataclasses.fields(cls)} | {"estimator"}, cls


def test_the_scan_finds_a_probe():
    source = ("def f(model, self):\n"
              "    a = model.delta\n"
              "    b = getattr(model, 'delta', None)\n"
              "    c = hasattr(self.identification, 'lifted')\n"
              "    return getattr(self, 'name', None)\n")
    assert probes(source) == [3, 4]
