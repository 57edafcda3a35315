"""Self-contained interactive HTML reports (``report.html``), drawn with plotly.

A report is one HTML file that works offline with nothing beside it: the
plotly.js library is inlined once per file (in ``<head>``), and every
figure is a ``<div>`` with its data as JSON and one ``Plotly.newPlot``
call.  Tables (settings, analysis, claims against measurements) are plain
HTML.  The PNG figures of :mod:`masilc.plotting` are still written for
papers; this report is for reading on screen and sending to a colleague.

plotly is an optional dependency (``pip install 'masilc[html]'``); without
it :func:`html_available` is False and callers skip the report.

Building a report
-----------------
A report is a title and a list of *parts*, each an HTML fragment
(:class:`Part`).  The helpers below make the parts masilc uses;
``compare``-like commands can mix them with their own tables and figures:

>>> from masilc.report_html import heading, paragraph, table, render_report
>>> parts = [heading("Results"), paragraph("Two runs."),
...          table([{"run": "a", "final max |e|": 0.01}, {"run": "b", "final max |e|": 0.02}])]
>>> page = render_report("my study", parts, include_plotlyjs=False)
>>> "<td>0.01</td>" in page
True
"""

from __future__ import annotations

import html
import json
import re
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from masilc._io import atomic_write

__all__ = [
    "Part", "html_available", "heading", "paragraph", "table", "claims_table", "figure",
    "error_figure", "outputs_figure", "analysis_figure", "run_parts", "render_report", "write_report",
    "write_run_report", "write_reproduce_report", "comparison_figure", "write_comparison_report",
    "curves_figure", "write_compare_report", "COMPARE_COLUMNS", "write_robustness_report", "ROBUSTNESS_COLUMNS", "markdown_parts", "MAX_AGENT_TRACES", "MAX_OUTPUT_ITERATIONS",
]

#: Up to this many agents every agent gets its own trace; above it the
#: figures show the spread over agents (min-max band, median, worst agent).
MAX_AGENT_TRACES = 10

#: At most this many iterations are offered by the outputs slider
#: (evenly spaced, always with the first and the last).
MAX_OUTPUT_ITERATIONS = 41


@dataclass(frozen=True)
class Part:
    """One fragment of a report's ``<body>`` (already escaped HTML)."""

    html: str
    #: True when the fragment draws a plotly figure.
    is_figure: bool = False


def html_available() -> bool:
    """Whether plotly (the ``html`` extra) is installed."""
    try:
        import plotly  # noqa: F401
    except ImportError:
        return False
    return True


def _esc(text: Any) -> str:
    return html.escape(str(text), quote=True)


def _cell(value: Any) -> str:
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return f"{value:.6g}" if math.isfinite(value) else str(value)
    if isinstance(value, (list, tuple)):
        flat = list(value)
        if len(flat) > 3 and all(not isinstance(v, (list, tuple)) and v == flat[0] for v in flat):
            return f"{_cell(flat[0])} (all {len(flat)})"
        if len(flat) > 12:
            return ", ".join(_cell(v) for v in flat[:5]) + f", ... ({len(flat)} values), " + _cell(flat[-1])
        return ", ".join(_cell(v) for v in flat)
    return str(value)


def heading(text: str, level: int = 2) -> Part:
    """A section heading ``<h{level}>``."""
    level = min(max(int(level), 1), 6)
    return Part(f"<h{level}>{_esc(text)}</h{level}>")


def paragraph(text: str) -> Part:
    """A paragraph of plain text (escaped)."""
    return Part(f"<p>{_esc(text)}</p>")


def table(rows: Sequence[Mapping[str, Any]], columns: Sequence[str] | None = None, *,
          caption: str | None = None, css_class: str = "data") -> Part:
    """An HTML table, one row per mapping; ``columns`` defaults to the keys of the first row.

    Floats are shown with 6 significant digits, booleans as yes/no, lists
    joined with commas; everything is escaped.
    """
    cols = list(columns) if columns is not None else (list(rows[0]) if rows else [])
    out = [f'<table class="{_esc(css_class)}">']
    if caption:
        out.append(f"<caption>{_esc(caption)}</caption>")
    out.append("<thead><tr>" + "".join(f"<th>{_esc(c)}</th>" for c in cols) + "</tr></thead><tbody>")
    for row in rows:
        out.append("<tr>" + "".join(f"<td>{_esc(_cell(row.get(c, '')))}</td>" for c in cols) + "</tr>")
    out.append("</tbody></table>")
    return Part("".join(out))


def claims_table(claims: Sequence[Mapping[str, Any]], *, caption: str | None = None) -> Part:
    """Claims set beside the measured values: the ``claims`` of ``report.json``.

    Each claim has ``claim``, ``paper``, ``measured``, ``verdict`` and
    optionally ``note``; the verdict cell carries a class (``agrees`` or
    ``differs``) for colour.
    """
    out = ['<table class="claims">']
    if caption:
        out.append(f"<caption>{_esc(caption)}</caption>")
    out.append("<thead><tr><th>claim</th><th>paper</th><th>measured</th><th>verdict</th><th>note</th></tr>"
               "</thead><tbody>")
    for c in claims:
        verdict = str(c.get("verdict", ""))
        cls = "agrees" if verdict == "agrees" else "differs"
        out.append(f'<tr><td>{_esc(c.get("claim", ""))}</td><td>{_esc(c.get("paper", ""))}</td>'
                   f'<td class="measured">{_esc(c.get("measured", ""))}</td>'
                   f'<td class="verdict {cls}">{_esc(verdict)}</td><td>{_esc(c.get("note", ""))}</td></tr>')
    out.append("</tbody></table>")
    return Part("".join(out))


_counter = iter(range(1, 1 << 62))


def figure(fig, *, caption: str | None = None) -> Part:
    """A plotly figure as a ``<div>`` drawn by ``Plotly.newPlot`` (no JavaScript library inlined)."""
    import plotly.io as pio

    div_id = f"fig{next(_counter)}"
    body = pio.to_html(fig, full_html=False, include_plotlyjs=False, div_id=div_id, auto_play=False,
                       config={"displaylogo": False, "responsive": True})
    cap = f'<p class="caption">{_esc(caption)}</p>' if caption else ""
    return Part(f'<div class="figure">{body}{cap}</div>', is_figure=True)


def _agent(j: int) -> str:
    return f"Agent {j + 1}"


def _spread_traces(go, x, values, label: str, color: str, hover: str):
    """values (M, len(x)) -> min-max band, median and the worst agent."""
    worst = int(np.argmax(np.abs(values).max(axis=1)))
    lo, hi = _compact(values.min(axis=0)), _compact(values.max(axis=0))
    return [
        go.Scatter(x=x, y=hi, mode="lines", line={"width": 0, "color": color}, showlegend=False,
                   hoverinfo="skip", legendgroup=label),
        go.Scatter(x=x, y=lo, mode="lines", line={"width": 0, "color": color}, fill="tonexty",
                   name=f"{label}: min-max over {values.shape[0]} agents", legendgroup=label,
                   hovertemplate=hover + " (min over agents)<extra></extra>"),
        go.Scatter(x=x, y=_compact(np.median(values, axis=0)), mode="lines", line={"color": color},
                   name=f"{label}: median", hovertemplate=hover + " (median)<extra></extra>"),
        go.Scatter(x=x, y=_compact(values[worst]), mode="lines", line={"color": color, "dash": "dot"},
                   name=f"{label}: worst, {_agent(worst)}", hovertemplate=hover + f" ({_agent(worst)})<extra></extra>"),
    ]


_BAND = "rgba(31, 119, 180, 0.3)"


def _compact(values) -> np.ndarray:
    """Plotted values as float32 (7 digits, half the bytes in the page) unless that would overflow."""
    arr = np.asarray(values, dtype=float)
    finite = arr[np.isfinite(arr)]
    if finite.size and np.abs(finite).max() >= 1e38:
        return arr
    return arr.astype(np.float32)


def _positive(values: np.ndarray) -> np.ndarray:
    """Values for a log axis: zeros become NaN so plotly leaves a gap instead of failing."""
    out = np.asarray(values, dtype=float).copy()
    out[out <= 0] = np.nan
    return _compact(out)


def error_figure(history, *, title: str = "Tracking error per iteration"):
    """max_t |e_{j,k}(t)| against k, one trace per agent, log scale, with hover and zoom.

    Noise-free errors, when the plant gives them and they differ, are dashed.
    For more than :data:`MAX_AGENT_TRACES` agents: the spread over agents.
    """
    import plotly.graph_objects as go

    em = history.error_max
    k = np.arange(em.shape[0], dtype=np.int32)
    true = history.true_error_max
    show_true = true is not None and not np.array_equal(true, em)
    fig = go.Figure()
    M = em.shape[1]
    hover = "k = %{x}<br>max|e| = %{y:.4g}"
    if M > MAX_AGENT_TRACES:
        for tr in _spread_traces(go, k, _positive(em.T), "measured", _BAND, hover):
            fig.add_trace(tr)
        if show_true:
            fig.add_trace(go.Scatter(x=k, y=_positive(true.max(axis=1)), mode="lines", name="noise-free, worst agent",
                                     line={"dash": "dash", "color": "black"}, hovertemplate=hover + "<extra></extra>"))
    else:
        for j in range(M):
            fig.add_trace(go.Scatter(x=k, y=_positive(em[:, j]), mode="lines+markers", name=_agent(j),
                                     legendgroup=str(j), marker={"size": 4},
                                     hovertemplate=f"{_agent(j)}<br>" + hover + "<extra></extra>"))
            if show_true:
                fig.add_trace(go.Scatter(x=k, y=_positive(true[:, j]), mode="lines", name=f"{_agent(j)}, noise-free",
                                         legendgroup=str(j), line={"dash": "dash"},
                                         hovertemplate=f"{_agent(j)} noise-free<br>" + hover + "<extra></extra>"))
    fig.update_layout(title=title, xaxis_title="iteration k", yaxis_title="max_t |e_{j,k}(t)|",
                      yaxis_type="log", hovermode="closest", template="plotly_white", height=420)
    return fig


def _chosen_iterations(K: int, limit: int = MAX_OUTPUT_ITERATIONS) -> list[int]:
    if K + 1 <= limit:
        return list(range(K + 1))
    return sorted({int(round(v)) for v in np.linspace(0, K, limit)})


def outputs_figure(history, iterations: Sequence[int] | None = None, *, title: str = "Outputs against y_d"):
    """Measured outputs of every agent against y_d, one iteration at a time, chosen with a slider.

    ``iterations`` defaults to all of them (at most
    :data:`MAX_OUTPUT_ITERATIONS`, evenly spaced).  For more than
    :data:`MAX_AGENT_TRACES` agents each iteration shows the spread over agents.
    """
    import plotly.graph_objects as go

    y = history.outputs
    kept = [int(k) for k in getattr(history, "kept_iterations", range(y.shape[0]))]  # a keep policy may hold fewer
    pos = {k: i for i, k in enumerate(kept)}
    if iterations is None:
        ks = [kept[i] for i in _chosen_iterations(len(kept) - 1)]
    else:
        ks = sorted({int(k) for k in iterations if int(k) in pos})
    if not ks:
        ks = [kept[-1]]
    N = history.reference.shape[0]
    t = np.arange(1, N + 1, dtype=np.int32)
    M = y.shape[1]
    reference = go.Scatter(x=t, y=_compact(history.reference), mode="lines", name="leader y_d",
                           line={"color": "black", "width": 3},
                           hovertemplate="t = %{x}<br>y_d = %{y:.4g}<extra></extra>")

    def traces_at(k: int) -> list:
        hover = f"k = {k}, t = %{{x}}<br>y = %{{y:.4g}}"
        if M > MAX_AGENT_TRACES:
            return _spread_traces(go, t, _compact(y[pos[k]]), "outputs", _BAND, hover)
        return [go.Scatter(x0=1, dx=1, y=_compact(y[pos[k], j]), mode="lines", name=_agent(j),
                           line={"dash": "dash", "color": _PALETTE[j % len(_PALETTE)]},
                           hovertemplate=f"{_agent(j)}, " + hover + "<extra></extra>") for j in range(M)]

    # Only the shown iteration is plotted at load; the others are animation frames, drawn when chosen.
    last = ks[-1]
    shown = traces_at(last)
    indices = list(range(1, 1 + len(shown)))
    frames = [go.Frame(name=str(k), data=traces_at(k), traces=indices,
                       layout={"title": {"text": f"{title}, iteration {k}"}, "yaxis": {"autorange": True}})
              for k in ks]
    steps = [{"method": "animate", "label": str(k),
              "args": [[str(k)], {"mode": "immediate", "frame": {"duration": 0, "redraw": True},
                                  "transition": {"duration": 0}}]} for k in ks]
    fig = go.Figure(data=[reference, *shown], frames=frames)
    fig.update_layout(title=f"{title}, iteration {last}", xaxis_title="t", yaxis_title="y",
                      template="plotly_white", height=460, hovermode="closest",
                      sliders=[{"active": len(ks) - 1, "currentvalue": {"prefix": "iteration k = "}, "steps": steps,
                                "pad": {"t": 40}}])
    return fig


_PALETTE = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f",
            "#bcbd22", "#17becf"]


def analysis_figure(analysis: Mapping[str, Any], *, title: str = "Convergence figures from the identified data"):
    """Bars of ρ = ‖I − P‖₂, ρ(I − P), the asymptotic rate ρ(T) and ‖T‖₂ against the line 1 (log scale).

    ``analysis`` is :meth:`masilc.ConvergenceAnalysis.to_dict` (keys that
    are missing are left out).
    """
    import plotly.graph_objects as go

    names = {"rho": "rho = ||I - P||_2 (paper)", "spectral_radius": "rho(I - P)",
             "asymptotic_rate": "rho(T), asymptotic rate", "monotonic_norm": "||T||_2"}
    keys = [k for k in names if isinstance(analysis.get(k), (int, float))]
    vals = [float(analysis[k]) for k in keys]
    colors = ["#2ca02c" if v < 1 else "#d62728" for v in vals]
    fig = go.Figure(go.Bar(x=[names[k] for k in keys], y=vals, marker_color=colors,
                           text=[f"{v:.4g}" for v in vals], textposition="outside",
                           hovertemplate="%{x}: %{y:.6g}<extra></extra>"))
    fig.add_hline(y=1.0, line_dash="dash", line_color="black", annotation_text="1")
    positive = [v for v in vals if v > 0]
    fig.update_layout(title=title, yaxis_type="log" if positive and max(positive) / min(positive) > 20 else "linear",
                      template="plotly_white", height=380, showlegend=False)
    return fig


def comparison_figure(histories: Mapping[str, Any], *, title: str = "Worst-agent error of each run",
                      against: str = "iteration"):
    """max_{j,t} |e_{j,k}(t)| of several runs on one log-scale figure, one trace per run.

    Parameters
    ----------
    histories : mapping of str to History
        Label -> run (e.g. one per law, or one per fault setting).
    against : {"iteration", "trials"}
        The x axis: the iteration k, or the cumulative plant trials
        (identification trials + k), which charges each run for what it
        spent on identification.
    """
    import plotly.graph_objects as go

    if against not in ("iteration", "trials"):
        from masilc.errors import MasilcError

        raise MasilcError(f"against: expected 'iteration' or 'trials', got {against!r}")
    fig = go.Figure()
    for n, (label, h) in enumerate(histories.items()):
        worst = _positive(np.asarray(h.error_max, dtype=float).max(axis=1))
        k = np.arange(worst.shape[0], dtype=np.int64)
        x = k if against == "iteration" else h.identification_trials + k
        fig.add_trace(go.Scatter(x=x.astype(np.int32), y=worst, mode="lines+markers", name=str(label),
                                 marker={"size": 4}, line={"color": _PALETTE[n % len(_PALETTE)]},
                                 hovertemplate=f"{_esc(label)}<br>{against} = %{{x}}<br>max|e| = %{{y:.4g}}<extra></extra>"))
    fig.update_layout(title=title, xaxis_title="iteration k" if against == "iteration" else "cumulative plant trials",
                      yaxis_title="max_j,t |e_j,k(t)|", yaxis_type="log", template="plotly_white", height=440,
                      hovermode="closest")
    return fig


def curves_figure(curves: Mapping[str, tuple[Any, Any]], *, title: str, x_title: str, y_title: str,
                  log: bool = True, hline: float | None = None, hline_label: str = ""):
    """Labelled curves ``{label: (x, y)}`` on one figure (log-scale y by default), with an optional line."""
    import plotly.graph_objects as go

    fig = go.Figure()
    for n, (label, (x, y)) in enumerate(curves.items()):
        yy = _positive(y) if log else _compact(y)
        fig.add_trace(go.Scatter(x=np.asarray(x), y=yy, mode="lines+markers", name=str(label), marker={"size": 4},
                                 line={"color": _PALETTE[n % len(_PALETTE)]},
                                 hovertemplate=f"{_esc(label)}<br>x = %{{x}}<br>y = %{{y:.4g}}<extra></extra>"))
    if hline is not None:
        fig.add_hline(y=hline, line_dash="dot", line_color="black", annotation_text=hline_label)
    fig.update_layout(title=title, xaxis_title=x_title, yaxis_title=y_title, yaxis_type="log" if log else "linear",
                      template="plotly_white", height=440, hovermode="closest")
    return fig


#: Columns of the ``masilc compare`` table, as in ``comparison.md``.
COMPARE_COLUMNS = {
    "law": "law", "identification_method": "identification", "identification_trials": "ident. trials",
    "learning_trials": "learning trials", "trials_to_tolerance": "total trials to tolerance",
    "error_max_final_true": "max|e| at K, true", "error_max_final_measured": "max|e| at K, measured",
    "peak_ratio": "peak / initial", "input_max": "max|u|", "monotone": "monotone", "stop_reason": "stop",
}


def _compare_curves(result: Mapping[str, Any]) -> dict:
    """{law: (cumulative trials, true max|e|)} of a ``comparison.json``-shaped result."""
    return {r["law"]: (r["curve"]["trials"], r["curve"]["true_error_max"]) for r in result.get("laws", [])
            if isinstance(r, Mapping) and "curve" in r}


def write_compare_report(path, result: Mapping[str, Any]) -> Path:
    """``report.html`` of ``masilc compare`` from its ``comparison.json`` data.

    The table of the laws (failed ones with their reason) and the true
    error against the cumulative plant trials, identification included.
    """
    tol = result.get("tolerance")
    rows = []
    for r in result.get("laws", []):
        if "failed" in r:
            rows.append({"law": r.get("law", ""), "stop": f"failed: {r['failed']}"})
            continue
        row = {label: r.get(key) for key, label in COMPARE_COLUMNS.items()}
        if row["total trials to tolerance"] is None:
            row["total trials to tolerance"] = "not reached"
        rows.append({k: ("—" if v is None else v) for k, v in row.items()})
    curves = _compare_curves(result)
    seed = result.get("seed")
    parts = [paragraph(f"Same plant and noise seed ({'none' if seed is None else seed}) for every law; "
                       f"{result.get('iterations')} "
                       "learning iterations; every plant trial counted, identification included. Errors are "
                       "max_j,t |e|; \"true\" is noise-free."),
             table(rows, list(COMPARE_COLUMNS.values()), caption=f"Learning laws on {result.get('scenario')}")]
    if curves:
        parts.append(figure(curves_figure(curves, title="True max|e| against cumulative plant trials",
                                          x_title="cumulative plant trials", y_title="max_j,t |e| (noise-free)",
                                          hline=tol, hline_label=f"tolerance {tol:g}" if tol else "")))
    return write_report(path, f"masilc compare: {result.get('scenario')}", parts)


#: Columns of the ``masilc robustness`` table.
ROBUSTNESS_COLUMNS = {
    "fault": "fault", "level": "intensity", "law": "law", "error_max_final_true": "max|e| at K, true",
    "error_floor_true": "floor (median of last 10)", "trials_to_tolerance": "trials to tolerance",
    "identification_trials": "ident. trials", "stop_reason": "stop",
}


def write_robustness_report(path, result: Mapping[str, Any]) -> Path:
    """``report.html`` of ``masilc robustness`` from its ``robustness.json`` data.

    The table of every run, and per swept fault the final true error and
    the trials to tolerance against the fault's intensity, one line per law.
    """
    rows = []
    for r in result.get("rows", []):
        row = {label: r.get(key) for key, label in ROBUSTNESS_COLUMNS.items()}
        if row["trials to tolerance"] is None:
            row["trials to tolerance"] = "never"
        rows.append({k: ("—" if v is None else v) for k, v in row.items()})
    seed = result.get("seed")
    parts = [paragraph(f"Each run from scratch (identification included) on a plant with the fault; noise seed "
                       f"{'none' if seed is None else seed} for all; {result.get('iterations')} learning iterations; "
                       f"tolerance {result.get('tolerance')}. Errors are the true (noise-free) max_j,t |e|."),
             table(rows, list(ROBUSTNESS_COLUMNS.values()), caption=f"Robustness of {result.get('scenario')}")]
    for fault in result.get("sweeps", {}):
        mine = [r for r in result.get("rows", []) if r.get("fault") == fault]
        laws = list(dict.fromkeys(r.get("law") for r in mine))
        finals = {law: ([r["level"] for r in mine if r["law"] == law],
                        [np.nan if r["error_max_final_true"] is None else r["error_max_final_true"]
                         for r in mine if r["law"] == law]) for law in laws}
        trials = {law: ([r["level"] for r in mine if r["law"] == law],
                        [np.nan if r["trials_to_tolerance"] is None else r["trials_to_tolerance"]
                         for r in mine if r["law"] == law]) for law in laws}
        parts += [heading(f"{fault}"),
                  figure(curves_figure(finals, title=f"{fault}: true max|e| at the last iteration",
                                       x_title=f"{fault} intensity", y_title="max_j,t |e| at K (noise-free)",
                                       hline=result.get("tolerance"), hline_label="tolerance")),
                  figure(curves_figure(trials, title=f"{fault}: plant trials until the tolerance (gap: never)",
                                       x_title=f"{fault} intensity", y_title="plant trials", log=False))]
    return write_report(path, f"masilc robustness: {result.get('scenario')}", parts)


def write_comparison_report(path, title: str, rows: Sequence[Mapping[str, Any]], histories: Mapping[str, Any], *,
                            columns: Sequence[str] | None = None, notes: Sequence[str] = (),
                            details: bool = False) -> Path:
    """``report.html`` of a comparison of runs (laws, identification designs, fault settings).

    Parameters
    ----------
    path : path
    title : str
    rows : sequence of mapping
        One row per run for the table (e.g. ``comparison.json``'s rows).
    histories : mapping of str to History
        The runs, drawn together against the iteration and against the
        cumulative plant trials.
    columns : sequence of str, optional
        Table columns (default: the keys of the first row that hold
        numbers, strings or booleans).
    notes : sequence of str
        Paragraphs after the table.
    details : bool
        Also add each run's own parts (:func:`run_parts`).
    """
    if columns is None and rows:
        columns = [k for k, v in rows[0].items() if isinstance(v, (str, int, float, bool)) or v is None]
    parts = [table(list(rows), columns, caption=title)] if rows else []
    parts += [paragraph(n) for n in notes]
    if histories:
        parts.append(figure(comparison_figure(histories, title="Worst-agent error per iteration")))
        parts.append(figure(comparison_figure(histories, title="Worst-agent error against the plant trials spent",
                                              against="trials")))
    if details:
        for label, h in histories.items():
            parts += run_parts(h, name=str(label), level=3)
    return write_report(path, title, parts)


def _settings_rows(summary: Mapping[str, Any]) -> list[dict]:
    keys = ["name", "agents", "horizon", "iterations", "iterations_requested", "stop_reason", "identification_trials",
            "learning_trials", "delta", "repeats"]
    rows = [{"setting": k, "value": summary[k]} for k in keys if k in summary]
    meta = summary.get("metadata") or {}
    for k, v in meta.items():
        if isinstance(v, (str, int, float, bool)) or v is None:
            rows.append({"setting": f"metadata.{k}", "value": "" if v is None else v})
    return rows


def _analysis_rows(analysis: Mapping[str, Any]) -> list[dict]:
    return [{"figure": k, "value": v} for k, v in analysis.items() if k != "warnings"]


def run_parts(history, *, name: str, summary: Mapping[str, Any] | None = None, level: int = 2,
              output_iterations: Sequence[int] | None = None) -> list[Part]:
    """The parts that describe one run: settings, analysis (table, figure, warnings), errors, outputs.

    ``summary`` is the run's ``summary.json`` data
    (:func:`masilc.results.summarize`); it is computed when not given.
    """
    from masilc.results import summarize

    s = summarize(history, name=name) if summary is None else summary
    parts = [heading(f"{name}: settings", level), table(_settings_rows(s), ["setting", "value"], css_class="settings")]
    if history.analysis is not None:
        a = history.analysis.to_dict()
        parts += [heading(f"{name}: analysis before learning", level),
                  table(_analysis_rows(a), ["figure", "value"], css_class="analysis"),
                  figure(analysis_figure(a, title=f"{name}: convergence figures from the identified data"))]
        warns = list(a.get("warnings", ()))
        if warns:
            parts.append(Part('<ul class="warnings">' + "".join(f"<li>{_esc(w)}</li>" for w in warns) + "</ul>"))
        else:
            parts.append(paragraph("No warnings."))
    final = np.asarray(history.error_max[-1], dtype=float)
    parts += [heading(f"{name}: learning", level),
              paragraph(f"Final max_t |e| per agent: worst {final.max():.4g}, best {final.min():.4g} "
                        f"after {history.iterations} iterations."),
              figure(error_figure(history, title=f"{name}: max_t |e_j,k(t)| per iteration")),
              figure(outputs_figure(history, output_iterations, title=f"{name}: outputs against y_d"))]
    return parts


_CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Roboto,sans-serif;max-width:1100px;margin:1em auto;padding:0 1em;color:#222}
table{border-collapse:collapse;margin:.5em 0 1.5em;font-size:.92em}
th,td{border:1px solid #ccc;padding:.3em .5em;vertical-align:top;text-align:left}
th{background:#f3f3f3}
td.verdict.agrees{background:#e3f4e1;font-weight:bold}
td.verdict.differs{background:#fbe3e1;font-weight:bold}
ul.warnings li{color:#a33}
.figure{margin:1em 0 2em}
.caption{color:#555;font-size:.9em}
footer{color:#777;font-size:.85em;margin-top:3em}
"""


def render_report(title: str, parts: Iterable[Part], *, include_plotlyjs: bool = True) -> str:
    """The whole HTML page: plotly.js inlined once in ``<head>``, then the parts."""
    parts = list(parts)
    js = ""
    if include_plotlyjs and any(p.is_figure for p in parts):
        from plotly.offline import get_plotlyjs

        js = "<script>" + get_plotlyjs() + "</script>"
    from masilc import __version__

    body = "\n".join(p.html for p in parts)
    return (f'<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
            f'<meta name="viewport" content="width=device-width, initial-scale=1">'
            f"<title>{_esc(title)}</title><style>{_CSS}</style>{js}</head>\n"
            f"<body><h1>{_esc(title)}</h1>\n{body}\n"
            f"<footer>Written by masilc {_esc(__version__)}. Self-contained: works offline.</footer></body></html>\n")


def write_report(path, title: str, parts: Iterable[Part]) -> Path:
    """Write :func:`render_report` to ``path`` atomically; returns the path."""
    text = render_report(title, parts)
    return atomic_write(path, lambda fh: fh.write(text), binary=False)


def write_run_report(history, path, *, name: str, summary: Mapping[str, Any] | None = None) -> Path:
    """``report.html`` of one run (``masilc run``): settings, analysis, errors and outputs."""
    return write_report(path, f"masilc run: {name}", run_parts(history, name=name, summary=summary))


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
        return "".join(f"<code>{_esc(p)}</code>" if i % 2 else _esc(p).replace("**", "") for i, p in enumerate(pieces))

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
                parts.append(Part('<table class="data">' + html_rows[0] + "<tbody>" + "".join(html_rows[1:])
                                  + "</tbody></table>"))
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


def write_reproduce_report(path, report: Mapping[str, Any], markdown: str, histories: Mapping[str, Any]) -> Path:
    """``report.html`` of ``masilc reproduce``.

    Parameters
    ----------
    path : path
    report : dict
        The ``report.json`` data: ``claims`` are drawn as the claims table.
    markdown : str
        ``report.md``: its notes, settings and explanations become the prose.
    histories : mapping of str to History
        One learning run per example, drawn with :func:`run_parts`.

    The comparisons of ``numbers["beyond_the_paper"]`` (one per example)
    are drawn as error-against-trials figures, their curves taken from the
    results or from ``beyond_<example>/comparison.json`` beside ``path``.
    """
    parts = [paragraph("Every number below was measured by masilc reproduce; the claims of the paper stand "
                       "beside them."),
             claims_table(report["claims"], caption="Claims of the paper against the values measured here")]
    parts += markdown_parts(markdown)
    parts.append(heading("Interactive figures of the learning runs"))
    for name, hist in histories.items():
        parts += run_parts(hist, name=name, level=3)
    # "Beyond the paper": each example's comparison (curves from its comparison.json beside the report).
    beyond_figures = []
    for name, result in (report.get("numbers", {}).get("beyond_the_paper") or {}).items():
        curves = _compare_curves(result)
        saved = Path(path).parent / f"beyond_{name}" / "comparison.json"
        if not curves and saved.is_file():
            curves = _compare_curves(json.loads(saved.read_text()))
        if curves:
            tol = result.get("tolerance")
            beyond_figures.append(figure(curves_figure(
                curves, title=f"{name}: true max|e| against cumulative plant trials",
                x_title="cumulative plant trials", y_title="max_j,t |e| (noise-free)", hline=tol,
                hline_label=f"tolerance {tol:g}" if tol else "")))
    if beyond_figures:
        parts.append(heading("Beyond the paper: error against the plant trials spent"))
        parts += beyond_figures
    return write_report(path, "masilc: the paper's Section 5, reproduced", parts)
