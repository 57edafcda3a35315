"""The names of :mod:`masilc.reports` under their earlier module (kept for existing code).

New code imports from :mod:`masilc.reports`.

>>> from masilc.report_html import heading, paragraph, table, render_report
>>> page = render_report("my study", [heading("Results"), table([{"run": "a", "final max |e|": 0.01}])],
...                      include_plotlyjs=False)
>>> "<td>0.01</td>" in page
True
"""

from __future__ import annotations

from pathlib import Path
from typing import Iterable

from masilc.reports import (COMPARE_COLUMNS, MAX_AGENT_TRACES, MAX_OUTPUT_ITERATIONS, ROBUSTNESS_COLUMNS, Part,
                            analysis_figure, claims_table, comparison_figure, curves_figure, error_figure, figure,
                            heading, html_available, markdown_parts, outputs_figure, paragraph, render_page,
                            run_parts, table, write_compare_report, write_comparison_report, write_page,
                            write_reproduce_report, write_robustness_report, write_run_report)

__all__ = [
    "Part", "html_available", "heading", "paragraph", "table", "claims_table", "figure",
    "error_figure", "outputs_figure", "analysis_figure", "run_parts", "render_report", "write_report",
    "write_run_report", "write_reproduce_report", "comparison_figure", "write_comparison_report",
    "curves_figure", "write_compare_report", "COMPARE_COLUMNS", "write_robustness_report", "ROBUSTNESS_COLUMNS",
    "markdown_parts", "MAX_AGENT_TRACES", "MAX_OUTPUT_ITERATIONS",
]


def render_report(title: str, parts: Iterable[Part], *, include_plotlyjs: bool = True) -> str:
    """:func:`masilc.reports.render_page` with plotly.js inlined (or left out)."""
    return render_page(title, parts, plotlyjs="inline" if include_plotlyjs else None)


def write_report(path, title: str, parts: Iterable[Part]) -> Path:
    """:func:`masilc.reports.write_page` with plotly.js inlined."""
    return write_page(path, title, parts)
