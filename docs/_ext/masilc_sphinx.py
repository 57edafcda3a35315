"""Sphinx directives that generate pages of the masilc documentation from the code.

``.. masilc-api:: GROUP``
    An autodoc entry for every name in ``masilc.__all__`` defined in the
    subpackage GROUP (``masilc.system``, ..., ``other``), so a new public
    name is documented without editing the docs.
``.. masilc-api-summary::``
    One summary table per group (name and the first paragraph of its
    docstring), linking to those entries.
``.. masilc-laws::``
    A table of the learning laws registered in :mod:`masilc.laws`.
``.. masilc-scenario-reference::``
    The scenario file reference of :mod:`masilc.scenario_reference`, built
    from what the scenario parser accepts (the build fails when a key is
    not described).

Also: the ``mathml`` math renderer (``:math:`` and ``.. math::`` written
as MathML at build time by latex2mathml: the pages need no script and no
network), and :func:`figure_scraper`, which shows in the examples gallery
the matplotlib figures that masilc returns (they are not pyplot figures).
"""

from __future__ import annotations

import inspect
import re

from docutils import nodes
from docutils.statemachine import StringList
from sphinx.util.docutils import SphinxDirective

GROUPS = [
    ("masilc.system", "Agents, plants and graphs"),
    ("masilc.problem", "The problem: the learning task and its limits"),
    ("masilc.identification", "Identification"),
    ("masilc.laws", "Learning laws"),
    ("masilc.analysis", "Analysis before learning"),
    ("masilc.running", "Running: campaigns, histories"),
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


def _by_group() -> dict[str, list[str]]:
    import masilc

    by_group: dict[str, list[str]] = {}
    for name in public_names():
        by_group.setdefault(_group(getattr(masilc, name)), []).append(name)
    return by_group


def api_rst(group: str) -> list[str]:
    """Autodoc entries of the public names defined in ``group`` (a subpackage, or "other")."""
    import masilc

    lines: list[str] = []
    for name in _by_group().get(group, []):
        obj = getattr(masilc, name)
        if inspect.isclass(obj):
            lines += [f".. autoclass:: masilc.{name}", "   :members:", ""]
        elif callable(obj):
            lines += [f".. autofunction:: masilc.{name}", ""]
        else:
            lines += [f".. autodata:: masilc.{name}", "   :annotation:", ""]
    if group == "other":
        lines += [".. py:data:: masilc.__version__", "",
                  "   The version of masilc (a string); ``masilc --version`` prints it.", ""]
    return lines


def api_summary_rst() -> list[str]:
    """One summary table per group (name, first paragraph of its docstring), each under the group's
    title and a link to the page with the entries."""
    import masilc

    lines: list[str] = []
    groups = _by_group()
    groups["other"] = groups.get("other", []) + ["__version__"]
    for prefix, title in GROUPS + [("other", "Other")]:
        names = groups.get(prefix)
        if not names:
            continue
        page = "api/" + prefix.replace("masilc.", "")
        lines += [title, "-" * len(title), "", f"Entries: :doc:`{page}`.", "", ".. list-table::",
                  "   :widths: 30 70", ""]
        for name in names:
            doc = "The version of masilc (a string)." if name == "__version__" else \
                (inspect.getdoc(getattr(masilc, name)) or "").split("\n\n")[0].replace("\n", " ").strip()
            lines += [f"   * - :py:obj:`masilc.{name}`", f"     - {_escape_bars(doc)}"]
        lines.append("")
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
    required_arguments = 1

    def lines(self) -> list[str]:
        return api_rst(self.arguments[0])


class ApiSummaryDirective(_Generated):
    def lines(self) -> list[str]:
        return api_summary_rst()


def laws_rst() -> list[str]:
    """A table of the registered learning laws: kind, what identification they need, summary."""
    from masilc.laws.base import available_laws, law_class

    lines = [".. list-table::", "   :header-rows: 1", "   :widths: 15 12 25 48", "",
             "   * - kind", "     - needs", "     - class", "     - summary"]
    for kind in available_laws():
        cls = law_class(kind)
        doc = (inspect.getdoc(cls) or "").split("\n\n")[0].replace("\n", " ").strip()
        lines += [f"   * - ``{kind}``", f"     - {law_needs(cls)}", f"     - ``{cls.__module__}.{cls.__name__}``",
                  f"     - {_escape_bars(doc)}"]
    return lines + [""]


def law_needs(cls) -> str:
    """What identification a law class needs, in words: its ``needs``, or, for a wrapper whose
    ``needs`` is that of its base law, the base's (with the default base named)."""
    needs = inspect.getattr_static(cls, "needs")
    if not isinstance(needs, property):
        return f"``{needs}``"
    try:
        law = cls()
        return f"as its base law (default ``{law.base.name}``: ``{law.needs}``)"
    except Exception:  # a wrapper without a default base
        return "as its base law"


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


# -- math as MathML ---------------------------------------------------------------------------

def _mathml(latex: str, display: str) -> str:
    from latex2mathml.converter import convert

    return convert(latex.strip(), display=display)


def _visit_math(self, node) -> None:
    self.body.append(f'<span class="math">{_mathml(node.astext(), "inline")}</span>')
    raise nodes.SkipNode


def _visit_displaymath(self, node) -> None:
    if node.get("label"):
        self.body.append(f'<span class="eqno">({node["number"]})</span>')
    latex = node.astext() if node.get("nowrap") else "\n".join(
        part.strip() for part in node.astext().split("\n\n"))
    self.body.append(f'<div class="math">{_mathml(latex, "block")}</div>')
    raise nodes.SkipNode


# -- the gallery's figures ----------------------------------------------------------------------

def figure_scraper(block, block_vars, gallery_conf, **kwargs):
    """sphinx-gallery scraper: every matplotlib Figure bound in the example's namespace (also in a
    list, tuple or dict) and not shown yet is saved as one of the block's images."""
    from matplotlib.figure import Figure
    from sphinx_gallery.scrapers import figure_rst

    namespace = block_vars["example_globals"]
    shown = namespace.setdefault("__masilc_shown__", [])      # the figures themselves: ids can be reused
    found = []
    for value in list(namespace.values()):
        items = value.values() if isinstance(value, dict) else value if isinstance(value, (list, tuple)) else [value]
        for item in items:
            if isinstance(item, Figure) and not any(item is f for f in shown):
                shown.append(item)
                found.append(item)
    paths = []
    for fig, path in zip(found, block_vars["image_path_iterator"]):
        fig.savefig(path, dpi=96, bbox_inches="tight")
        paths.append(path)
    return figure_rst(paths, gallery_conf["src_dir"])


def setup(app):
    app.connect("autodoc-process-docstring", escape_docstring_bars, priority=400)
    app.add_html_math_renderer("mathml", inline_renderers=(_visit_math, None),
                               block_renderers=(_visit_displaymath, None))
    app.add_directive("masilc-api", ApiDirective)
    app.add_directive("masilc-api-summary", ApiSummaryDirective)
    app.add_directive("masilc-laws", LawsDirective)
    app.add_directive("masilc-scenario-reference", ScenarioReferenceDirective)
    return {"parallel_read_safe": True, "parallel_write_safe": True}
