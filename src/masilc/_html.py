"""Small, escaped HTML tables for notebook display (``_repr_html_``) and short reprs.

Every value shown passes through :func:`html.escape`, so a scenario name or
a metadata string holding markup is shown as text, never run.
"""

from __future__ import annotations

import html
from typing import Iterable

__all__ = ["figure", "html_table"]


def figure(value) -> str:
    """A number as a reader writes it: 4 significant digits, ``-`` for None."""
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, int):
        return str(value)
    try:
        return f"{float(value):.4g}"
    except (TypeError, ValueError):
        return str(value)


def html_table(title: str, rows: Iterable[tuple[str, object]]) -> str:
    """A two-column table (name, value) under a bold title; every piece escaped.

    Parameters
    ----------
    title : str
    rows : iterable of (str, object)
        Values are shown with :func:`figure` unless they are strings.
    """
    body = "".join(
        f"<tr><th style=\"text-align:left;padding-right:1em\">{html.escape(str(k))}</th>"
        f"<td style=\"text-align:left\">{html.escape(v if isinstance(v, str) else figure(v))}</td></tr>"
        for k, v in rows)
    return f"<div><strong>{html.escape(title)}</strong><table>{body}</table></div>"
