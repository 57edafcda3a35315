"""Run a study's points on Dask distributed; keep the results table and the figure.

The table has one row per point: ``point`` (the settings as JSON, the key
of resumption), one column per swept key, ``status`` ("ok" or "error"),
``error`` (the message of a failed point) and the summary figures of
:data:`masilc.study.spec.SUMMARY_FIGURES` plus ``stop_reason``.  It is
written as ``results.parquet`` with ``results.csv`` beside it, rewritten
atomically as points finish, so an interrupted study loses no finished
point, and a second run with the same ``--out`` runs only the points not
in the table yet (failed points too with ``retry_failed``).

The points run on an embedded :class:`dask.distributed.LocalCluster` (one
process per worker, one thread each, the simulator kernel on one thread)
or on an existing cluster given by its scheduler address.
"""

from __future__ import annotations

import json
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from masilc._io import atomic_write
from masilc.errors import MasilcError
from masilc.study.point import run_point
from masilc.study.spec import Study, point_id

__all__ = ["SweepResult", "sweep", "read_table", "write_report", "TABLE", "CSV", "FIGURE", "REPORT"]

TABLE = "results.parquet"
CSV = "results.csv"
FIGURE = "figure.png"
REPORT = "report.html"


@dataclass(frozen=True)
class SweepResult:
    """What a sweep did.

    Attributes
    ----------
    rows : list of dict
        Every row of the table (earlier ones and this run's).
    ran, skipped, failed : int
        Points run now, points found in the table, failed points among those run now.
    seconds : float
        Wall time of the points run now (cluster start included).
    table, csv, figure : Path
    """

    rows: list
    ran: int
    skipped: int
    failed: int
    seconds: float
    table: Path
    csv: Path
    figure: Path | None


def _need(module: str):
    try:
        return __import__(module, fromlist=["_"])
    except ImportError:
        raise MasilcError(f"masilc sweep needs {module.split('.')[0]} (pip install 'masilc[sweep]')") from None


def read_table(path) -> list[dict]:
    """The rows of a results table (``results.parquet``)."""
    pq = _need("pyarrow.parquet")
    try:
        return pq.read_table(path).to_pylist()
    except (OSError, ValueError) as exc:
        raise MasilcError(f"{path}: not a readable results table ({exc})") from None


def _column_values(rows, col):
    vals = [r.get(col) for r in rows]
    nums = [v for v in vals if v is not None]
    if nums and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in nums) \
            and any(isinstance(v, float) for v in nums):
        return [None if v is None else float(v) for v in vals]
    if any(isinstance(v, (list, dict)) for v in nums):
        return [None if v is None else json.dumps(v) for v in vals]
    return vals


def _write_table(rows: list[dict], out: Path) -> None:
    pa = _need("pyarrow")
    pq = _need("pyarrow.parquet")
    pcsv = _need("pyarrow.csv")
    cols: list[str] = []
    for r in rows:
        cols += [c for c in r if c not in cols]
    table = pa.table({c: pa.array(_column_values(rows, c)) for c in cols})
    atomic_write(out / TABLE, lambda fh: pq.write_table(table, fh))
    atomic_write(out / CSV, lambda fh: pcsv.write_csv(table, fh))


def _client(scheduler, workers):
    distributed = _need("dask.distributed")
    import logging

    if scheduler is not None:
        try:
            return distributed.Client(scheduler, timeout="20s"), None
        except (OSError, TimeoutError, ValueError) as exc:
            raise MasilcError(f"--scheduler: cannot reach {scheduler} ({exc})") from None
    n = workers or os.cpu_count() or 1
    cluster = distributed.LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None,
                                       silence_logs=logging.ERROR, env={"OMP_NUM_THREADS": "1",
                                                                        "OPENBLAS_NUM_THREADS": "1",
                                                                        "MKL_NUM_THREADS": "1",
                                                                        "NUMBA_NUM_THREADS": "1"})
    return distributed.Client(cluster), cluster


def sweep(study: Study, out, *, scheduler: str | None = None, workers: int | None = None,
          retry_failed: bool = False, progress: bool | None = None, figure: bool = True) -> SweepResult:
    """Run every point of ``study`` not yet in ``out/results.parquet``.

    Parameters
    ----------
    study : Study
    out : path
        The study's folder (created).
    scheduler : str, optional
        Address of a running Dask scheduler (``tcp://host:8786``); by default
        an embedded LocalCluster.
    workers : int, optional
        Workers of the embedded cluster (default: the number of cores).
    retry_failed : bool
        Run the points whose row has ``status = "error"`` again.
    progress : bool, optional
        A progress bar on stderr (default: when stderr is a terminal).
    figure : bool
        Write ``figure.png`` (the study's ``[figure]`` y against x, spread over seeds).
    """
    if workers is not None and (not isinstance(workers, int) or workers < 1):
        raise MasilcError(f"--workers: expected an integer >= 1, got {workers!r}")
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise MasilcError(f"--out: {out} exists and is not a directory")
    out.mkdir(parents=True, exist_ok=True)
    rows = read_table(out / TABLE) if (out / TABLE).exists() else []
    keep = [r for r in rows if not (retry_failed and r.get("status") != "ok")]
    done = {r["point"] for r in keep}
    todo = [p for p in study.points() if point_id(p) not in done]
    skipped = study.n_points - len(todo)
    rows = keep
    t0 = time.perf_counter()
    failed = 0
    if todo:
        distributed = _need("dask.distributed")
        client, cluster = _client(scheduler, workers)
        from tqdm import tqdm

        bar = tqdm(total=len(todo), desc=study.name, unit="pt", file=sys.stderr,
                   disable=not (sys.stderr.isatty() if progress is None else progress))
        try:
            base = client.scatter(study.base_data, broadcast=True)
            futures = {client.submit(run_point, base, str(study.base_path), p, pure=False): p for p in todo}
            last_write = 0.0
            for fut in distributed.as_completed(futures):
                try:
                    row = fut.result()
                except Exception as exc:  # the worker died or the task could not run
                    p = futures[fut]
                    row = {"point": point_id(p), **p, "status": "error", "error": f"{type(exc).__name__}: {exc}"}
                failed += row.get("status") != "ok"
                rows.append(row)
                bar.update(1)
                if failed:
                    bar.set_postfix(failed=failed)
                if time.perf_counter() - last_write > 2.0:
                    _write_table(rows, out)
                    last_write = time.perf_counter()
        finally:
            bar.close()
            if rows:
                _write_table(rows, out)
            client.close()
            if cluster is not None:
                cluster.close()
    elif rows:
        _write_table(rows, out)
    fig = None
    if figure and any(r.get("status") == "ok" for r in rows):
        fig = out / FIGURE
        plot_study(study, rows, fig)
    if figure and rows:
        write_report(study, rows, out / REPORT)
    return SweepResult(rows=rows, ran=len(todo), skipped=skipped, failed=failed, seconds=time.perf_counter() - t0,
                       table=out / TABLE, csv=out / CSV, figure=fig)


def write_report(study: Study, rows: list[dict], path) -> bool:
    """``report.html`` of the study (:func:`masilc.reports.write_sweep_report`) when plotly is installed."""
    from masilc.reports import html_available, write_sweep_report

    if not html_available():
        return False
    info = {"name": study.name, "keys": list(study.keys), "figure_x": study.figure_x, "figure_y": study.figure_y,
            "base": str(study.base_path), "points": study.n_points}
    write_sweep_report(path, info, rows)
    return True


def plot_study(study: Study, rows: list[dict], path) -> None:
    """``study.figure_y`` against ``study.figure_x``: the median over seeds (and any other
    unplotted key) with the band from the smallest to the largest value."""
    import numpy as np
    from matplotlib.figure import Figure

    x, y = study.figure_x, study.figure_y
    others = [k for k in study.keys if k not in (x, "seed")]
    ok = [r for r in rows if r.get("status") == "ok" and r.get(y) is not None and r.get("point")]
    groups: dict = {}
    for r in ok:
        groups.setdefault(tuple(r.get(k) for k in others), []).append(r)
    fig = Figure(figsize=(7, 4.5))
    ax = fig.add_subplot()
    numeric_x = all(isinstance(r.get(x), (int, float)) and not isinstance(r.get(x), bool) for r in ok)
    xs_all = sorted({r.get(x) for r in ok}, key=lambda v: (v if numeric_x else str(v)))
    positive = all(r[y] > 0 for r in ok)
    for label, rs in sorted(groups.items(), key=lambda kv: str(kv[0])):
        xs, med, lo, hi = [], [], [], []
        for xv in xs_all:
            vals = [r[y] for r in rs if r.get(x) == xv]
            if not vals:
                continue
            xs.append(xv if numeric_x else xs_all.index(xv))
            med.append(float(np.median(vals)))
            lo.append(min(vals))
            hi.append(max(vals))
        name = ", ".join(f"{k} = {v}" for k, v in zip(others, label)) or y
        line, = ax.plot(xs, med, "o-", label=name)
        if any(h > l for h, l in zip(hi, lo)):
            ax.fill_between(xs, lo, hi, color=line.get_color(), alpha=0.2, linewidth=0)
    n_seeds = len(study.values[study.keys.index("seed")]) if "seed" in study.keys else 1
    if not numeric_x:
        ax.set_xticks(range(len(xs_all)), [str(v) for v in xs_all])
    elif len(xs_all) > 1 and all(v > 0 for v in xs_all) and max(xs_all) / min(xs_all) >= 50:
        ax.set_xscale("log")
    if positive:
        ax.set_yscale("log")
    ax.set_xlabel(x)
    ax.set_ylabel(y)
    ax.set_title(f"{study.name}: median over {n_seeds} seed(s), band from min to max")
    if len(groups) > 1 or others:
        ax.legend(fontsize="small")
    ax.grid(True, alpha=0.3)
    fig.tight_layout()
    atomic_write(path, lambda fh: fig.savefig(fh, format="png", dpi=110))
