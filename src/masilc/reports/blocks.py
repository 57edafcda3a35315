"""HTML building blocks of a report: escaped text, tables, lists, the verdict box.

Every block is a :class:`Part`, a fragment of the page's ``<body>`` that is
already escaped HTML.  User text (scenario names, metadata, law labels,
grid values) only ever enters a page through :func:`esc`, so the HTML a
page holds is the HTML masilc wrote.

Numbers are printed for reading (:func:`format_value`): floats with four
significant digits, large integers with thousands separators, booleans as
yes/no, mappings as ``key = value`` pairs, long lists summarised.
"""

from __future__ import annotations

import html
import math
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

from masilc._html import format_value

__all__ = ["Part", "esc", "format_value", "heading", "paragraph", "table", "claims_table", "bullets",
           "verdict_box", "contents", "section_id"]


@dataclass(frozen=True)
class Part:
    """One fragment of a report's ``<body>`` (already escaped HTML).

    Attributes
    ----------
    html : str
        The fragment.
    is_figure : bool
        True when the fragment holds a plotly figure (the page then loads plotly.js).
    anchor : str, optional
        The ``id`` of a heading, listed by :func:`contents`.
    title : str
        The heading's text, for the table of contents.
    level : int
        The heading's level.
    """

    html: str
    is_figure: bool = False
    anchor: str | None = None
    title: str = ""
    level: int = 0


def esc(text: Any) -> str:
    """``text`` as HTML text: ``&``, ``<``, ``>``, ``"`` and ``'`` escaped."""
    return html.escape(str(text), quote=True)


def section_id(text: str) -> str:
    """An ``id`` for a heading: letters, digits and ``-`` only."""
    out = "".join(c.lower() if c.isalnum() and c.isascii() else "-" for c in str(text))
    out = "-".join(p for p in out.split("-") if p)
    return "s-" + (out[:60] or "section")


def heading(text: str, level: int = 2, *, anchor: str | None = None) -> Part:
    """A section heading ``<h{level}>`` with an ``id`` (for the table of contents)."""
    level = min(max(int(level), 1), 6)
    anchor = anchor or section_id(text)
    return Part(f'<h{level} id="{esc(anchor)}">{esc(text)}</h{level}>', anchor=anchor, title=str(text), level=level)


def paragraph(text: str, *, css_class: str | None = None) -> Part:
    """A paragraph of plain text (escaped)."""
    cls = f' class="{esc(css_class)}"' if css_class else ""
    return Part(f"<p{cls}>{esc(text)}</p>")


def bullets(items: Sequence[Any], *, css_class: str | None = None) -> Part:
    """A ``<ul>`` of plain-text items (escaped)."""
    cls = f' class="{esc(css_class)}"' if css_class else ""
    return Part(f"<ul{cls}>" + "".join(f"<li>{esc(i)}</li>" for i in items) + "</ul>")


def table(rows: Sequence[Mapping[str, Any]], columns: Sequence[str] | None = None, *,
          caption: str | None = None, css_class: str = "data", row_classes: Sequence[str] | None = None) -> Part:
    """An HTML table, one row per mapping; ``columns`` defaults to the keys of the first row.

    Values are printed by :func:`format_value`; everything is escaped.  The
    table scrolls inside its own box on a narrow screen, never the page.
    ``row_classes`` gives each row a class (e.g. ``failed``).
    """
    cols = list(columns) if columns is not None else (list(rows[0]) if rows else [])
    out = [f'<div class="scroll"><table class="{esc(css_class)}">']
    if caption:
        out.append(f"<caption>{esc(caption)}</caption>")
    out.append("<thead><tr>" + "".join(f"<th>{esc(c)}</th>" for c in cols) + "</tr></thead><tbody>")
    for n, row in enumerate(rows):
        cls = f' class="{esc(row_classes[n])}"' if row_classes and row_classes[n] else ""
        out.append(f"<tr{cls}>" + "".join(f"<td>{esc(_cell(row.get(c, '')))}</td>" for c in cols) + "</tr>")
    out.append("</tbody></table></div>")
    return Part("".join(out))


def _cell(value: Any) -> str:
    if isinstance(value, str):
        return value
    if isinstance(value, float) and math.isfinite(value):
        return f"{value:.6g}"    # tables keep six digits: they are read against the JSON
    if isinstance(value, int) and not isinstance(value, bool):
        return str(value)
    return format_value(value)


def claims_table(claims: Sequence[Mapping[str, Any]], *, caption: str | None = None) -> Part:
    """Claims set beside the measured values: the ``claims`` of ``report.json``.

    Each claim has ``claim``, ``paper``, ``measured``, ``verdict`` and
    optionally ``note``; the verdict cell carries a class (``agrees`` or
    ``differs``) for colour.
    """
    out = ['<div class="scroll"><table class="claims">']
    if caption:
        out.append(f"<caption>{esc(caption)}</caption>")
    out.append("<thead><tr><th>claim</th><th>paper</th><th>measured</th><th>verdict</th><th>note</th></tr>"
               "</thead><tbody>")
    for c in claims:
        verdict = str(c.get("verdict", ""))
        cls = "agrees" if verdict == "agrees" else "differs"
        out.append(f'<tr><td>{esc(c.get("claim", ""))}</td><td>{esc(c.get("paper", ""))}</td>'
                   f'<td class="measured">{esc(c.get("measured", ""))}</td>'
                   f'<td class="verdict {cls}">{esc(verdict)}</td><td>{esc(c.get("note", ""))}</td></tr>')
    out.append("</tbody></table></div>")
    return Part("".join(out))


def verdict_box(headline: str, facts: Sequence[tuple[str, Any]], *, warnings: Sequence[str] = (),
                decisions: Sequence[str] = (), ok: bool | None = None) -> Part:
    """The box a page opens with: one headline, the key facts, the warnings.

    Parameters
    ----------
    headline : str
        One sentence: what happened (e.g. "converged to 3.9e-3 in 121 plant trials").
    facts : sequence of (str, object)
        (label, value) pairs shown as a definition list; values printed by :func:`format_value`
        (strings as they are).  Pairs whose value is None are left out.
    warnings : sequence of str
        Listed in the box, in red.
    decisions : sequence of str
        Decisions taken while running (supervision, law choice), listed after the facts.
    ok : bool, optional
        Colours the box: green (True), red (False) or neutral (None).
    """
    state = {True: "ok", False: "bad", None: "neutral"}[ok]
    out = [f'<section class="verdict {state}" id="verdict"><p class="headline">{esc(headline)}</p><dl>']
    for label, value in facts:
        if value is None or value == "":
            continue
        text = value if isinstance(value, str) else format_value(value)
        out.append(f"<dt>{esc(label)}</dt><dd>{esc(text)}</dd>")
    out.append("</dl>")
    if decisions:
        out.append('<p class="sub">Decisions</p>' + bullets(decisions, css_class="decisions").html)
    if warnings:
        out.append('<p class="sub">Warnings</p>' + bullets(warnings, css_class="warnings").html)
    out.append("</section>")
    return Part("".join(out))


def contents(parts: Sequence[Part], *, max_level: int = 3) -> Part:
    """A table of contents of the headings among ``parts`` (levels 2 to ``max_level``)."""
    items = [p for p in parts if p.anchor and 2 <= p.level <= max_level]
    out = ['<nav class="toc"><p class="sub">Contents</p><ul>']
    for p in items:
        out.append(f'<li class="l{p.level}"><a href="#{esc(p.anchor)}">{esc(p.title)}</a></li>')
    out.append("</ul></nav>")
    return Part("".join(out))
