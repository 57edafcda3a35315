"""``masilc compare``: several learning laws on the same plant, costed in plant trials.

Each law runs on a fresh copy of the scenario's simulated plant with the
same noise seed, with the scenario's ``[identification]`` (a model-free
law, ``needs = "none"``, runs no identification: ``method = "none"``) and
``[safety]``.  Every plant trial is counted, identification included:
iteration k of a run is measured after ``identification_trials + k``
trials when the identification's base trial is reused as iteration 0, and
after ``k + 1`` trials without identification.

The table (``comparison.json``, ``comparison.md``) has, per law: the
identification method and trials, the learning trials, the total plant
trials until the true (noise-free) max|e| first reaches the tolerance,
max|e| at the last iteration (true and measured), the peak/initial ratio
of the true max|e|, the largest input sent while learning, whether the
true ‖e_k‖₂ never rose, why the run stopped, and how many trials the
supervisor took back (:mod:`masilc.running.supervision`; its decisions are
listed under the table and kept in ``comparison.json``).  One figure
(``comparison.png``): true max|e| against cumulative plant trials, log scale.
"""

from __future__ import annotations

import dataclasses
import math
import re
import warnings
from pathlib import Path

import numpy as np

from masilc._io import atomic_write
from masilc._text import printable
from masilc._validation import MAX_MAGNITUDE, describe, finite_or_none
from masilc.errors import ConvergenceWarning, MasilcError
from masilc.experiment import experiment
from masilc.laws.base import available_laws, law_class, make_law
from masilc.results import write_json
from masilc.running.supervision import decision_lines, summary_text
from masilc.system.plant import run_trials

__all__ = ["compare", "parse_law_list", "law_row", "cumulative_trials"]

#: Relative slack when deciding that ‖e_k‖₂ did not rise (rounding only).
MONOTONE_SLACK = 1e-9


def _law_value(item: str, key: str, text: str, numeric: bool = False):
    """One ``name=value`` of ``--laws``, typed: an integer, a number, a law kind, a ``+``-list, or a string.

    Numbers are held to the scenario file's rule: finite and at most
    :data:`~masilc._validation.MAX_MAGNITUDE` in magnitude; ``numeric``: the
    parameter is a number (its field is annotated ``float`` or ``int``).
    """
    where = f"--laws: {printable(item, 60)}: {key}"
    if not text:
        raise MasilcError(f"{where}: no value after '='")
    if "+" in text and not text.lstrip("+-").replace(".", "", 1).replace("e", "", 1).isdigit():
        return [_law_value(item, key, part, numeric) for part in text.split("+")]
    number = None
    if _INTEGER.fullmatch(text):
        if len(text.lstrip("+-")) > 101:
            raise MasilcError(f"{where}: {describe(text)} is beyond the magnitude limit {MAX_MAGNITUDE:g}")
        number = int(text)
    else:
        try:
            number = float(text)
        except ValueError:
            pass
    if number is None:
        if key == "base" and text in available_laws():
            return {"kind": text}          # an inner law, built by the registry
        if numeric:
            raise MasilcError(f"--laws: {item.split(':')[0]}:{key} expects a number, got {describe(text)}")
        return text
    if not math.isfinite(number):
        raise MasilcError(f"{where}: expected a finite number, got {describe(text)}")
    if abs(number) > MAX_MAGNITUDE:
        raise MasilcError(f"{where}: {describe(text)} is beyond the magnitude limit {MAX_MAGNITUDE:g}")
    return number


_INTEGER = re.compile(r"[+-]?[0-9]+")


def parse_law_list(text: str, *, iterations: int, tolerance: float | None) -> list:
    """Laws from ``"paper,p-type:gain=2,norm-optimal:weight=0.01,averaged:start=5,auto"``.

    Each item is a registered law kind, optionally followed by
    ``:name=value`` parameters of that law: an integer (``start=5``), a
    number (finite, at most 1e100 in magnitude, as in a scenario file), a
    law kind for ``base``, a list joined by ``+``
    (``auto:families=paper+norm-optimal``) or a string.  A parameter given
    twice is refused.  ``auto`` gets the run's iterations and tolerance,
    and ``averaged`` runs its average at the run's last iteration
    (``final``), unless they are given.
    """
    if not isinstance(text, str) or not text.strip():
        raise MasilcError("--laws: give a comma-separated list of laws, e.g. paper,p-type,auto")
    laws = []
    for item in text.split(","):
        item = item.strip()
        if not item:
            raise MasilcError(f"--laws: empty item in {text!r}")
        kind, *params = item.split(":")
        if kind not in available_laws():
            raise MasilcError(f"--laws: unknown law {kind!r} (available: {', '.join(available_laws())})")
        fields = {f.name: str(f.type) for f in dataclasses.fields(law_class(kind))}
        kwargs = {}
        for p in params:
            key, sep, value = p.partition("=")
            if not sep or not key:
                raise MasilcError(f"--laws: expected name=value after {kind!r}, got {p!r}")
            if key in kwargs:
                raise MasilcError(f"--laws: {printable(item, 60)}: {key} is given twice")
            kwargs[key] = _law_value(item, key, value, fields.get(key) in ("float", "int"))
        if kind == "auto":
            kwargs.setdefault("iterations", iterations)
            if tolerance is not None:
                kwargs.setdefault("tolerance", tolerance)
        if kind == "averaged":   # as in a [law] table: the average runs at the last iteration
            kwargs.setdefault("final", max(int(iterations), 1))
        try:
            law = make_law(kind, **kwargs)
        except MasilcError as exc:
            raise MasilcError(f"--laws: {printable(item, 60)}: {exc}") from None
        except (TypeError, ValueError, AttributeError, OverflowError) as exc:  # a value of the wrong kind
            raise MasilcError(f"--laws: {printable(item, 60)}: a parameter has the wrong type or value "
                              f"({printable(exc, 120)})") from None
        laws.append((item, law))
    names = [n for n, _ in laws]
    if len(set(names)) != len(names):
        raise MasilcError(f"--laws: a law is listed twice in {text!r}")
    return laws


def cumulative_trials(history) -> np.ndarray:
    """Plant trials spent when each iteration k = 0..K was measured, ``(K+1,)``."""
    K = history.iterations
    first = history.identification_trials + history.learning_trials - K
    return first + np.arange(K + 1)


def law_row(name: str, history, tolerance: float | None) -> dict:
    """One row of the comparison table from a run's history (see the module doc)."""
    true = history.true_error_max
    if true is None:
        raise MasilcError("compare: the plant gives no noise-free outputs")
    emax = true.max(axis=1)
    measured = history.error_max.max(axis=1)
    cum = cumulative_trials(history)
    reached = np.flatnonzero(emax <= tolerance) if tolerance is not None else np.array([], int)
    norms = np.linalg.norm(history.true_errors.reshape(emax.shape[0], -1), axis=1)
    monotone = bool(np.all(np.diff(norms) <= MONOTONE_SLACK * norms[:-1]))
    ident = history.identification
    meta = history.metadata
    return {
        "law": name,
        "kind": meta.get("law"),
        "law_params": meta.get("law_params"),
        "identification_method": ident.method,
        "identification_trials": int(ident.trials),
        "learning_trials": int(history.learning_trials),
        "total_trials": int(ident.trials + history.learning_trials),
        "trials_to_tolerance": int(cum[reached[0]]) if reached.size else None,
        "iterations": int(history.iterations),
        "error_max_final_true": finite_or_none(emax[-1]),
        "error_max_final_measured": finite_or_none(measured[-1]),
        "error_max_initial_true": finite_or_none(emax[0]),
        "peak_ratio": finite_or_none(emax.max() / emax[0]) if emax[0] > 0 else None,
        "input_max": finite_or_none(np.abs(history.inputs).max()),
        "monotone": monotone,
        "stop_reason": meta.get("stop_reason"),
        "stop_detail": meta.get("stop_detail", ""),
        "supervision": summary_text(meta.get("supervision")),
        "taken_back": (meta.get("supervision") or {}).get("rejected_trials"),
        "supervision_decisions": decision_lines(meta.get("supervision")),
        "identification_reason": (ident.details or {}).get("reason"),
        "law_choice": meta.get("law_choice"),
        "curve": {"trials": cum.tolist(), "true_error_max": [finite_or_none(v) for v in emax]},
    }


def _run_one(scenario, law, *, seed, iterations, spec=None, supervision=None):
    exp = experiment(scenario, law, iterations=iterations, seed=seed, identification=spec, supervision=supervision)
    plant = exp.plant()
    camp = exp.campaign(stop_at_tolerance=False, analysis=False)
    while not camp.done:
        camp.record(run_trials(plant, camp.pending_inputs()))
    hist = camp.history(run_trials(plant, camp.inputs_so_far(), noise_free=True))
    rec = getattr(camp.law_state, "recommendation", None)
    if rec is not None and getattr(rec, "reason", None):
        hist.metadata["law_choice"] = rec.reason
    return hist


def compare(scenario, laws, out_dir, *, iterations: int | None = None, seed: int | None = None,
            tolerance: float | None = None, progress=None, identification: dict | None = None,
            title: str | None = None, supervision: dict | None = None) -> dict:
    """Run each law on the scenario's plant and write the comparison files.

    Parameters
    ----------
    scenario : Scenario
    laws : list of (str, Law)
        (name, law) pairs from :func:`parse_law_list`.
    out_dir : path
    iterations : int, optional
        K (default: the scenario's).
    seed : int, optional
        Noise seed, the same for every law (default: the scenario's).
    tolerance : float, optional
        For "trials to tolerance" (default: the scenario's tolerance, else 1e-3).
    progress : callable, optional
        ``progress(text)`` before each law: ``"[i/n] name"``.
    identification : dict, optional
        Per law name, an :class:`~masilc.identification.spec.IdentificationSpec`
        to use instead of the scenario's.
    title : str, optional
        Heading of ``comparison.md``.
    supervision : dict, optional
        Per law name, a :class:`~masilc.running.supervision.Supervision` (or
        False) instead of the scenario's ``[supervision]``.

    Returns
    -------
    dict
        The content of ``comparison.json``.
    """
    K = scenario.iterations if iterations is None else int(iterations)
    given, seed = seed, scenario.seed if seed is None else seed   # a given seed also sets the faults' draws
    tol = tolerance if tolerance is not None else (scenario.tolerance if scenario.tolerance else 1e-3)
    out = Path(out_dir)
    rows = []
    for i, (name, law) in enumerate(laws, 1):
        if progress is not None:
            progress(f"[{i}/{len(laws)}] {name}")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ConvergenceWarning)
            try:
                hist = _run_one(scenario, law, seed=given, iterations=K,
                                spec=(identification or {}).get(name),
                                supervision=(supervision or {}).get(name))
            except MasilcError as exc:
                rows.append({"law": name, "kind": law.name, "failed": str(exc), "stop_reason": "failed"})
                continue
        rows.append(law_row(name, hist, tol))
    if rows and all("failed" in r for r in rows):
        raise MasilcError(f"compare: every law failed, nothing to compare ({rows[0]['law']}: {rows[0]['failed']})")
    result = {"scenario": scenario.name, "title": title or f"Comparison of learning laws: {scenario.name}",
              "source": scenario.source, "seed": seed, "iterations": K,
              "tolerance": tol, "safeguards": scenario.safeguards.to_dict(), "laws": rows}
    write_comparison(result, out)
    return result


def write_comparison(result: dict, out_dir) -> None:
    """Write ``comparison.json``, ``comparison.md`` and ``comparison.png`` of a result shaped as :func:`compare`'s."""
    # start-up: plotting loads matplotlib, only where a figure is drawn
    from masilc.plotting import draw, plain, plot_cost_curves

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)

    def write_tables():
        write_json(result, out / "comparison.json")
        text = comparison_markdown(result)
        atomic_write(out / "comparison.md", lambda fh: fh.write(text), binary=False)

    write_tables()   # the results first; the figure cannot cost them
    curves = {plain(r["law"]): (np.array(r["curve"]["trials"]), np.array(r["curve"]["true_error_max"]))
              for r in result["laws"] if "curve" in r}
    note = draw(plot_cost_curves, out / "comparison.png", curves, tolerance=result["tolerance"],
                title=f"{plain(result['scenario'])}: true max|e| against plant trials (identification included)")
    if note is not None:
        result["figure_notes"] = [note]
        write_tables()


def _fmt(x) -> str:
    if x is None:
        return "—"
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, float):
        return f"{x:.3g}"
    return str(x)


def comparison_markdown(result: dict) -> str:
    """The table of ``comparison.json`` as markdown."""
    tol = result["tolerance"]
    lines = [
        f"# {result.get('title', 'Comparison of learning laws: ' + result['scenario'])}",
        "",
        f"Same plant and noise seed ({result['seed']}) for every law; {result['iterations']} learning iterations; "
        f"every plant trial counted, identification included. Errors are max_j,t |e|; \"true\" is noise-free.",
        "",
        f"| law | identification | ident. trials | learning trials | total trials to max\\|e\\| <= {tol:g} | "
        "max\\|e\\| at K, true | max\\|e\\| at K, measured | peak / initial | max\\|u\\| | monotone | stop | taken back |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in result["laws"]:
        if "failed" in r:
            lines.append(f"| {r['law']} | — | — | — | — | — | — | — | — | — | failed: {r['failed']} | — |")
            continue
        cells = [r["law"], r["identification_method"], r["identification_trials"], r["learning_trials"],
                 r["trials_to_tolerance"] if r["trials_to_tolerance"] is not None else "not reached",
                 r["error_max_final_true"], r["error_max_final_measured"], r["peak_ratio"], r["input_max"],
                 r["monotone"], r["stop_reason"], "off" if r.get("taken_back") is None else r["taken_back"]]
        lines.append("| " + " | ".join(_fmt(c).replace("|", "\\|") for c in cells) + " |")
    lines += [""]
    for r in result["laws"]:
        if r.get("identification_reason"):
            lines.append(f"- {r['law']}, identification: {r['identification_reason']}")
        if r.get("law_choice"):
            lines.append(f"- {r['law']}, law: {r['law_choice']}")
        if r.get("stop_detail"):
            lines.append(f"- {r['law']}, stopped: {r['stop_detail']}")
        if r.get("supervision") and r["supervision"] != "off":
            lines.append(f"- {r['law']}, supervision {r['supervision']}")
            lines += [f"  - {text}" for text in decision_lines({"enabled": True, "decisions": [
                {"text": t} for t in r.get("supervision_decisions", [])]}, limit=5)]
    notes = result.get("figure_notes")
    lines += ["", "Figure: " + ("; ".join(notes) + "." if notes else
                                "`comparison.png` (true max|e| against cumulative plant trials, log scale)."), ""]
    return "\n".join(lines)
