"""One point of a study: the scenario with its overrides, run as ``masilc run`` runs it."""

from __future__ import annotations

import time
import traceback
import warnings

import numpy as np

from masilc.errors import ConvergenceWarning, MasilcError
from masilc.experiment import experiment
from masilc.scenario import parse_scenario
from masilc.study.spec import apply_overrides, point_id
from masilc.system.simulator import set_kernel_threads

__all__ = ["run_point", "run_scenario", "point_row"]


def run_scenario(scenario, seed=None, iterations=None, callback=None):
    """The run of ``masilc run SCENARIO [--seed S] [--iterations K]``: returns its History."""
    return experiment(scenario, iterations=iterations, seed=seed).run(callback=callback)


def _finite(x) -> float | None:
    x = float(x)
    return x if np.isfinite(x) else None


def point_row(scenario, history, seconds: float) -> dict:
    """The summary figures of a finished point (the columns of the results table)."""
    em = history.error_max.max(axis=1)
    true = history.true_error_max
    ident = history.identification
    row = {
        "final_error_max": _finite(em[-1]),
        "final_true_error_max": None if true is None else _finite(true[-1].max()),
        "initial_error_max": _finite(em[0]),
        "best_error_max": _finite(em.min()),
        "iocp_max_abs_error": None,
        "rho": None, "spectral_radius": None, "asymptotic_rate": None, "monotonic_norm": None,
        "iterations": int(history.iterations),
        "iterations_run": int(history.iterations),
        "identification_trials": int(ident.trials),
        "learning_trials": int(history.learning_trials),
        "stop_reason": str(history.metadata.get("stop_reason", "")),
        "seconds": float(seconds),
    }
    if ident.iocp is not None and all(hasattr(a, "iocp") for a in scenario.agents):
        true_iocp = np.stack([a.iocp(scenario.horizon) for a in scenario.agents])
        row["iocp_max_abs_error"] = _finite(np.abs(ident.iocp - true_iocp).max())
    if history.analysis is not None:
        a = history.analysis
        row.update(rho=_finite(a.rho), spectral_radius=_finite(a.spectral_radius),
                   asymptotic_rate=_finite(a.asymptotic_rate), monotonic_norm=_finite(a.monotonic_norm))
    else:   # no identified data (a model-free law): the graph's figures still hold
        row.update(rho=_finite(scenario.topology.rho), spectral_radius=_finite(scenario.topology.spectral_radius))
    return row


def run_point(base_data: dict, base_source: str, point: dict, *, threads: int | None = 1) -> dict:
    """Run one point; never raises: a failure is a row with ``status = "error"`` and the message.

    Parameters
    ----------
    base_data : dict
        The base scenario's TOML content.
    base_source : str
        Where it came from (for messages).
    point : dict
        ``{dotted key: value}`` (``seed`` and ``iterations`` are run settings).
    threads : int or None
        Threads of the simulator kernel in this process (1 in a Dask worker,
        so that workers do not oversubscribe the cores).
    """
    if threads is not None:
        set_kernel_threads(threads)
    row = {"point": point_id(point), **point, "status": "ok", "error": ""}
    t0 = time.perf_counter()
    caught: list = []
    try:
        # the point's warnings (numpy's overflow, ...) go into its row, not to a worker's stderr;
        # a ConvergenceWarning is what the row's figures say already
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            warnings.simplefilter("ignore", ConvergenceWarning)
            data, run = apply_overrides(base_data, point)
            scenario = parse_scenario(data, source=f"{base_source} with {point_id(point)}")
            history = run_scenario(scenario, seed=run.get("seed"))
            row.update(point_row(scenario, history, time.perf_counter() - t0))
        if "iterations" in point:   # the swept value names the point; iterations_run is what ran
            row["iterations"] = point["iterations"]
    except MasilcError as exc:
        row.update(status="error", error=f"{type(exc).__name__}: {exc}", seconds=time.perf_counter() - t0)
    except Exception as exc:  # a point's failure is recorded, the study goes on
        tb = traceback.extract_tb(exc.__traceback__)[-1]
        row.update(status="error", error=f"{type(exc).__name__}: {exc} (at {tb.filename}:{tb.lineno})",
                   seconds=time.perf_counter() - t0)
    row["warnings"] = "; ".join(dict.fromkeys(str(w.message) for w in caught))
    return row
