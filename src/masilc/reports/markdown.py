"""The prose of masilc's markdown reports (``report.md``) as report parts.

A small reader for the markdown masilc itself writes: headings, lists,
paragraphs, tables and inline code; everything else is escaped text.
"""

from __future__ import annotations

import re
from typing import Sequence

from masilc.reports.blocks import Part, esc, heading

__all__ = ["markdown_parts"]


def _md_cells(line: str) -> list[str]:
    """Cells of a markdown table row; ``\\|`` is a literal bar."""
    cells = re.split(r"(?<!\\)\|", line.strip())
    if cells and not cells[0].strip():
        cells = cells[1:]
    if cells and not cells[-1].strip():
        cells = cells[:-1]
    return [c.strip().replace("\\|", "|") for c in cells]


def markdown_parts(text: str, *, skip_sections: Sequence[str] = ("Figures",), skip_tables: int = 1) -> list[Part]:
    """The prose of a masilc markdown report as parts: headings, lists, paragraphs and tables.

    The first-level title and the first ``skip_tables`` tables are left out
    (the claims table is drawn from data by :func:`claims_table`); sections
    whose heading is in ``skip_sections`` are dropped.  Inline code in
    backticks becomes ``<code>``; everything else is escaped.
    """
    parts: list[Part] = []
    items: list[str] = []
    para: list[str] = []
    rows: list[str] = []
    skipping = False
    tables_seen = 0

    def inline(s: str) -> str:
        pieces = s.split("`")
        return "".join(f"<code>{esc(p)}</code>" if i % 2 else esc(p).replace("**", "") for i, p in enumerate(pieces))

    def flush():
        nonlocal tables_seen
        if items:
            parts.append(Part("<ul>" + "".join(f"<li>{inline(i)}</li>" for i in items) + "</ul>"))
            items.clear()
        if para:
            parts.append(Part(f"<p>{inline(' '.join(para))}</p>"))
            para.clear()
        if rows:
            tables_seen += 1
            if tables_seen > skip_tables:
                body = [r for r in rows[1:] if not re.fullmatch(r"[\s|:-]+", r)]
                html_rows = ["<thead><tr>" + "".join(f"<th>{inline(c)}</th>" for c in _md_cells(rows[0])) + "</tr></thead>"]
                html_rows += ["<tr>" + "".join(f"<td>{inline(c)}</td>" for c in _md_cells(r)) + "</tr>" for r in body]
                parts.append(Part('<div class="scroll"><table class="data">' + html_rows[0] + "<tbody>"
                                  + "".join(html_rows[1:]) + "</tbody></table></div>"))
            rows.clear()

    for line in text.splitlines():
        stripped = line.strip()
        if stripped.startswith("#"):
            flush()
            level = len(stripped) - len(stripped.lstrip("#"))
            title = stripped[level:].strip()
            skipping = title in skip_sections
            if level > 1 and not skipping:
                parts.append(heading(title, level))
            continue
        if skipping:
            continue
        if stripped.startswith("|"):
            if not rows:
                flush()
            rows.append(stripped)
            continue
        if rows:
            flush()
        if not stripped:
            flush()
        elif stripped.startswith("- "):
            if para:
                flush()
            items.append(stripped[2:])
        elif items:
            items[-1] += " " + stripped
        else:
            para.append(stripped)
    flush()
    return parts
