"""Sphinx directives that generate pages of the masilc documentation from the code.

``.. masilc-api::``
    An autodoc entry for every name in ``masilc.__all__``, grouped by the
    subpackage that defines it, so a new public name is documented without
    editing the docs.
``.. masilc-laws::``
    A table of the learning laws registered in :mod:`masilc.laws`.
``.. masilc-scenario-reference::``
    The scenario file reference of :mod:`masilc.scenario_reference`, built
    from what the scenario parser accepts (the build fails when a key is
    not described).
"""

from __future__ import annotations

import inspect
import re

from docutils import nodes
from docutils.statemachine import StringList
from sphinx.util.docutils import SphinxDirective

GROUPS = [
    ("masilc.system", "Agents, plants and graphs"),
    ("masilc.identification", "Identification"),
    ("masilc.laws", "Learning laws"),
    ("masilc.analysis", "Analysis before learning"),
    ("masilc.running", "Running: problems, campaigns, histories"),
    ("masilc.errors", "Errors and warnings"),
]


def public_names() -> list[str]:
    import masilc

    return [n for n in masilc.__all__ if not n.startswith("__")]


def _group(obj) -> str:
    module = getattr(obj, "__module__", None) or ""
    for prefix, _ in GROUPS:
        if module == prefix or module.startswith(prefix + "."):
            return prefix
    return "other"


def api_rst() -> list[str]:
    import masilc

    by_group: dict[str, list[str]] = {}
    for name in public_names():
        by_group.setdefault(_group(getattr(masilc, name)), []).append(name)
    lines: list[str] = []
    for prefix, title in GROUPS + [("other", "Other")]:
        names = by_group.get(prefix)
        if not names:
            continue
        lines += [title, "-" * len(title), ""]
        for name in names:
            obj = getattr(masilc, name)
            if inspect.isclass(obj):
                lines += [f".. autoclass:: masilc.{name}", "   :members:", ""]
            elif callable(obj):
                lines += [f".. autofunction:: masilc.{name}", ""]
            else:
                lines += [f".. autodata:: masilc.{name}", "   :annotation:", ""]
    lines += ["Version", "-------", "", ".. py:data:: masilc.__version__", "",
              "   The version of masilc (a string); ``masilc --version`` prints it.", ""]
    return lines


class _Generated(SphinxDirective):
    has_content = False

    def lines(self) -> list[str]:  # pragma: no cover - overridden
        raise NotImplementedError

    def run(self) -> list[nodes.Node]:
        container = nodes.section()
        container.document = self.state.document
        self.state.nested_parse(StringList(self.lines(), source=f"<{self.name}>"), self.content_offset, container,
                                match_titles=True)
        return container.children


class ApiDirective(_Generated):
    def lines(self) -> list[str]:
        return api_rst()


def laws_rst() -> list[str]:
    """A table of the registered learning laws: kind, what identification they need, summary."""
    from masilc.laws.base import available_laws, law_class

    lines = [".. list-table::", "   :header-rows: 1", "   :widths: 15 12 25 48", "",
             "   * - kind", "     - needs", "     - class", "     - summary"]
    for kind in available_laws():
        cls = law_class(kind)
        doc = (inspect.getdoc(cls) or "").split("\n\n")[0].replace("\n", " ").strip()
        lines += [f"   * - ``{kind}``", f"     - ``{cls.needs}``", f"     - ``{cls.__module__}.{cls.__name__}``",
                  f"     - {_escape_bars(doc)}"]
    return lines + [""]


class LawsDirective(_Generated):
    def lines(self) -> list[str]:
        return laws_rst()


class ScenarioReferenceDirective(_Generated):
    def lines(self) -> list[str]:
        from masilc.scenario_reference import reference_rst

        return reference_rst().splitlines()


def _escape_bars(line: str) -> str:
    """``|x|`` means an absolute value or a norm in masilc's docstrings, not a substitution."""
    pieces = line.split("``")
    return "``".join(p if i % 2 else re.sub(r"(?<!\\)\|", r"\\|", p) for i, p in enumerate(pieces))


def escape_docstring_bars(app, what, name, obj, options, lines: list[str]) -> None:
    """Escape ``|`` outside literals, doctests and literal blocks of every docstring."""
    literal_indent = None
    for i, line in enumerate(lines):
        stripped = line.lstrip()
        indent = len(line) - len(stripped)
        if literal_indent is not None:
            if stripped and indent <= literal_indent:
                literal_indent = None
            else:
                continue
        if stripped.startswith((">>>", "...")):
            continue
        lines[i] = _escape_bars(line)
        if stripped.endswith("::"):
            literal_indent = indent


def setup(app):
    app.connect("autodoc-process-docstring", escape_docstring_bars, priority=400)
    app.add_directive("masilc-api", ApiDirective)
    app.add_directive("masilc-laws", LawsDirective)
    app.add_directive("masilc-scenario-reference", ScenarioReferenceDirective)
    return {"parallel_read_safe": True, "parallel_write_safe": True}
