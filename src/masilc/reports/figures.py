"""The plotly figures of the reports.

Every string that comes from the user (a scenario's name, a law's label,
a grid value) passes through :func:`plot_text` before it reaches plotly:
plotly draws titles, legend names, hover text, annotations, axis titles
and category ticks as a subset of HTML (``<a href>``, ``<span style>``),
so an unescaped name could add a link or make the browser fetch a URL.
Hover templates hold no user text at all (the trace name is shown by
plotly itself), so ``%{...}`` in a name is never read as a template.

Axes: errors on a log scale, with plain tick labels (``1e-3``, not
``1m``); trial-cost figures on a log trials axis (a costly identification
of 8,100 trials and a model-free law's 40 trials both stay readable);
labels in real notation (``max<sub>t</sub> |e<sub>j,k</sub>(t)|``).
"""

from __future__ import annotations

from typing import Any, Mapping, Sequence

import numpy as np

from masilc.errors import MasilcError

__all__ = ["plot_text", "error_figure", "signal_figure", "outputs_figure", "analysis_figure",
           "comparison_figure", "curves_figure", "MAX_AGENT_TRACES", "MAX_OUTPUT_ITERATIONS",
           "ERROR_LABEL", "WORST_ERROR_LABEL", "TRIALS_LABEL", "chosen_iterations", "sweep_layout", "PALETTE",
           "iocp_figure"]

#: Up to this many agents every agent gets its own trace; above it the
#: figures show the spread over agents (min-max band, median, worst agent).
MAX_AGENT_TRACES = 10

#: At most this many iterations are offered by a slider (evenly spaced,
#: always with the first and the last).
MAX_OUTPUT_ITERATIONS = 41

#: Axis labels in plotly's HTML subset (constant text, no user strings).
ERROR_LABEL = "max<sub>t</sub> |e<sub>j,k</sub>(t)|"
WORST_ERROR_LABEL = "max<sub>j,t</sub> |e<sub>j,k</sub>(t)|"
TRIALS_LABEL = "plant trials (identification included)"

PALETTE = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f",
           "#bcbd22", "#17becf"]
_BAND = "rgba(31, 119, 180, 0.3)"


def plot_text(text: Any) -> str:
    """User text made inert for plotly: ``&``, ``<`` and ``>`` as entities (plotly shows them as text).

    >>> plot_text('<a href="http://x">n</a>')
    '&lt;a href="http://x"&gt;n&lt;/a&gt;'
    """
    return str(text).replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")


def _go():
    import plotly.graph_objects as go   # plotly is optional (the html extra): imported where a figure is made

    return go


def _log_axis() -> dict:
    """A log axis with plain tick labels: 1e-3, 0.01, 0.1, 1, 10 (no SI prefixes)."""
    return {"type": "log", "exponentformat": "e", "showexponent": "all"}


def _trials_axis() -> dict:
    """The log trials axis: integers printed in full (1000, 10000), minor ticks unlabelled."""
    return {"type": "log", "exponentformat": "none", "title": {"text": TRIALS_LABEL}}


def _layout(fig, *, title: str, x_title: str, y_title: str, height: int = 420, **extra) -> None:
    """Common layout; ``title`` and the axis titles must already be escaped (or constant)."""
    fig.update_layout(title={"text": title, "x": 0, "xanchor": "left", "font": {"size": 15}},
                      xaxis_title=x_title, yaxis_title=y_title, template="plotly_white", height=height,
                      hovermode="closest", margin={"l": 60, "r": 10, "t": 50, "b": 50},
                      legend={"orientation": "h", "y": -0.2, "yanchor": "top"}, **extra)


def _compact(values) -> np.ndarray:
    """Plotted values as float32 (7 digits, half the bytes in the page) unless that would overflow."""
    arr = np.asarray(values, dtype=float)
    finite = arr[np.isfinite(arr)]
    if finite.size and np.abs(finite).max() >= 1e38:
        return arr
    return arr.astype(np.float32)


def _positive(values) -> np.ndarray:
    """Values for a log axis: zeros, negatives and non-finite values become gaps (NaN)."""
    out = np.asarray(values, dtype=float).copy()
    out[~(np.isfinite(out) & (out > 0))] = np.nan
    return _compact(out)


def _agent(j: int) -> str:
    return f"Agent {j + 1}"


def _spread_traces(x, values, label: str, color: str, hover: str) -> list:
    """values (M, len(x)) -> min-max band, median and the worst agent (constant labels)."""
    go = _go()
    values = np.asarray(values, dtype=float)
    worst = int(np.nanargmax(np.nanmax(np.abs(values), axis=1))) if np.isfinite(values).any() else 0
    return [
        go.Scatter(x=x, y=_compact(np.nanmax(values, axis=0)), mode="lines", line={"width": 0, "color": color},
                   showlegend=False, hoverinfo="skip", legendgroup=label),
        go.Scatter(x=x, y=_compact(np.nanmin(values, axis=0)), mode="lines", line={"width": 0, "color": color},
                   fill="tonexty", name=f"{label}: min-max over {values.shape[0]} agents", legendgroup=label,
                   hovertemplate=hover + " (min over agents)"),
        go.Scatter(x=x, y=_compact(np.nanmedian(values, axis=0)), mode="lines", line={"color": color},
                   name=f"{label}: median", hovertemplate=hover + " (median)"),
        go.Scatter(x=x, y=_compact(values[worst]), mode="lines", line={"color": color, "dash": "dot"},
                   name=f"{label}: worst, {_agent(worst)}", hovertemplate=hover),
    ]


def chosen_iterations(K: int, limit: int = MAX_OUTPUT_ITERATIONS) -> list[int]:
    """Up to ``limit`` iterations of 0..K, evenly spaced, with the first and the last."""
    if K + 1 <= limit:
        return list(range(K + 1))
    return sorted({int(round(v)) for v in np.linspace(0, K, limit)})


def error_figure(history, *, title: str = "Tracking error per iteration"):
    """max_t |e_{j,k}(t)| against k, one trace per agent, log scale, with hover and zoom.

    Measured errors are solid; noise-free errors (when the plant gives them
    and they differ) dashed.  For more than :data:`MAX_AGENT_TRACES` agents:
    the spread over agents.  ``title`` is user text (escaped here).
    """
    go = _go()
    em = np.asarray(history.error_max, dtype=float)
    k = np.arange(em.shape[0], dtype=np.int32)
    true = history.true_error_max
    show_true = true is not None and not np.array_equal(true, em)
    fig = go.Figure()
    M = em.shape[1]
    hover = "k = %{x}<br>max|e| = %{y:.4g}"
    if M > MAX_AGENT_TRACES:
        for tr in _spread_traces(k, np.where(em.T > 0, em.T, np.nan), "measured", _BAND, hover):
            fig.add_trace(tr)
        if show_true:
            fig.add_trace(go.Scatter(x=k, y=_positive(np.asarray(true).max(axis=1)), mode="lines",
                                     name="true (noise-free), worst agent", line={"dash": "dash", "color": "black"},
                                     hovertemplate=hover))
    else:
        for j in range(M):
            color = PALETTE[j % len(PALETTE)]
            fig.add_trace(go.Scatter(x=k, y=_positive(em[:, j]), mode="lines+markers", name=f"{_agent(j)}, measured",
                                     legendgroup=str(j), marker={"size": 4}, line={"color": color},
                                     hovertemplate=hover))
            if show_true:
                fig.add_trace(go.Scatter(x=k, y=_positive(true[:, j]), mode="lines", name=f"{_agent(j)}, true",
                                         legendgroup=str(j), line={"dash": "dash", "color": color},
                                         hovertemplate=hover))
    _layout(fig, title=plot_text(title), x_title="iteration k", y_title=ERROR_LABEL, yaxis=_log_axis())
    return fig


def signal_figure(history, signal: str, iterations: Sequence[int] | None = None, *, title: str,
                  limit: float | None = None):
    """A signal of every agent over t = 1..N at one iteration, chosen with a slider.

    Parameters
    ----------
    history : History
    signal : {"outputs", "errors", "inputs"}
        y_k(t) against y_d, e_k(t) = y_d(t) − y_k(t) (eq. 3.2, measured), or u_k(t).
    iterations : sequence of int, optional
        Offered by the slider (default: up to :data:`MAX_OUTPUT_ITERATIONS`
        of the kept iterations, evenly spaced); the last is shown at load.
    title : str
        User text (escaped here).
    limit : float, optional
        For ``inputs``: the input limit, drawn at ±limit.
    """
    go = _go()
    if signal not in ("outputs", "errors", "inputs"):
        raise MasilcError(f"signal: expected 'outputs', 'errors' or 'inputs', got {signal!r}")
    data = {"outputs": history.outputs, "errors": history.errors, "inputs": history.inputs}[signal]
    kept = [int(k) for k in history.kept_iterations]   # a keep policy may hold fewer iterations
    pos = {k: i for i, k in enumerate(kept)}
    if iterations is None:
        ks = [kept[i] for i in chosen_iterations(len(kept) - 1)]
    else:
        ks = sorted({int(k) for k in iterations if int(k) in pos})
    if not ks:
        ks = [kept[-1]]
    N = history.reference.shape[0]
    t = np.arange(1, N + 1, dtype=np.int32)
    M = data.shape[1]
    symbol = {"outputs": "y", "errors": "e", "inputs": "u"}[signal]
    fixed = []
    if signal == "outputs":
        fixed.append(go.Scatter(x=t, y=_compact(history.reference), mode="lines", name="leader y<sub>d</sub>",
                                line={"color": "black", "width": 3}, hovertemplate="t = %{x}<br>y_d = %{y:.4g}"))
    if signal == "inputs" and limit is not None:
        for sign in (1, -1):
            fixed.append(go.Scatter(x=[1, N], y=[sign * limit, sign * limit], mode="lines",
                                    name=f"input limit ±{limit:g}", showlegend=sign > 0, legendgroup="limit",
                                    line={"color": "#d62728", "dash": "dash", "width": 1.5},
                                    hovertemplate="input limit %{y:.4g}"))
    if signal == "errors":
        fixed.append(go.Scatter(x=[1, N], y=[0, 0], mode="lines", showlegend=False, hoverinfo="skip",
                                line={"color": "#999", "width": 1}))

    def traces_at(k: int) -> list:
        hover = f"k = {k}, t = %{{x}}<br>{symbol} = %{{y:.4g}}"
        values = np.asarray(data[pos[k]], dtype=float)
        if M > MAX_AGENT_TRACES:
            return _spread_traces(t, values, signal, _BAND, hover)
        return [go.Scatter(x=t, y=_compact(values[j]), mode="lines", name=_agent(j),
                           line={"dash": "dash" if signal == "outputs" else "solid",
                                 "color": PALETTE[j % len(PALETTE)]}, hovertemplate=hover) for j in range(M)]

    # Only the shown iteration is plotted at load; the others are animation frames, drawn when chosen.
    last = ks[-1]
    shown = traces_at(last)
    indices = list(range(len(fixed), len(fixed) + len(shown)))
    safe_title = plot_text(title)
    # A frame holds only the new y values: plotly merges them into the drawn traces (x, names, styles stay).
    frames = [go.Frame(name=str(k), data=[go.Scatter(y=tr.y) for tr in traces_at(k)], traces=indices,
                       layout={"title": {"text": f"{safe_title}, iteration {k}"}, "yaxis": {"autorange": True}})
              for k in ks]
    steps = [{"method": "animate", "label": str(k),
              "args": [[str(k)], {"mode": "immediate", "frame": {"duration": 0, "redraw": True},
                                  "transition": {"duration": 0}}]} for k in ks]
    fig = go.Figure(data=[*fixed, *shown], frames=frames)
    y_title = {"outputs": "y<sub>j,k</sub>(t)", "errors": "e<sub>j,k</sub>(t) = y<sub>d</sub>(t) − y<sub>j,k</sub>(t)",
               "inputs": "u<sub>j,k</sub>(t)"}[signal]
    _layout(fig, title=f"{safe_title}, iteration {last}", x_title="t", y_title=y_title, height=470,
            sliders=[{"active": len(ks) - 1, "currentvalue": {"prefix": "iteration k = "}, "steps": steps,
                      "pad": {"t": 50}}])
    # The slider sits under the plot; the legend goes above it, under the title.
    fig.update_layout(legend={"orientation": "h", "y": 1.02, "yanchor": "bottom", "x": 0},
                      margin={"t": 110})
    return fig


def outputs_figure(history, iterations: Sequence[int] | None = None, *, title: str = "Outputs against y_d"):
    """Measured outputs of every agent against y_d, one iteration at a time (:func:`signal_figure`)."""
    return signal_figure(history, "outputs", iterations, title=title)


def analysis_figure(analysis: Mapping[str, Any], *, title: str = "Convergence figures from the identified data"):
    """ρ = ‖I − P‖₂, ρ(I − P), ρ(T) and ‖T‖₂ as their distance from 1, |1 − value|, on a log axis.

    Learning converges when ρ(T) < 1 (Theorem 2) and is monotone in the
    2-norm when ‖T‖₂ < 1.  On a 0-1 axis 0.94 and 0.95 look alike; as
    margins, 0.06 and 0.05, on a log axis, they do not.  Green bars are
    below 1 (the margin left), red bars at or above 1 (by how much it is
    exceeded); each bar is labelled with the value itself.
    """
    go = _go()
    names = {"rho": "ρ = ‖I − P‖<sub>2</sub> (paper)", "spectral_radius": "ρ(I − P)",
             "asymptotic_rate": "ρ(T), asymptotic rate", "monotonic_norm": "‖T‖<sub>2</sub>"}
    keys = [k for k in names if isinstance(analysis.get(k), (int, float)) and np.isfinite(analysis[k])]
    vals = [float(analysis[k]) for k in keys]
    margins = [max(abs(1.0 - v), 1e-16) for v in vals]
    colors = ["#2ca02c" if v < 1 else "#d62728" for v in vals]
    labels = [f"{v:.4g}: {1 - v:.2g} below 1" if v < 1 else f"{v:.4g}: ≥ 1 by {v - 1:.2g}" for v in vals]
    fig = go.Figure(go.Bar(y=[names[k] for k in keys], x=margins, orientation="h", marker_color=colors,
                           text=labels, textposition="auto", customdata=vals,
                           hovertemplate="%{y} = %{customdata:.6g}<br>|1 − value| = %{x:.3g}<extra></extra>"))
    _layout(fig, title=plot_text(title), x_title="|1 − value|: margin to 1 (green) or excess over 1 (red), log scale",
            y_title="", height=300, showlegend=False)
    fig.update_layout(xaxis=_log_axis(), yaxis={"autorange": "reversed", "automargin": True})
    return fig


def comparison_figure(histories: Mapping[str, Any], *, title: str = "Worst-agent error of each run",
                      against: str = "iteration"):
    """max_{j,t} |e_{j,k}(t)| of several runs on one log-scale figure, one trace per run.

    Parameters
    ----------
    histories : mapping of str to History
        Label -> run (user text, escaped here).
    against : {"iteration", "trials"}
        The x axis: the iteration k, or the cumulative plant trials
        (identification trials + k, log axis), which charges each run for
        what it spent on identification.
    """
    go = _go()
    if against not in ("iteration", "trials"):
        raise MasilcError(f"against: expected 'iteration' or 'trials', got {against!r}")
    fig = go.Figure()
    for n, (label, h) in enumerate(histories.items()):
        worst = _positive(np.asarray(h.error_max, dtype=float).max(axis=1))
        k = np.arange(worst.shape[0], dtype=np.int64)
        x = k if against == "iteration" else h.identification_trials + k
        fig.add_trace(go.Scatter(x=x.astype(np.int32), y=worst, mode="lines+markers", name=plot_text(label),
                                 marker={"size": 4}, line={"color": PALETTE[n % len(PALETTE)]},
                                 hovertemplate=f"{against} = %{{x}}<br>max|e| = %{{y:.4g}}"))
    _layout(fig, title=plot_text(title), x_title="iteration k" if against == "iteration" else TRIALS_LABEL,
            y_title=WORST_ERROR_LABEL, yaxis=_log_axis(), height=440)
    if against == "trials":
        fig.update_layout(xaxis=_trials_axis())
    return fig


def curves_figure(curves: Mapping[str, tuple[Any, Any]], *, title: str, x_title: str, y_title: str,
                  log: bool = True, log_x: bool = False, hline: float | None = None, hline_label: str = "",
                  failed: Mapping[str, Sequence[tuple[Any, str]]] | None = None):
    """Labelled curves ``{label: (x, y)}`` on one figure (log-scale y by default), with an optional line.

    ``title``, ``x_title``, ``y_title`` and ``hline_label`` are written by
    masilc (constant text, HTML subset allowed); they must hold user text
    only through :func:`plot_text`.  Curve labels are user text (escaped
    here).  ``failed`` maps a label to ``(x, reason)`` points drawn as
    crosses on the x axis, with the reason in the hover text.
    """
    go = _go()
    fig = go.Figure()
    for n, (label, (x, y)) in enumerate(curves.items()):
        yy = _positive(y) if log else _compact(y)
        fig.add_trace(go.Scatter(x=np.asarray(x), y=yy, mode="lines+markers", name=plot_text(label),
                                 marker={"size": 5}, line={"color": PALETTE[n % len(PALETTE)]},
                                 hovertemplate="x = %{x}<br>y = %{y:.4g}", legendgroup=str(n)))
    for n, (label, points) in enumerate((failed or {}).items()):
        if not points:
            continue
        fig.add_trace(go.Scatter(x=[p[0] for p in points], y=[0] * len(points), yaxis="y2", mode="markers",
                                 marker={"symbol": "x", "size": 11, "color": "#d62728"},
                                 name=f"{plot_text(label)}: failed", text=[plot_text(p[1]) for p in points],
                                 hovertemplate="x = %{x}<br>failed: %{text}"))
    xs = [float(v) for _, (x, _) in curves.items() for v in np.asarray(x, dtype=float).ravel() if np.isfinite(v)]
    xs += [float(p[0]) for points in (failed or {}).values() for p in points]
    if hline is not None and xs and (not log or hline > 0):
        # the line across the plot (a shape), and a trace along it: the axis range then includes the
        # line (shapes do not widen it), and the legend names it
        fig.add_hline(y=hline, line_dash="dot", line_color="black", line_width=1.5)
        fig.add_trace(go.Scatter(x=[min(xs), max(xs)], y=[hline, hline], mode="lines", name=hline_label or "limit",
                                 line={"color": "black", "dash": "dot", "width": 1.5}, hovertemplate="%{y:.4g}"))
    _layout(fig, title=title, x_title=x_title, y_title=y_title, yaxis=_log_axis() if log else {}, height=440)
    if failed and any(failed.values()):
        fig.update_layout(yaxis2={"overlaying": "y", "range": [0, 1], "visible": False, "fixedrange": True})
    if log_x:
        fig.update_layout(xaxis={"type": "log", "exponentformat": "none"})
    return fig


def sweep_layout(fig, *, title: str, x_title: str, y_title: str, log_y: bool, log_x: bool,
                      categories: bool) -> None:
    """Layout of a study's figure; the titles must already be escaped."""
    _layout(fig, title=title, x_title=x_title, y_title=y_title, yaxis=_log_axis() if log_y else {}, height=440)
    if log_x:
        fig.update_layout(xaxis={"type": "log", "exponentformat": "e"})
    elif categories:
        fig.update_layout(xaxis={"type": "category"})


def iocp_figure(curves: Mapping[str, Any], *, title: str, y_title: str, log: bool = False,
                references: Mapping[str, Any] | None = None):
    """One line per labelled curve over t = 0..N-1 (the paper's Figures 4, 5 and 8); dotted references.

    ``title`` and ``y_title`` are constant text written by masilc; curve
    labels are escaped.
    """
    go = _go()
    fig = go.Figure()
    for n, (label, values) in enumerate(curves.items()):
        values = np.asarray(values, dtype=float)
        t = np.arange(values.shape[0], dtype=np.int32)
        color = PALETTE[n % len(PALETTE)]
        fig.add_trace(go.Scatter(x=t, y=_positive(values) if log else _compact(values), mode="lines+markers",
                                 name=plot_text(label), marker={"size": 4}, line={"color": color},
                                 legendgroup=str(n), hovertemplate="t = %{x}<br>%{y:.4g}"))
        if references and label in references:
            ref = np.asarray(references[label], dtype=float)
            fig.add_trace(go.Scatter(x=t, y=_compact(ref), mode="lines", name=f"{plot_text(label)}: theory",
                                     line={"color": color, "dash": "dot"}, legendgroup=str(n),
                                     hovertemplate="t = %{x}<br>theory %{y:.4g}"))
    _layout(fig, title=title, x_title="t", y_title=y_title, yaxis=_log_axis() if log else {}, height=420)
    return fig
