"""The page of ``masilc compare`` (several laws on one plant), and of any comparison of runs.

It leads with the verdict: which law reached the tolerance in the fewest
plant trials (identification included), or, if none did, which ended with
the lowest true max|e|; the laws that failed, with their reason.  Then the
true error against the cumulative plant trials (log trials axis), the
table of every law, the reasons recorded (law choice, identification,
stop), and the settings.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping, Sequence

from masilc.reports.blocks import Part, bullets, format_value, heading, paragraph, table, verdict_box
from masilc.reports.figures import TRIALS_LABEL, WORST_ERROR_LABEL, comparison_figure, curves_figure
from masilc.reports.page import figure, write_page
from masilc.reports.run_page import choice_reason, run_parts

__all__ = ["COMPARE_COLUMNS", "compare_curves", "compare_verdict", "write_compare_report",
           "write_comparison_report"]

#: Columns of the ``masilc compare`` table, as in ``comparison.md``.
COMPARE_COLUMNS = {
    "law": "law", "identification_method": "identification", "identification_trials": "ident. trials",
    "learning_trials": "learning trials", "trials_to_tolerance": "total trials to tolerance",
    "error_max_final_true": "max|e| at K, true", "error_max_final_measured": "max|e| at K, measured",
    "peak_ratio": "peak / initial", "input_max": "max|u|", "monotone": "monotone", "stop_reason": "stop",
    "taken_back": "taken back",
}


def compare_curves(result: Mapping[str, Any]) -> dict:
    """{law: (cumulative trials, true max|e|)} of a ``comparison.json``-shaped result."""
    return {r["law"]: (r["curve"]["trials"], r["curve"]["true_error_max"]) for r in result.get("laws", [])
            if isinstance(r, Mapping) and "curve" in r}


def compare_verdict(result: Mapping[str, Any]) -> Part:
    """The verdict box of a comparison: the cheapest law to the tolerance, the failures."""
    laws = [r for r in result.get("laws", []) if isinstance(r, Mapping)]
    ok = [r for r in laws if "failed" not in r]
    failed = [r for r in laws if "failed" in r]
    tol = result.get("tolerance")
    reached = sorted((r for r in ok if r.get("trials_to_tolerance") is not None), key=lambda r: r["trials_to_tolerance"])
    if reached:
        best = reached[0]
        headline = (f"{best['law']} reaches max|e| ≤ {format_value(tol)} (true) first: after "
                    f"{best['trials_to_tolerance']:,} plant trials, identification included")
        good = True
    elif ok:
        best = min(ok, key=lambda r: r.get("error_max_final_true", float("inf")))
        headline = (f"No law reaches max|e| ≤ {format_value(tol)}; lowest true max|e| at K: {best['law']}, "
                    f"{format_value(best.get('error_max_final_true'))}")
        good = None
    else:
        best, headline, good = None, "Every law failed", False
    facts = [("laws run", f"{len(laws)} ({len(failed)} failed)" if failed else str(len(laws))),
             ("learning iterations K", result.get("iterations")), ("tolerance", tol)]
    for r in reached[1:4]:
        facts.append((f"{r['law']}", f"tolerance after {r['trials_to_tolerance']:,} trials"))
    if best is not None:
        facts += [(f"{best['law']}: max|e| at K, true", best.get("error_max_final_true")),
                  (f"{best['law']}: max|e| at K, measured", best.get("error_max_final_measured")),
                  (f"{best['law']}: plant trials", f"{best.get('total_trials', 0):,} = "
                   f"{best.get('identification_trials', 0):,} identification + {best.get('learning_trials', 0):,} learning"),
                  (f"{best['law']}: law chosen because", choice_reason(best.get("law_choice")))]
    warns = [f"{r['law']} failed: {r['failed']}" for r in failed]
    warns += [str(n) for n in result.get("figure_notes") or []]     # PNG figures that could not be drawn
    warns += [f"{r['law']} stopped: {r.get('stop_reason')}" + (f" ({r['stop_detail']})" if r.get("stop_detail") else "")
              for r in ok if r.get("stop_reason") not in (None, "completed", "tolerance")]
    return verdict_box(headline, facts, warnings=warns, ok=good if not failed or good is not True else None)


def _table_rows(result: Mapping[str, Any]) -> tuple[list[dict], list[str]]:
    rows, classes = [], []
    for r in result.get("laws", []):
        if "failed" in r:
            rows.append({"law": r.get("law", ""), "stop": f"failed: {r['failed']}"})
            classes.append("failed")
            continue
        row = {label: r.get(key) for key, label in COMPARE_COLUMNS.items()}
        if row["total trials to tolerance"] is None:
            row["total trials to tolerance"] = "not reached"
        if row["taken back"] is None:   # trials the supervisor took back; None: it was off
            row["taken back"] = "off"
        rows.append(row)
        classes.append("")
    return rows, classes


def _settings(result: Mapping[str, Any]) -> list[dict]:
    rows = [{"setting": "scenario", "value": result.get("scenario")},
            {"setting": "source file", "value": result.get("source")},
            {"setting": "noise seed", "value": "none" if result.get("seed") is None else result.get("seed")},
            {"setting": "learning iterations K", "value": result.get("iterations")},
            {"setting": "tolerance (true max|e|)", "value": result.get("tolerance")}]
    for k, v in (result.get("safeguards") or {}).items():
        rows.append({"setting": k.replace("_", " "), "value": v})
    return [{"setting": r["setting"], "value": format_value(r["value"])} for r in rows
            if r["value"] is not None and r["value"] != ""]


def write_compare_report(path, result: Mapping[str, Any], *, plotlyjs: str = "inline") -> Path:
    """``report.html`` of ``masilc compare`` from its ``comparison.json`` data."""
    tol = result.get("tolerance")
    rows, classes = _table_rows(result)
    curves = compare_curves(result)
    parts = [compare_verdict(result)]
    if curves:
        parts += [heading("Error against the plant trials spent"),
                  figure(curves_figure(curves, title="True max|e| against cumulative plant trials",
                                       x_title=TRIALS_LABEL, y_title=f"{WORST_ERROR_LABEL}, true (noise-free)",
                                       hline=tol, hline_label=f"tolerance {tol:g}" if tol else "", log_x=True),
                         caption="Both axes logarithmic: a law's curve starts after its identification trials.")]
    parts += [heading("Every law"),
              paragraph(f"Same plant and noise seed for every law; {result.get('iterations')} learning iterations; "
                        "every plant trial counted, identification included. Errors are max over agents and t of "
                        "|e|; \"true\" is noise-free."),
              table(rows, list(COMPARE_COLUMNS.values()), caption=f"Learning laws on {result.get('scenario')}",
                    row_classes=classes)]
    notes = []
    for r in result.get("laws", []):
        if r.get("identification_reason"):
            notes.append(f"{r['law']}, identification: {r['identification_reason']}")
        if choice_reason(r.get("law_choice")):
            notes.append(f"{r['law']}, law chosen because: {choice_reason(r['law_choice'])}")
        if r.get("stop_detail"):
            notes.append(f"{r['law']}, stopped: {r['stop_detail']}")
    if notes:
        parts += [heading("Reasons recorded"), bullets(notes)]
    parts += [heading("Settings"), table(_settings(result), ["setting", "value"], css_class="settings")]
    return write_page(path, f"masilc compare: {result.get('scenario')}", parts, plotlyjs=plotlyjs,
                      subtitle=str(result.get("title") or ""))


def write_comparison_report(path, title: str, rows: Sequence[Mapping[str, Any]], histories: Mapping[str, Any], *,
                            columns: Sequence[str] | None = None, notes: Sequence[str] = (),
                            details: bool = False, plotlyjs: str = "inline") -> Path:
    """``report.html`` of a comparison of runs (laws, identification designs, fault settings).

    Parameters
    ----------
    path : path
    title : str
    rows : sequence of mapping
        One row per run for the table (e.g. ``comparison.json``'s rows).
    histories : mapping of str to History
        The runs, drawn together against the iteration and against the
        cumulative plant trials (log axis).
    columns : sequence of str, optional
        Table columns (default: the keys of the first row that hold
        numbers, strings or booleans).
    notes : sequence of str
        Paragraphs after the table.
    details : bool
        Also add each run's own parts (:func:`masilc.reports.run_page.run_parts`).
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
    return write_page(path, title, parts, plotlyjs=plotlyjs)
