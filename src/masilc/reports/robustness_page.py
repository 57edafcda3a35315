"""The page of ``masilc robustness``: each law as a fault gets stronger.

It leads with the verdict: per law, at how many of the swept points the
true max|e| reached the tolerance, and every point that failed with its
reason.  Then per fault: the final true error against the intensity
(failed points as red crosses on the axis, the reason on hover) and the
plant trials until the tolerance, or, when no run reached it, a sentence
saying so instead of an empty panel.  Then the table and the settings.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping

import numpy as np

from masilc.reports.blocks import format_value, heading, paragraph, table, verdict_box
from masilc.reports.figures import WORST_ERROR_LABEL, curves_figure
from masilc.reports.page import figure, write_page

__all__ = ["ROBUSTNESS_COLUMNS", "robustness_verdict", "write_robustness_report"]

#: Columns of the ``masilc robustness`` table.
ROBUSTNESS_COLUMNS = {
    "fault": "fault", "level": "intensity", "law": "law", "error_max_final_true": "max|e| at K, true",
    "error_floor_true": "floor (lowest of last 10)", "trials_to_tolerance": "trials to tolerance",
    "identification_trials": "ident. trials", "stop_reason": "stop",
}

_UNITS = {"packet_loss": "probability of loss per link and trial", "initial_shift": "std per state and trial"}


def robustness_verdict(result: Mapping[str, Any]):
    """The verdict box: points at tolerance per law, and the failed points with their reasons."""
    rows = list(result.get("rows", []))
    tol = result.get("tolerance")
    failed = [r for r in rows if r.get("error")]
    laws = list(result.get("laws") or dict.fromkeys(r.get("law") for r in rows))
    facts = []
    reached_any = False
    for law in laws:
        mine = [r for r in rows if r.get("law") == law]
        hit = [r for r in mine if r.get("trials_to_tolerance") is not None]
        reached_any |= bool(hit)
        bad = sum(bool(r.get("error")) for r in mine)
        finals = [r["error_max_final_true"] for r in mine if r.get("error_max_final_true") is not None]
        worst = f"; worst true max|e| at K {format_value(max(finals))}" if finals else ""
        facts.append((str(law), f"tolerance reached at {len(hit)} of {len(mine)} points"
                                + (f", {bad} failed" if bad else "") + worst))
    facts += [("tolerance (true max|e|)", tol), ("learning iterations K", result.get("iterations"))]
    n_ok = len(rows) - len(failed)
    headline = f"{len(rows)} runs: {n_ok} ran" + (f", {len(failed)} failed" if failed else "")
    headline += "; the tolerance was reached" if reached_any else "; no run reached the tolerance"
    warns = [f"{r['fault']} = {format_value(r['level'])}, {r['law']} failed: {r['error']}" for r in failed]
    warns += [str(n) for n in result.get("figure_notes") or []]     # PNG figures that could not be drawn
    ok = False if n_ok == 0 else (None if failed or not reached_any else True)
    return verdict_box(headline, facts, warnings=warns, ok=ok)


def _settings(result: Mapping[str, Any]) -> list[dict]:
    rows = [("scenario", result.get("scenario")), ("source file", result.get("source")),
            ("noise seed", "none" if result.get("seed") is None else result.get("seed")),
            ("learning iterations K", result.get("iterations")), ("tolerance (true max|e|)", result.get("tolerance")),
            ("tolerance chosen because", result.get("tolerance_reason"))]
    rows += [(f"{fault} levels", levels) for fault, levels in (result.get("sweeps") or {}).items()]
    return [{"setting": k, "value": format_value(v)} for k, v in rows if v is not None and v != ""]


def write_robustness_report(path, result: Mapping[str, Any], *, plotlyjs: str = "inline") -> Path:
    """``report.html`` of ``masilc robustness`` from its ``robustness.json`` data."""
    rows_in = list(result.get("rows", []))
    tol = result.get("tolerance")
    parts = [robustness_verdict(result)]
    for fault in result.get("sweeps", {}):
        mine = [r for r in rows_in if r.get("fault") == fault]
        laws = list(dict.fromkeys(r.get("law") for r in mine))

        def series(key, law):
            pts = [r for r in mine if r.get("law") == law and not r.get("error")]
            return ([r["level"] for r in pts], [np.nan if r.get(key) is None else r[key] for r in pts])

        failed = {law: [(r["level"], str(r["error"])) for r in mine if r.get("law") == law and r.get("error")]
                  for law in laws}
        finals = {law: series("error_max_final_true", law) for law in laws}
        unit = _UNITS.get(fault, "intensity")
        parts += [heading(f"{fault}"),
                  figure(curves_figure(finals, title=f"{fault}: true max|e| at the last iteration",
                                       x_title=f"{fault} ({unit})", y_title=f"{WORST_ERROR_LABEL} at K, true",
                                       hline=tol, hline_label="tolerance", failed=failed),
                         caption="Red crosses: runs that failed (hover for the reason).")]
        trials = {law: series("trials_to_tolerance", law) for law in laws}
        if any(np.isfinite(v).any() for _, v in trials.values() if len(v)):
            parts.append(figure(curves_figure(trials, title=f"{fault}: plant trials until the tolerance",
                                              x_title=f"{fault} ({unit})", y_title="plant trials (identification included)",
                                              log=False),
                                caption="A gap: the tolerance was not reached at that intensity."))
        else:
            parts.append(paragraph(f"No run of the {fault} sweep reached the tolerance {format_value(tol)} within "
                                   f"{result.get('iterations')} iterations, so there is no trials-to-tolerance "
                                   "figure; the final errors are above."))
    table_rows, classes = [], []
    for r in rows_in:
        row = {label: r.get(key) for key, label in ROBUSTNESS_COLUMNS.items()}
        if r.get("error"):
            row["stop"] = f"failed: {r['error']}"
            row["trials to tolerance"] = "—"
        elif row["trials to tolerance"] is None:
            row["trials to tolerance"] = "never"
        table_rows.append(row)
        classes.append("failed" if r.get("error") else "")
    parts += [heading("Every run"),
              paragraph("Each run from scratch (identification included) on a plant with the fault, the same noise "
                        "seed for all. Errors are the true (noise-free) max over agents and t of |e|; the floor is "
                        "the lowest of them over the last ten iterations (at most the final value)."),
              table(table_rows, list(ROBUSTNESS_COLUMNS.values()), caption=f"Robustness of {result.get('scenario')}",
                    row_classes=classes),
              heading("Settings"), table(_settings(result), ["setting", "value"], css_class="settings")]
    return write_page(path, f"masilc robustness: {result.get('scenario')}", parts, plotlyjs=plotlyjs)
