"""``masilc robustness``: how each law fares as a fault gets stronger.

For every fault intensity of a sweep (packet loss on every link: 0, 10,
20, 30 %; an initial-state shift of std 0, 0.01, 0.05 in every state) and
every chosen law, the scenario runs from scratch (identification included,
on a plant with the fault, the same noise seed for all) and the table
records the true (noise-free) max|e| at the last iteration, its floor
(the lowest true max|e| over the last ten iterations: at most the final
value, and equal to it while the error still falls), and the plant trials
spent until the true max|e| first reaches the tolerance (None: never).
A run that fails (e.g. an identification the fault has made unusable) is
a row with ``error``, its reason, shown as failed in every output.

The tolerance is the one given, else the scenario's, else 1 % of
max |y_d| (:data:`RELATIVE_TOLERANCE`): a fixed 1e-3 would say nothing of
a reference of another size (the paper's Example 1 with its law at
K = 40 ends at 3.9e-3 = 0.35 % of max |y_d| without any fault).  Faults
other than the swept one keep the scenario's ``[faults]`` values; the
packet-loss sweep keeps the scenario's policy (``hold`` if it has none).

Writes ``robustness.json``, ``robustness.md`` and ``robustness.png``
(final true error and trials to tolerance against the intensity, one line
per law and fault), each atomically.
"""

from __future__ import annotations

import dataclasses
import json
import warnings
from pathlib import Path

import numpy as np

from masilc._io import atomic_write
from masilc._validation import finite_or_none
from masilc.compare import law_row
from masilc.errors import ConvergenceWarning, MasilcError
from masilc.experiment import experiment
from masilc.scenario_faults import FaultSpec
from masilc.system.faults import InitialShift

__all__ = ["SWEEPS", "RELATIVE_TOLERANCE", "FLOOR_WINDOW", "robustness", "robustness_markdown", "parse_sweeps",
           "default_tolerance"]

#: Default tolerance, as a fraction of max |y_d|, when neither the command nor the scenario sets one.
RELATIVE_TOLERANCE = 0.01

#: Iterations over which the floor of the true error is taken.
FLOOR_WINDOW = 10

#: The default intensities of each sweep.
SWEEPS = {"packet_loss": (0.0, 0.1, 0.2, 0.3), "initial_shift": (0.0, 0.01, 0.05)}


def parse_sweeps(text: str | None) -> dict:
    """``"packet_loss,initial_shift"`` or ``"packet_loss=0:0.5:0.9"`` -> {fault: levels}."""
    if text is None:
        return dict(SWEEPS)
    out = {}
    for item in text.split(","):
        name, sep, levels = item.strip().partition("=")
        if name not in SWEEPS:
            raise MasilcError(f"--faults: unknown fault {name!r} (sweepable: {', '.join(SWEEPS)})")
        if sep:
            try:
                vals = tuple(float(v) for v in levels.split(":"))
            except ValueError:
                raise MasilcError(f"--faults: {name}: levels must be numbers separated by ':', got {levels!r}") from None
            if not vals or any(not np.isfinite(v) or v < 0 for v in vals):
                raise MasilcError(f"--faults: {name}: levels must be finite and >= 0, got {levels!r}")
            if name == "packet_loss" and any(v > 1 for v in vals):
                raise MasilcError(f"--faults: packet_loss: a probability must lie in [0, 1], got {levels!r}")
        else:
            vals = SWEEPS[name]
        out[name] = vals
    return out


def default_tolerance(scenario, tolerance: float | None = None) -> tuple[float, str]:
    """(tolerance, why): the given one, the scenario's, or :data:`RELATIVE_TOLERANCE` of max |y_d|."""
    if tolerance is not None:
        return float(tolerance), "given with --tolerance"
    if scenario.tolerance is not None:
        return float(scenario.tolerance), "the scenario's tolerance"
    peak = float(np.max(np.abs(scenario.reference)))
    if not peak > 0:
        return 1e-3, "1e-3 (y_d is zero)"
    return RELATIVE_TOLERANCE * peak, f"{100 * RELATIVE_TOLERANCE:g} % of max |y_d| = {peak:.4g}"


def _with_fault(scenario, fault: str, level: float):
    """The scenario with one fault set to ``level`` (the others as in its [faults] table)."""
    spec = scenario.faults or FaultSpec(seed=scenario.seed if scenario.seed is not None else 0)
    if fault == "packet_loss":
        net = dict(spec.network)
        net["packet_loss"] = level
        net.pop("leader_loss", None)
        net.setdefault("policy", "hold")
        spec = dataclasses.replace(spec, network=net)
    else:
        plant = dict(spec.plant)
        plant.pop("initial_shift", None)
        if level > 0:
            plant["initial_shift"] = InitialShift(std=level)
        spec = dataclasses.replace(spec, plant=plant)
    return dataclasses.replace(scenario, faults=spec)


def _run(scenario, law, *, seed, iterations):
    return experiment(scenario, law, iterations=iterations, seed=seed).run(stop_at_tolerance=False, analysis=False)


def robustness(scenario, laws, out_dir, *, sweeps: dict | None = None, iterations: int | None = None,
               seed: int | None = None, tolerance: float | None = None, progress=None) -> dict:
    """Run the sweep and write the table and the figure into ``out_dir`` (module doc).

    Parameters
    ----------
    scenario : Scenario
    laws : list of (str, Law)
        (label, law) pairs, as :func:`masilc.compare.parse_law_list` gives them.
    sweeps : dict, optional
        {fault: levels}; :data:`SWEEPS` by default.
    iterations, seed, tolerance : optional
        Override the scenario's K, noise seed and tolerance (default:
        :func:`default_tolerance`).
    progress : callable, optional
        ``progress(text)`` before each run: ``"[i/n] fault = level, law"``.
    """
    from masilc.plotting import draw   # start-up: plotting loads matplotlib, only where a figure is drawn

    sweeps = dict(SWEEPS) if sweeps is None else sweeps
    K = scenario.iterations if iterations is None else iterations
    tol, tol_reason = default_tolerance(scenario, tolerance)
    given, seed = seed, scenario.seed if seed is None else seed   # a given seed also sets the faults' draws
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise MasilcError(f"--out: {out} exists and is not a directory")
    rows = []
    n_runs = sum(len(levels) for levels in sweeps.values()) * len(laws)
    for fault, levels in sweeps.items():
        for level in levels:
            sc = _with_fault(scenario, fault, float(level))
            for label, law in laws:
                if progress is not None:
                    progress(f"[{len(rows) + 1}/{n_runs}] {fault} = {level:g}, {label}")
                try:
                    with warnings.catch_warnings():
                        warnings.simplefilter("ignore", ConvergenceWarning)
                        hist = _run(sc, law, seed=given, iterations=K)
                except MasilcError as exc:  # e.g. identification the fault has made unusable: record, go on
                    rows.append({"fault": fault, "level": float(level), "law": label,
                                 "error_max_final_true": None, "error_floor_true": None,
                                 "trials_to_tolerance": None, "identification_trials": None,
                                 "iterations": 0, "stop_reason": "failed", "error": str(exc)})
                    continue
                row = law_row(label, hist, tol)
                true = hist.true_error_max.max(axis=1)
                rows.append({"fault": fault, "level": float(level), "law": label,
                             "error_max_final_true": row["error_max_final_true"],
                             "error_floor_true": finite_or_none(np.min(true[-min(FLOOR_WINDOW, true.size):])),
                             "trials_to_tolerance": row["trials_to_tolerance"],
                             "identification_trials": row["identification_trials"],
                             "iterations": row["iterations"], "stop_reason": row["stop_reason"]})
    if rows and all(r.get("error") for r in rows):
        raise MasilcError(f"robustness: every run failed, nothing to compare ({rows[0]['fault']} = "
                          f"{rows[0]['level']:g}, {rows[0]['law']}: {rows[0]['error']})")
    result = {"scenario": scenario.name, "source": scenario.source, "seed": seed, "iterations": K,
              "tolerance": tol, "tolerance_reason": tol_reason, "laws": [label for label, _ in laws],
              "sweeps": {k: [float(v) for v in vals] for k, vals in sweeps.items()}, "rows": rows}
    out.mkdir(parents=True, exist_ok=True)

    def write_tables():
        text = json.dumps(result, indent=1, allow_nan=False)
        atomic_write(out / "robustness.json", lambda fh: fh.write(text.encode("utf-8")))
        md = robustness_markdown(result)
        atomic_write(out / "robustness.md", lambda fh: fh.write(md.encode("utf-8")))

    write_tables()   # the results first; the figure cannot cost them
    note = draw(_figure, out / "robustness.png", result)
    if note is not None:
        result["figure_notes"] = [note]
        write_tables()
    return result


def _fmt(x) -> str:
    if x is None:
        return "never"
    if isinstance(x, float):
        return f"{x:.3g}"
    return str(x)


def robustness_markdown(result: dict) -> str:
    """The table of a :func:`robustness` result as Markdown."""
    lines = [f"# Robustness of {result['scenario']}", "",
             f"K = {result['iterations']} learning iterations, noise seed {result['seed']}, tolerance "
             f"{result['tolerance']:.4g} on the true (noise-free) max|e|"
             + (f" ({result['tolerance_reason']})" if result.get("tolerance_reason") else "")
             + "; trials include identification.", ""]
    for fault in result["sweeps"]:
        unit = "probability per link and trial" if fault == "packet_loss" else "std per state and trial"
        lines += [f"## {fault} ({unit})", "",
                  "| level | law | final true max abs e | floor (lowest of last 10) | trials to tolerance |",
                  "|---|---|---|---|---|"]
        for r in result["rows"]:
            if r["fault"] == fault:
                final = "failed" if r.get("error") else _fmt(r["error_max_final_true"])
                lines.append(f"| {r['level']:g} | {r['law']} | {final} | "
                             f"{_fmt(r['error_floor_true'])} | {_fmt(r['trials_to_tolerance'])} |")
        lines.append("")
        lines += [f"- {r['fault']} = {r['level']:g}, {r['law']} failed: {r['error']}"
                  for r in result["rows"] if r["fault"] == fault and r.get("error")]
    lines += [f"Figure: {note}." for note in result.get("figure_notes", ())]
    return "\n".join(lines)


def _figure(result: dict, path) -> None:
    """Per fault: final true error and trials to tolerance against the intensity, failed points marked."""
    from matplotlib.figure import Figure   # start-up: matplotlib is loaded only where a figure is drawn

    # start-up: plotting loads matplotlib, only where a figure is drawn
    from masilc.plotting import drawable, plain, save_figure

    faults = list(result["sweeps"])
    fig = Figure(figsize=(10.0, 3.8 * len(faults)), layout="constrained")
    axes = fig.subplots(len(faults), 2, squeeze=False)
    tol = result["tolerance"]
    for row, fault in enumerate(faults):
        ax_e, ax_t = axes[row]
        mine = [r for r in result["rows"] if r["fault"] == fault]
        reached = any(r["trials_to_tolerance"] is not None for r in mine if not r.get("error"))
        for i, law in enumerate(result["laws"]):
            pts = [r for r in mine if r["law"] == law]
            good = [r for r in pts if not r.get("error")]
            x = [r["level"] for r in good]
            finals = [np.nan if r["error_max_final_true"] is None else r["error_max_final_true"] for r in good]
            ax_e.plot(x, drawable(finals), marker="o", color=f"C{i}", label=plain(law))
            if reached:
                trials = [np.nan if r["trials_to_tolerance"] is None else r["trials_to_tolerance"] for r in good]
                ax_t.plot(x, trials, marker="o", color=f"C{i}", label=plain(law))
            bad = [r["level"] for r in pts if r.get("error")]
            if bad:
                ax_e.plot(bad, [0.02] * len(bad), "x", color="C3", ms=10, mew=2,
                          transform=ax_e.get_xaxis_transform(), label=f"{plain(law)}: failed")
        ax_e.set_yscale("log")
        ax_e.axhline(tol, color="k", ls=":", lw=1, label=f"tolerance {tol:.3g}")
        ax_e.set_xlabel(f"{fault} intensity")
        ax_e.set_ylabel(r"true $\max_{j,t}|e_{j,K}(t)|$ at the last iteration")
        ax_e.set_title(f"{fault}: error at K", fontsize="medium")
        ax_t.set_xlabel(f"{fault} intensity")
        ax_t.set_ylabel("plant trials to tolerance")
        ax_t.set_title(f"{fault}: trials until max|e| <= {tol:.3g}", fontsize="medium")
        if not reached:
            levels = result["sweeps"][fault]
            ax_t.set_xlim(ax_e.get_xlim() if len(levels) > 1 else (min(levels) - 0.5, max(levels) + 0.5))
            ax_t.text(0.5, 0.5, f"no run reached the tolerance\nwithin K = {result['iterations']} iterations",
                      ha="center", va="center", transform=ax_t.transAxes, color="0.3")
            ax_t.set_yticks([])
        for ax in (ax_e, ax_t):
            ax.grid(True, alpha=0.3)
            if ax.get_legend_handles_labels()[0]:
                ax.legend(fontsize="small")
    n_failed = sum(bool(r.get("error")) for r in result["rows"])
    note = f"; x: {n_failed} failed run(s), reasons in robustness.md" if n_failed else ""
    fig.suptitle(f"Robustness, K = {result['iterations']}{note}")
    save_figure(fig, path)
