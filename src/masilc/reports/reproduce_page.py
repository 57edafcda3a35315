"""The page of ``masilc reproduce``: the paper's Section 5 beside what masilc measured.

It leads with the verdict (how many of the paper's claims the measured
values bear out, and which not), then a table of contents, the claims
table, every figure of the paper drawn interactively (Figures 2-10: the
tracking errors, the outputs, and the IOCP estimation errors and
variances of eqs. 5.5 and 5.6), the notes and explanations of
``report.md``, the "Beyond the paper" comparisons on a log trials axis,
and each learning run in detail (e(t), u(t), outputs, analysis, settings).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from masilc.reports.blocks import Part, claims_table, contents, format_value, heading, paragraph, verdict_box
from masilc.reports.compare_page import compare_curves
from masilc.reports.figures import TRIALS_LABEL, WORST_ERROR_LABEL, curves_figure, error_figure, iocp_figure, signal_figure
from masilc.reports.markdown import markdown_parts
from masilc.reports.page import figure, write_page
from masilc.reports.run_page import run_parts

__all__ = ["write_reproduce_report", "reproduce_verdict", "paper_figures"]

#: The learning runs' figures of the paper: (figure, example, kind, iterations shown).
_RUN_FIGURES = [(2, "example1", "errors", None), (3, "example1", "outputs", (5, 40)),
                (6, "example2", "errors", None), (7, "example2", "outputs", (5, 40)),
                (9, "example3", "errors", None), (10, "example3", "outputs", (60,))]

#: The identification figures: (figure, example, quantity).
_IOCP_FIGURES = [(4, "example2", "error"), (5, "example2", "variance"), (8, "example3", "error")]


def reproduce_verdict(report: Mapping[str, Any], histories: Mapping[str, Any] | None = None) -> Part:
    """The verdict box: claims borne out, the ones that are not, each example's final error and trials."""
    claims = list(report.get("claims", []))
    agree = [c for c in claims if c.get("verdict") == "agrees"]
    headline = f"{len(agree)} of {len(claims)} claims of the paper agree with the values measured here"
    numbers = report.get("numbers", {})
    facts = []
    for name, h in (histories or {}).items():
        true = h.true_error_max
        measured = float(np.asarray(h.error_max)[-1].max())
        final = (f"true {format_value(float(np.asarray(true)[-1].max()))}, measured {format_value(measured)}"
                 if true is not None else f"measured {format_value(measured)}")
        facts.append((f"{name}: max|e| at K = {h.iterations}", final))
        facts.append((f"{name}: plant trials", f"{h.identification_trials + h.learning_trials:,} = "
                                              f"{h.identification_trials:,} identification + {h.learning_trials:,} learning"))
    if not histories:
        for name in ("example1", "example2", "example3"):
            n = numbers.get(name) or {}
            if "identification_trials" in n:
                facts.append((f"{name}: identification trials", n["identification_trials"]))
    warns = [f"{c['claim']}: {c['verdict']} ({c.get('measured', '')})" for c in claims if c.get("verdict") != "agrees"]
    return verdict_box(headline, facts, warnings=warns, ok=len(agree) == len(claims) if claims else None)


def _iocp_curves(numbers: Mapping[str, Any], example: str, quantity: str):
    by_delta = (numbers.get(example) or {}).get("by_delta") or {}
    curves = {f"δ = {d}": r[quantity] for d, r in by_delta.items() if quantity in r}
    refs = ({f"δ = {d}": np.full(len(r["variance"]), r["theory_variance"]) for d, r in by_delta.items()
             if "variance" in r and "theory_variance" in r} if quantity == "variance" else None)
    return curves, refs


def paper_figures(report: Mapping[str, Any], histories: Mapping[str, Any]) -> list[Part]:
    """Figures 2-10 of the paper, in order, each under its own heading (those whose data are present)."""
    numbers = report.get("numbers", {})
    made: dict[int, list[Part]] = {}
    titles = {"example1": "Example 1", "example2": "Example 2", "example3": "Example 3 (UAVs)"}
    for num, example, kind, ks in _RUN_FIGURES:
        h = histories.get(example)
        if h is None:
            continue
        if kind == "errors":
            fig = error_figure(h, title=f"Fig. {num}: tracking errors, {titles[example]}")
        else:
            fig = signal_figure(h, "outputs", ks, title=f"Fig. {num}: outputs, {titles[example]}")
        what = "tracking error per iteration" if kind == "errors" else "outputs against y_d"
        made[num] = [heading(f"Figure {num}: {titles[example]}, {what}", 3), figure(fig)]
    for num, example, quantity in _IOCP_FIGURES:
        curves, refs = _iocp_curves(numbers, example, quantity)
        if not curves:
            continue
        who = "Agent 1" if example == "example2" else "UAV 1"
        if quantity == "error":
            fig = iocp_figure(curves, title=f"Fig. {num}: error of the mean of Q estimates of ĝ(t), {who} (eq. 5.5)",
                              y_title="(1/Q) Σ<sub>q</sub> ĝ<sup>q</sup>(t) − c(t+1)b(t)")
            cap = "One line per identification step δ; the error shrinks as δ grows (Theorem 3)."
        else:
            fig = iocp_figure(curves, title=f"Fig. {num}: variance of one estimate, {who} (eq. 5.6)",
                              y_title="variance of ĝ<sup>q</sup>(t)", log=True, references=refs)
            cap = "Dotted: the theory 2χ²/δ² (Theorem 3)."
        made[num] = [heading(f"Figure {num}: {titles[example]}, IOCP estimation {quantity}", 3), figure(fig, caption=cap)]
    parts: list[Part] = []
    for num in sorted(made):
        parts += made[num]
    return parts


def write_reproduce_report(path, report: Mapping[str, Any], markdown: str, histories: Mapping[str, Any], *,
                           plotlyjs: str = "inline") -> Path:
    """``report.html`` of ``masilc reproduce``.

    Parameters
    ----------
    path : path
    report : dict
        The ``report.json`` data: ``claims`` become the claims table,
        ``numbers`` feed Figures 4, 5 and 8 and "Beyond the paper".
    markdown : str
        ``report.md``: its notes, settings and explanations become the prose.
    histories : mapping of str to History
        One learning run per example (``example1``, ``example2``, ``example3``).

    The comparisons of ``numbers["beyond_the_paper"]`` (one per example)
    are drawn as error-against-trials figures, their curves taken from the
    results or from ``beyond_<example>/comparison.json`` beside ``path``.
    """
    body: list[Part] = [heading("Claims against measurements"),
                        paragraph("Every number below was measured by masilc reproduce; the claims of the paper "
                                  "stand beside them."),
                        claims_table(report.get("claims", []), caption="Claims of the paper against the values measured here"),
                        heading("The paper's figures, Figures 2-10")]
    body += paper_figures(report, histories)
    body.append(heading("Notes, settings and explanations"))
    body += [p if p.anchor is None else heading(p.title, max(p.level, 3)) for p in markdown_parts(markdown)]
    beyond = []
    for name, result in (report.get("numbers", {}).get("beyond_the_paper") or {}).items():
        curves = compare_curves(result)
        saved = Path(path).parent / f"beyond_{name}" / "comparison.json"
        if not curves and saved.is_file():
            curves = compare_curves(json.loads(saved.read_text()))
        if curves:
            tol = result.get("tolerance")
            beyond += [heading(f"Beyond the paper, {name}: error against the plant trials spent", 3),
                       figure(curves_figure(curves, title=f"{name}: true max|e| against cumulative plant trials",
                                            x_title=TRIALS_LABEL, y_title=f"{WORST_ERROR_LABEL}, true (noise-free)",
                                            hline=tol, hline_label=f"tolerance {tol:g}" if tol else "", log_x=True))]
    if beyond:
        body += [heading("Beyond the paper: error against the plant trials spent")] + beyond
    body += [heading("The learning runs in detail"),
             paragraph("Each example's tracking error and outputs are Figures 2-3, 6-7 and 9-10 above; here are "
                       "its e(t) and u(t), its convergence figures and its settings.")]
    for name, hist in histories.items():
        body += run_parts(hist, name=name, level=4, figures=("errors", "inputs", "analysis"))
    parts = [reproduce_verdict(report, histories), contents(body)] + body
    return write_page(path, "masilc: the paper's Section 5, reproduced", parts, plotlyjs=plotlyjs)
