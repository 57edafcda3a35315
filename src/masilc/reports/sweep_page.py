"""The page of ``masilc sweep``: a study's grid of points.

It leads with the verdict: how many points ran and failed (each failure
with its reason), and the point with the lowest value of the study's
figure.  Then the figure (its ``[figure]`` y against x, the median over
seeds and any other swept key, one line per group), the table of every
point and the settings of the study.  Grid keys and values are user text:
they are escaped wherever they appear (legend, ticks, table).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from masilc.reports.blocks import format_value, heading, paragraph, table, verdict_box
from masilc.reports.figures import PALETTE, sweep_layout, plot_text
from masilc.reports.page import figure, write_page

__all__ = ["sweep_verdict", "sweep_figure", "write_sweep_report"]


def _ok(rows: Sequence[Mapping[str, Any]], y: str) -> list:
    return [r for r in rows if r.get("status") == "ok" and isinstance(r.get(y), (int, float))
            and not isinstance(r.get(y), bool) and np.isfinite(r[y])]


def _settings_text(row: Mapping[str, Any], keys: Sequence[str]) -> str:
    return ", ".join(f"{k} = {format_value(row.get(k))}" for k in keys)


def sweep_verdict(study: Mapping[str, Any], rows: Sequence[Mapping[str, Any]]):
    """The verdict box: points run and failed, the best point by the study's figure."""
    y, keys = study["figure_y"], list(study["keys"])
    failed = [r for r in rows if r.get("status") != "ok"]
    ok = _ok(rows, y)
    headline = f"{len(rows) - len(failed)} of {len(rows)} points ran" + (f", {len(failed)} failed" if failed else "")
    facts = [("study", study.get("name")), ("grid", ", ".join(keys)), ("figure", f"{y} against {study['figure_x']}")]
    if ok:
        best = min(ok, key=lambda r: r[y])
        facts.append((f"lowest {y}", f"{format_value(best[y])} at {_settings_text(best, keys)}"))
        worst = max(ok, key=lambda r: r[y])
        facts.append((f"highest {y}", f"{format_value(worst[y])} at {_settings_text(worst, keys)}"))
    warns = [f"{_settings_text(r, keys)}: {r.get('error') or 'failed'}" for r in failed]
    return verdict_box(headline, facts, warnings=warns, ok=False if not ok else (None if failed else True))


def _label(v: Any) -> str:
    return plot_text(format_value(v) if not isinstance(v, str) else v)


def sweep_figure(study: Mapping[str, Any], rows: Sequence[Mapping[str, Any]]):
    """``figure_y`` against ``figure_x``: median over seeds and other keys' groups, band from min to max."""
    import plotly.graph_objects as go   # plotly is optional (the html extra): imported where a figure is made

    x, y = study["figure_x"], study["figure_y"]
    others = [k for k in study["keys"] if k not in (x, "seed")]
    ok = _ok(rows, y)
    numeric_x = all(isinstance(r.get(x), (int, float)) and not isinstance(r.get(x), bool) for r in ok)
    xs_all = sorted({json.dumps(r.get(x), sort_keys=True) for r in ok},
                    key=lambda s: (json.loads(s) if numeric_x else s))
    groups: dict = {}
    for r in ok:
        groups.setdefault(json.dumps([r.get(k) for k in others], sort_keys=True), []).append(r)
    fig = go.Figure()
    for n, (key, rs) in enumerate(sorted(groups.items())):
        xs, med, lo, hi = [], [], [], []
        for xv in xs_all:
            vals = [r[y] for r in rs if json.dumps(r.get(x), sort_keys=True) == xv]
            if not vals:
                continue
            value = json.loads(xv)
            xs.append(value if numeric_x else _label(value))
            med.append(float(np.median(vals)))
            lo.append(min(vals))
            hi.append(max(vals))
        name = ", ".join(f"{plot_text(k)} = {_label(v)}" for k, v in zip(others, json.loads(key))) or plot_text(y)
        color = PALETTE[n % len(PALETTE)]
        fig.add_trace(go.Scatter(x=xs, y=med, mode="lines+markers", name=name, line={"color": color},
                                 error_y={"type": "data", "symmetric": False, "array": np.subtract(hi, med).tolist(),
                                          "arrayminus": np.subtract(med, lo).tolist(), "color": color},
                                 hovertemplate="x = %{x}<br>median = %{y:.4g}"))
    positive = bool(ok) and all(r[y] > 0 for r in ok)
    sweep_layout(fig, title=f"{plot_text(study.get('name', ''))}: {plot_text(y)} (median over seeds, bar: min to max)",
                      x_title=plot_text(x), y_title=plot_text(y), log_y=positive,
                      log_x=numeric_x and len(xs_all) > 1 and all(json.loads(v) > 0 for v in xs_all)
                      and max(json.loads(v) for v in xs_all) / min(json.loads(v) for v in xs_all) >= 50,
                      categories=not numeric_x)
    return fig


def write_sweep_report(path, study: Mapping[str, Any], rows: Sequence[Mapping[str, Any]], *,
                       plotlyjs: str = "inline") -> Path:
    """``report.html`` of ``masilc sweep``.

    Parameters
    ----------
    path : path
    study : mapping
        ``name``, ``keys`` (the swept keys), ``figure_x``, ``figure_y`` and
        optionally ``base`` (the base scenario's path) and ``points`` (their number).
    rows : sequence of mapping
        The results table, one row per point.
    """
    keys, y = list(study["keys"]), study["figure_y"]
    parts = [sweep_verdict(study, rows)]
    if _ok(rows, y):
        parts += [heading("Figure"), figure(sweep_figure(study, rows))]
    else:
        parts.append(paragraph(f"No point gave a value of {y}: there is no figure."))
    figures = [c for c in ("final_true_error_max", "final_error_max", "identification_trials", "learning_trials",
                           "seconds") if any(c in r for r in rows)]
    if y not in figures:
        figures.insert(0, y)
    cols = keys + ["status"] + figures
    table_rows, classes = [], []
    for r in sorted(rows, key=lambda r: str(r.get("point", ""))):
        row = {c: r.get(c) for c in cols}
        if r.get("status") != "ok":
            row["status"] = f"failed: {r.get('error') or ''}"
        table_rows.append(row)
        classes.append("" if r.get("status") == "ok" else "failed")
    settings = [{"setting": "study", "value": format_value(study.get("name"))},
                {"setting": "base scenario", "value": format_value(study.get("base"))},
                {"setting": "points", "value": format_value(study.get("points", len(rows)))},
                {"setting": "swept keys", "value": ", ".join(keys)}]
    parts += [heading("Every point"), table(table_rows, cols, row_classes=classes),
              heading("Settings"), table([s for s in settings if s["value"] not in ("—", "")], ["setting", "value"],
                                         css_class="settings")]
    return write_page(path, f"masilc sweep: {study.get('name')}", parts, plotlyjs=plotlyjs)
