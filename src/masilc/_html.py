"""Small, escaped HTML tables for notebook display (``_repr_html_``) and short reprs.

Every value shown passes through :func:`html.escape`, so a scenario name or
a metadata string holding markup is shown as text, never run.
"""

from __future__ import annotations

import html
import math
import re
from typing import Iterable, Mapping

__all__ = ["format_value", "html_table"]


def format_value(value: object) -> str:
    """A value as a reader wants it printed (plain text, not yet escaped).

    >>> format_value(0.123456789), format_value(8100), format_value(True), format_value(None)
    ('0.1235', '8,100', 'yes', '—')
    >>> format_value({"rho": [0.94, 0.94], "norm": 1e-12})
    'rho = 0.94, 0.94; norm = 1e-12'
    """
    if value is None:
        return "—"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, int):
        return f"{value:,}" if abs(value) >= 1000 else str(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            return str(value)
        return re.sub(r"e\+?(-?)0*(\d)", r"e\1\2", f"{value:.4g}")
    if isinstance(value, Mapping):
        return "; ".join(f"{k} = {_nested(v)}" for k, v in value.items()) or "—"
    if isinstance(value, (list, tuple)):
        flat = list(value)
        if not flat:
            return "—"
        if len(flat) > 3 and all(not isinstance(v, (list, tuple, Mapping)) and v == flat[0] for v in flat):
            return f"{format_value(flat[0])} (all {len(flat)})"
        if len(flat) > 8:
            return (", ".join(format_value(v) for v in flat[:3]) + f", … ({len(flat)} values) …, "
                    + format_value(flat[-1]))
        return ", ".join(format_value(v) for v in flat)
    return str(value)


def _nested(value: object) -> str:
    """A value inside a mapping: a nested mapping of one ``kind`` is its kind, others in parentheses."""
    if isinstance(value, Mapping):
        if set(value) == {"kind"}:
            return str(value["kind"])
        return "(" + ", ".join(f"{k} = {_nested(v)}" for k, v in value.items()) + ")"
    return format_value(value)


def html_table(title: str, rows: Iterable[tuple[str, object]]) -> str:
    """A two-column table (name, value) under a bold title; every piece escaped.

    Parameters
    ----------
    title : str
    rows : iterable of (str, object)
        Values are shown with :func:`format_value` unless they are strings.
    """
    body = "".join(
        f"<tr><th style=\"text-align:left;padding-right:1em\">{html.escape(str(k))}</th>"
        f"<td style=\"text-align:left\">{html.escape(v if isinstance(v, str) else format_value(v))}</td></tr>"
        for k, v in rows)
    return f"<div><strong>{html.escape(title)}</strong><table>{body}</table></div>"
