"""Self-contained interactive HTML reports (``report.html``), drawn with plotly.

One page per command, each leading with the result (the verdict), then
the figures, then the settings:

==========================  ============================================
:mod:`.blocks`              escaped HTML building blocks, the verdict box
:mod:`.figures`             the plotly figures (user text escaped)
:mod:`.page`                the page shell, its Content-Security-Policy,
                            plotly.js inlined or beside the page
:mod:`.markdown`            masilc's markdown reports as parts
:mod:`.run_page`            ``masilc run``
:mod:`.compare_page`        ``masilc compare`` and comparisons of runs
:mod:`.robustness_page`     ``masilc robustness``
:mod:`.sweep_page`          ``masilc sweep``
:mod:`.reproduce_page`      ``masilc reproduce``
==========================  ============================================

plotly and jinja2 are optional dependencies (``pip install 'masilc[html]'``);
without them :func:`html_available` is False and the commands skip the page.

Building a report
-----------------
A report is a title and a list of *parts*, each an HTML fragment
(:class:`Part`):

>>> from masilc.reports import heading, paragraph, table, render_page
>>> parts = [heading("Results"), paragraph("Two runs."),
...          table([{"run": "a", "final max |e|": 0.01}, {"run": "b", "final max |e|": 0.02}])]
>>> page = render_page("my study", parts, plotlyjs=None)
>>> "<td>0.01</td>" in page and "Content-Security-Policy" in page
True
"""

from __future__ import annotations

from masilc.reports.blocks import (Part, bullets, claims_table, contents, esc, format_value, heading, paragraph,
                                   table, verdict_box)
from masilc.reports.compare_page import COMPARE_COLUMNS, write_compare_report, write_comparison_report
from masilc.reports.figures import (MAX_AGENT_TRACES, MAX_OUTPUT_ITERATIONS, analysis_figure, comparison_figure,
                                    curves_figure, error_figure, outputs_figure, plot_text, signal_figure)
from masilc.reports.markdown import markdown_parts
from masilc.reports.page import PLOTLYJS_FILE, PLOTLYJS_MODES, figure, render_page, write_page
from masilc.reports.reproduce_page import write_reproduce_report
from masilc.reports.robustness_page import ROBUSTNESS_COLUMNS, write_robustness_report
from masilc.reports.run_page import run_parts, write_run_report
from masilc.reports.sweep_page import write_sweep_report

__all__ = [
    "Part", "html_available", "esc", "format_value", "heading", "paragraph", "bullets", "table", "claims_table",
    "contents", "verdict_box", "figure", "render_page", "write_page", "PLOTLYJS_MODES", "PLOTLYJS_FILE",
    "plot_text", "error_figure", "signal_figure", "outputs_figure", "analysis_figure", "comparison_figure",
    "curves_figure", "MAX_AGENT_TRACES", "MAX_OUTPUT_ITERATIONS", "markdown_parts", "run_parts", "write_run_report",
    "COMPARE_COLUMNS", "write_compare_report", "write_comparison_report", "ROBUSTNESS_COLUMNS",
    "write_robustness_report", "write_sweep_report", "write_reproduce_report",
]


def html_available() -> bool:
    """Whether plotly and jinja2 (the ``html`` extra) are installed."""
    try:
        # optional: the html extra
        import jinja2  # noqa: F401
        import plotly  # noqa: F401
    except ImportError:
        return False
    return True
