"""Result files of a run: ``summary.json``, ``history.npz`` and PNG figures.

Every file is written atomically (to a temporary file, then renamed), so a
reader never finds a half-written ``summary.json``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from masilc._io import ResultSet, atomic_write
from masilc.errors import MasilcError
from masilc.running.history import History
from masilc.plotting import draw, plain, plot_identified_iocp, plot_outputs, plot_tracking_error

__all__ = ["summarize", "write_json", "write_run_outputs"]


def _rows(arr) -> list | None:
    """Nested lists of floats; a value beyond the float range (a diverged run) is None, as JSON has no inf."""
    if arr is None:
        return None
    a = np.asarray(arr, dtype=float)
    if np.all(np.isfinite(a)):
        return a.tolist()
    return np.where(np.isfinite(a), a, None).tolist()


def summarize(history: History, *, name: str) -> dict:
    """The facts of a run as plain JSON-able data (the ``summary.json`` of ``masilc run``)."""
    ident = history.identification
    M, N = history.inputs.shape[1:]
    summary = {
        "name": name,
        "agents": M,
        "horizon": N,
        "iterations": history.iterations,
        "iterations_requested": history.metadata.get("iterations_requested", history.iterations),
        "stop_reason": history.metadata.get("stop_reason", "completed"),
    }
    if history.analysis is not None:
        summary.update(history.analysis.to_dict())
    summary.update({
        "identification_method": ident.method,
        "identification_trials": ident.trials,
        "learning_trials": history.learning_trials,
    })
    if ident.iocp is not None:
        summary.update({
            "delta": _rows(ident.delta[0]) if np.all(ident.delta == ident.delta[0]) else _rows(ident.delta),
            "repeats": ident.repeats,
            "iocp": _rows(ident.iocp),
        })
    if ident.details:
        summary["identification_details"] = ident.details
    if ident.variance is not None:
        summary["iocp_variance"] = _rows(ident.variance)
    if ident.diagnostics is not None:
        summary["identification_diagnostics"] = ident.diagnostics
    summary["error_max"] = _rows(history.error_max)
    if history.true_error_max is not None:
        summary["true_error_max"] = _rows(history.true_error_max)
    summary["final_error_max"] = _rows(history.error_max[-1])
    summary["metadata"] = history.metadata
    return summary


def write_json(data: dict, path) -> Path:
    """Write strict JSON (no NaN/inf) atomically."""
    try:
        text = json.dumps(data, indent=2, allow_nan=False)
    except ValueError as exc:
        raise MasilcError(f"{path}: result holds a non-finite number ({exc})") from None
    return atomic_write(path, lambda fh: fh.write(text + "\n"), binary=False)


def write_run_outputs(history: History, out_dir, *, name: str, output_iterations=(5, None),
                      result_set: ResultSet | None = None, publish: bool = True, also=None) -> dict:
    """Write summary.json, history.npz and figures into ``out_dir``, as one set; return the summary.

    The files are written into a staging folder beside ``out_dir`` and
    published together (:class:`masilc._io.ResultSet`): a reader finds the
    old set or the whole new one, never a mix, and an error leaves
    ``out_dir`` as it was.  ``result_set`` is a set claimed earlier (the CLI
    claims it before computing, so an unwritable folder is found first).
    With ``publish=False`` the files go straight into ``out_dir``, a folder
    that is itself part of a staged set (as in :func:`masilc.reproduce.reproduce`).

    ``output_iterations`` lists the iterations whose outputs are plotted
    (``None`` = the last one).  ``also(folder, summary)``, if given, writes
    further files of the set into ``folder`` before it is published.
    """
    if not publish:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        return _write_files(history, out, name, output_iterations)
    rs = result_set if result_set is not None else ResultSet(out_dir).claim()
    try:
        try:
            summary = _write_files(history, rs.path(""), name, output_iterations)
            if also is not None:
                also(rs.path(""), summary)
        except OSError as exc:
            raise rs.translate(exc) from None
        rs.publish()
    finally:
        rs.release()
    return summary


def _write_files(history: History, out: Path, name: str, output_iterations) -> dict:
    """The data first (history.npz), then each figure through :func:`masilc.plotting.draw` (one that
    cannot be drawn is left out and noted in ``summary["figure_notes"]``), then summary.json."""
    summary = summarize(history, name=name)
    history.save(out / "history.npz")
    files = ["summary.json", "history.npz"]
    notes = []

    def figure(plot, file, *args, **kwargs):
        note = draw(plot, out / file, *args, **kwargs)
        if note is None:
            files.append(file)
        else:
            notes.append(note)

    figure(plot_tracking_error, "tracking_error.png", history, title=f"{plain(name)}: tracking error")
    kept = set(int(k) for k in history.kept_iterations)
    ks = sorted({history.iterations if k is None else min(k, history.iterations) for k in output_iterations} & kept) \
        or [int(max(kept))]
    figure(plot_outputs, "outputs.png", history, ks, title=plain(name))
    if history.identification.iocp is not None:
        figure(plot_identified_iocp, "iocp.png", history)
    summary["files"] = files
    if notes:
        summary["figure_notes"] = notes
    write_json(summary, out / "summary.json")
    return summary
