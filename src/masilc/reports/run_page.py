"""The page of one run (``masilc run``), and the parts that describe a run on any page.

The page leads with the verdict: the final true (noise-free) and measured
max|e|, every plant trial (identification included), the law and why it
was chosen (when recorded), how the run stopped, the decisions taken
while running (supervision, when recorded) and the warnings.  Then the
figures: the error per iteration (log scale), e(t), u(t) (with the input
limit) and the outputs against y_d per agent, at an iteration chosen with
a slider, and the convergence figures of the identified data.  The
settings come last, one clean row each.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from masilc.errors import MasilcError

from masilc.reports.blocks import Part, bullets, format_value, heading, paragraph, table, verdict_box
from masilc.reports.figures import analysis_figure, error_figure, signal_figure
from masilc.reports.page import figure, write_page
from masilc.results import summarize

__all__ = ["RUN_FIGURES", "run_parts", "run_verdict", "settings_rows", "decision_lines", "choice_reason", "write_run_report"]

#: Stop reasons that mean the run did not do what was asked.
BAD_STOPS = ("input_limit", "error_limit", "non_finite_input", "diverging", "supervision", "failed")


def _final(values) -> float | None:
    if values is None:
        return None
    arr = np.asarray(values, dtype=float)
    return float(arr[-1].max()) if arr.size else None


def _law_text(meta: Mapping[str, Any]) -> str | None:
    params = meta.get("law_params")
    law = meta.get("law")
    if isinstance(params, Mapping):
        rest = {k: v for k, v in params.items() if k != "kind"}
        inner = format_value(rest) if rest else ""
        return f"{law} ({inner})" if inner and law else (str(law) if law else inner or None)
    return None if law is None else str(law)


def choice_reason(value: Any) -> str | None:
    """A recorded law choice or identification reason as one line (a mapping's ``reason`` or ``text``)."""
    if value is None or value == "":
        return None
    if isinstance(value, Mapping):
        reason = value.get("reason") or value.get("text")
        return None if not reason else str(reason)
    return str(value)


def _law_dict_text(law: Any) -> str | None:
    if not isinstance(law, Mapping):
        return None if law is None else str(law)
    rest = {k: v for k, v in law.items() if k != "kind"}
    return f"{law.get('kind', '')} ({format_value(rest)})" if rest else str(law.get("kind", ""))


def _model_error_text(err: Any) -> str | None:
    """``law_choice["model_error"]``: the measured distance of the plant from the model, in one line."""
    if not isinstance(err, Mapping):
        return None if err is None else format_value(err)
    parts = []
    if err.get("relative") is not None:
        parts.append(f"relative {format_value(err['relative'])}" + (" (large)" if err.get("large") else ""))
    if err.get("validated_at") is not None:
        parts.append(f"validated at iteration {err['validated_at']}")
    if err.get("standard_error_max") is not None:
        parts.append(f"largest standard error of Ĝ {format_value(err['standard_error_max'])}")
    return "; ".join(parts) or None


def _choice_facts(choice: Any) -> tuple[list[tuple[str, Any]], list[str]]:
    """Facts and notes of ``metadata["law_choice"]``.

    A string (the reason), or a mapping with ``law``, ``reason``, ``notes``
    and, after a validation of the model, ``decisions``, ``first`` (the
    first choice) and ``model_error``.
    """
    if not isinstance(choice, Mapping):
        return [("law chosen because", choice_reason(choice))], []
    facts = [("law chosen", _law_dict_text(choice.get("law"))), ("law chosen because", choice_reason(choice))]
    first = choice.get("first")
    if isinstance(first, Mapping) and first.get("law") != choice.get("law"):
        facts.append(("first choice", f"{_law_dict_text(first.get('law'))}: {choice_reason(first) or ''}".rstrip(": ")))
    facts.append(("model error", _model_error_text(choice.get("model_error"))))
    notes = [str(n) for n in (choice.get("notes") or [])] + [str(d) for d in (choice.get("decisions") or [])]
    return facts, list(dict.fromkeys(notes))


def _deploy_fact(deploy: Mapping[str, Any]) -> str:
    """Message counts of a deployed run (``metadata["deploy"]``) in one line."""
    parts = []
    if "messages_sent" in deploy or "messages_received" in deploy:
        parts.append(f"messages sent {format_value(deploy.get('messages_sent'))}, received "
                     f"{format_value(deploy.get('messages_received'))}")
    ignored = deploy.get("ignored")
    if isinstance(ignored, Mapping) and any(ignored.values()):
        parts.append("ignored " + ", ".join(f"{k} {format_value(v)}" for k, v in ignored.items() if v))
    if isinstance(deploy.get("agents"), list):
        parts.append(f"{len(deploy['agents'])} agent processes")
    if deploy.get("restarts"):
        parts.append(f"restarts {format_value(deploy['restarts'])}")
    return "; ".join(parts) or format_value({k: v for k, v in deploy.items() if not isinstance(v, (list, Mapping))})


def decision_lines(meta: Mapping[str, Any]) -> list[str]:
    """Decisions recorded while running: ``metadata["supervision"]["decisions"]`` or ``metadata["decisions"]``.

    Each decision is a string or a mapping with ``k`` and ``text`` (or
    ``action``); other shapes are printed as ``key = value`` pairs.
    """
    found: list = []
    sup = meta.get("supervision")
    if isinstance(sup, Mapping):
        found += list(sup.get("decisions") or [])
    found += list(meta.get("decisions") or [])
    lines = []
    for d in found:
        if isinstance(d, Mapping):
            what = d.get("text") or d.get("action") or format_value({k: v for k, v in d.items() if k != "k"})
            lines.append(f"iteration {d['k']}: {what}" if d.get("k") is not None else str(what))
        else:
            lines.append(str(d))
    return lines


def run_verdict(summary: Mapping[str, Any], *, name: str, warnings: Sequence[str] = ()) -> Part:
    """The verdict box of a run from its ``summary.json`` data."""
    meta = summary.get("metadata") or {}
    choice_facts, choice_notes = _choice_facts(meta.get("law_choice"))
    true = _final(summary.get("true_error_max"))
    measured = _final(summary.get("error_max"))
    first = summary.get("true_error_max") or summary.get("error_max")
    initial = float(np.asarray(first[0], dtype=float).max()) if first else None
    ident, learn = summary.get("identification_trials"), summary.get("learning_trials")
    total = (ident or 0) + (learn or 0)
    stop = summary.get("stop_reason") or meta.get("stop_reason") or "completed"
    tol = meta.get("tolerance")
    shown = true if true is not None else measured
    kind = "true" if true is not None else "measured"
    headline = (f"{name}: max|e| {format_value(initial)} → {format_value(shown)} ({kind}) after "
                f"{summary.get('iterations')} iterations and {total:,} plant trials")
    if stop != "completed":
        headline += f"; stopped: {stop}"
    reached = None if tol is None or shown is None else shown <= tol
    ok = False if stop in BAD_STOPS else (reached if reached is not None else None)
    facts = [
        ("final max|e|, true (noise-free)", true),
        ("final max|e|, measured", measured),
        ("max|e| at iteration 0", initial),
        ("tolerance", None if tol is None else f"{format_value(tol)} ({'reached' if reached else 'not reached'})"),
        ("plant trials", f"{total:,} = {ident or 0:,} identification + {learn or 0:,} learning"),
        ("law", _law_text(meta)),
        *choice_facts,
        ("identification", summary.get("identification_method")),
        ("identification chosen because", choice_reason((summary.get("identification_details") or {}).get("reason"))),
        ("stopped", f"{stop}" + (f": {meta['stop_detail']}" if meta.get("stop_detail") else "")),
    ]
    sup = meta.get("supervision")
    if isinstance(sup, Mapping) and sup.get("enabled"):
        facts.append(("supervision", f"{sup.get('rejected_trials', 0)} trials rejected; running at the end: "
                                     f"{sup.get('law_now') or '—'}"))
    deploy = meta.get("deploy") or summary.get("deploy")
    if isinstance(deploy, Mapping):
        facts.append(("deployment", _deploy_fact(deploy)))
    warns = list(warnings) + [str(w) for w in (summary.get("warnings") or [])]
    notes = (summary.get("identification_diagnostics") or {}).get("notes") or []
    warns += [str(n) for n in notes]
    warns += [str(n) for n in summary.get("figure_notes") or []]     # PNG figures that could not be drawn
    return verdict_box(headline, facts, warnings=list(dict.fromkeys(warns)),
                       decisions=[f"law choice: {n}" for n in choice_notes] + decision_lines(meta), ok=ok)


#: Settings rows of a run: (label, where to find it in summary.json).
_SETTINGS = [
    ("scenario", ("name",)), ("source file", ("metadata", "source")), ("agents M", ("agents",)),
    ("horizon N", ("horizon",)), ("iterations K run", ("iterations",)),
    ("iterations K asked", ("iterations_requested",)), ("noise seed", ("metadata", "seed")),
    ("law", None), ("identification", ("identification_method",)), ("δ (identification step)", ("delta",)),
    ("Q (repeats)", ("repeats",)), ("tolerance", ("metadata", "tolerance")),
    ("input limit", ("metadata", "safeguards", "input_limit")),
    ("error limit", ("metadata", "safeguards", "error_limit")), ("signals kept", ("metadata", "keep")),
]


def _dig(data: Mapping[str, Any], path) -> Any:
    for key in path:
        if not isinstance(data, Mapping) or key not in data:
            return None
        data = data[key]
    return data


def settings_rows(summary: Mapping[str, Any]) -> list[dict]:
    """The settings of a run, one row each, no duplicates, no empty rows, numbers printed for reading."""
    meta = summary.get("metadata") or {}
    rows, seen = [], set()
    for label, path in _SETTINGS:
        value = _law_text(meta) if path is None else _dig(summary, path)
        if value is None or value == "" or value == []:
            continue
        if label == "iterations K asked" and value == summary.get("iterations"):
            continue
        rows.append({"setting": label, "value": format_value(value)})
        seen.add(path[-1] if path else "law")
    skip = seen | {"law", "law_params", "law_choice", "stop_reason", "stop_detail", "iterations_requested",
                   "identification_method", "delta_max", "safeguards", "supervision", "decisions", "deploy",
                   "scenario", "source", "seed", "repeats", "tolerance", "keep"}
    for k, v in meta.items():   # the rest of the metadata: scalars and short lists only, once each
        if k in skip or v is None or v == "" or isinstance(v, Mapping):
            continue
        rows.append({"setting": str(k), "value": format_value(v)})
    return rows


def _input_limit(summary: Mapping[str, Any]) -> float | None:
    v = _dig(summary, ("metadata", "safeguards", "input_limit"))
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else None


#: The figures of a run, in the order :func:`run_parts` draws them.
RUN_FIGURES = ("error", "errors", "inputs", "outputs", "analysis")


def run_parts(history, *, name: str, summary: Mapping[str, Any] | None = None, level: int = 2,
              output_iterations: Sequence[int] | None = None, lead: bool = True,
              figures: Sequence[str] = RUN_FIGURES) -> list[Part]:
    """The parts that describe one run: verdict, figures, analysis, settings.

    Parameters
    ----------
    history : History
    name : str
        User text (escaped).
    summary : dict, optional
        The run's ``summary.json`` data (:func:`masilc.results.summarize`);
        computed when not given.
    level : int
        Heading level of the run's sections.
    output_iterations : sequence of int, optional
        Iterations offered by the sliders (default: up to 41, evenly spaced).
    lead : bool
        Open with the verdict box.
    figures : sequence of str
        Which of :data:`RUN_FIGURES` to draw: the error per iteration,
        e(t), u(t), the outputs, the convergence figures (e.g. a page that
        already shows a run's errors and outputs elsewhere leaves them out).
    """
    unknown = set(figures) - set(RUN_FIGURES)
    if unknown:
        raise MasilcError(f"figures: unknown {sorted(unknown)} (known: {', '.join(RUN_FIGURES)})")
    s = summarize(history, name=name) if summary is None else summary
    parts: list[Part] = []
    if level > 2:
        parts.append(heading(name, level - 1))
    if lead:
        parts.append(run_verdict(s, name=name))
    if "error" in figures:
        parts += [heading(f"{name}: error per iteration", level),
                  figure(error_figure(history, title=f"{name}: max |e| over t, per iteration"),
                         caption="Log scale. Solid: measured; dashed: true (noise-free), when they differ.")]
    signals = [sig for sig in ("errors", "inputs", "outputs") if sig in figures]
    if signals:
        parts += [heading(f"{name}: signals over the trial", level),
                  paragraph("Choose the iteration with the slider under each figure.")]
    titles = {"errors": f"{name}: e(t)", "inputs": f"{name}: u(t)", "outputs": f"{name}: outputs against y_d"}
    for sig in signals:
        parts.append(figure(signal_figure(history, sig, output_iterations, title=titles[sig],
                                          limit=_input_limit(s) if sig == "inputs" else None)))
    if history.analysis is not None and "analysis" in figures:
        a = history.analysis.to_dict()
        parts += [heading(f"{name}: convergence figures from the identified data", level),
                  figure(analysis_figure(a, title=f"{name}: convergence figures"),
                         caption="Learning converges when ρ(T) < 1 and is monotone in the 2-norm when ‖T‖₂ < 1. "
                                 "Each bar is the distance from 1 (log scale), labelled with the value."),
                  table([{"figure": k, "value": v} for k, v in a.items() if k not in ("warnings", "bounds")],
                        ["figure", "value"], css_class="analysis")]
        bounds = a.get("bounds")
        if isinstance(bounds, Mapping) and bounds:
            parts.append(table([{"figure": k, "interval": format_value(v)} for k, v in bounds.items()],
                               ["figure", "interval"], caption="Certified intervals", css_class="analysis"))
        warns = list(a.get("warnings", ()))
        parts.append(bullets(warns, css_class="warnings") if warns else paragraph("No warnings from the analysis."))
    deploy = (s.get("metadata") or {}).get("deploy")
    if isinstance(deploy, Mapping) and isinstance(deploy.get("agents"), list) and deploy["agents"]:
        rows = [{"agent": a.get("agent"), "plant trials": a.get("plant_trials"),
                 "messages sent": (a.get("messages") or {}).get("sent"),
                 "messages received": (a.get("messages") or {}).get("received"),
                 "waiting (s)": a.get("wait_seconds_total"), "computing (s)": a.get("compute_seconds_total"),
                 "stop": a.get("stop_reason")} for a in deploy["agents"] if isinstance(a, Mapping)]
        parts += [heading(f"{name}: deployed agents", level), table(rows)]
    parts += [heading(f"{name}: settings", level),
              table(settings_rows(s), ["setting", "value"], css_class="settings")]
    return parts


def write_run_report(history, path, *, name: str, summary: Mapping[str, Any] | None = None,
                     plotlyjs: str = "inline") -> Path:
    """``report.html`` of one run (``masilc run``): verdict, figures, analysis, settings."""
    return write_page(path, f"masilc run: {name}", run_parts(history, name=name, summary=summary),
                      plotlyjs=plotlyjs)
