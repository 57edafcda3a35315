"""Run a study's points on Dask distributed; keep the results table and the figure.

The table has one row per point: ``point`` (the settings as JSON, the key
of resumption), one column per swept key, ``status`` ("ok" or "error"),
``error`` (the message of a failed point) and the summary figures of
:data:`masilc.study.spec.SUMMARY_FIGURES` plus ``stop_reason``,
``warnings`` (what the point's run warned, one text each) and ``base``
(the fingerprint of the base scenario it ran from).  It is
written as ``results.parquet`` with ``results.csv`` beside it, rewritten
atomically as points finish, so an interrupted study loses no finished
point, and a second run with the same ``--out`` runs only the points not
in the table yet (failed points too with ``retry_failed``).

The points run on an embedded :class:`dask.distributed.LocalCluster` (one
process per worker, one thread each, the simulator kernel on one thread)
or on an existing cluster given by its scheduler address.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from masilc._io import MANIFEST, atomic_write
from masilc._locks import try_lock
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
    stale : int
        Rows of the table run from another base (their points ran again).
    notes : tuple of str
        Why a figure or the report was not drawn.
    all_failed : bool
        Every point of the grid failed (the table says why).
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
    stale: int = 0
    notes: tuple = ()
    all_failed: bool = False


def _need(module: str):
    try:
        return __import__(module, fromlist=["_"])
    except ImportError:
        raise MasilcError(f"masilc sweep needs {module.split('.')[0]} (pip install 'masilc[sweep]')") from None


def read_table(path) -> list[dict]:
    """The rows of a results table (``results.parquet``); a table without the ``point`` and
    ``status`` columns of a sweep is refused (it is not a masilc study's table)."""
    pq = _need("pyarrow.parquet")
    try:
        table = pq.read_table(path)
    except (OSError, ValueError) as exc:
        raise MasilcError(f"{path}: not a readable results table ({exc})") from None
    missing = [c for c in ("point", "status") if c not in table.column_names]
    if missing:
        raise MasilcError(f"{path}: not a masilc study's results table (no {' or '.join(repr(c) for c in missing)} "
                          "column); pick another --out")
    rows = table.to_pylist()
    if any(not isinstance(r.get("point"), str) for r in rows):
        raise MasilcError(f"{path}: not a masilc study's results table (a row without its point); pick another --out")
    return rows


def _column_values(rows, col):
    """One column as values of one Arrow type: numbers (ints with floats as floats), or, for a
    column that mixes kinds (strings and numbers, lists, booleans and numbers), each value as its JSON
    text, so that no value is lost and the ``point`` column keeps the exact settings."""
    vals = [r.get(col) for r in rows]
    present = [v for v in vals if v is not None]
    kinds = {"number" if isinstance(v, (int, float)) and not isinstance(v, bool) else type(v).__name__
             for v in present}
    if kinds == {"number"}:
        if any(isinstance(v, float) for v in present) or any(abs(v) >= 2**63 for v in present):
            return [None if v is None else float(v) for v in vals]
        return vals
    if len(kinds) == 1 and kinds <= {"str", "bool"}:
        return vals
    return [None if v is None else json.dumps(v, default=str) for v in vals]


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


#: Schemes of a scheduler address Dask can connect to.
SCHEMES = ("tcp", "tls", "ucx", "inproc", "ws", "wss")


def max_workers() -> int:
    """Most workers of an embedded cluster: four processes per core."""
    return 4 * (os.cpu_count() or 1)


def check_options(scheduler, workers) -> None:
    """``--scheduler`` and ``--workers`` checked before anything is created or started."""
    if workers is not None:
        if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
            raise MasilcError(f"--workers: expected an integer >= 1, got {workers!r}")
        if workers > max_workers():
            raise MasilcError(f"--workers: at most {max_workers()} (four processes per core on this machine), "
                              f"got {workers}")
        if scheduler is not None:
            raise MasilcError("--workers: only for the embedded cluster; a --scheduler has its own workers")
    if scheduler is not None:
        if not isinstance(scheduler, str) or "://" not in scheduler:
            raise MasilcError(f"--scheduler: expected an address such as tcp://host:8786, got {scheduler!r}")
        scheme = scheduler.split("://", 1)[0]
        if scheme not in SCHEMES:
            raise MasilcError(f"--scheduler: unknown protocol {scheme!r} (Dask speaks {', '.join(SCHEMES)})")


def _client(scheduler, workers):
    distributed = _need("dask.distributed")

    if scheduler is not None:
        try:
            return distributed.Client(scheduler, timeout="20s"), None
        except Exception as exc:   # refused, timed out, or a protocol that needs what is not installed or set
            why = " ".join(str(exc).split())[:200] or type(exc).__name__
            raise MasilcError(f"--scheduler: cannot connect to {scheduler} ({type(exc).__name__}: {why})") from None
    n = workers or os.cpu_count() or 1
    cluster = distributed.LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None,
                                       silence_logs=logging.CRITICAL, env={"OMP_NUM_THREADS": "1",
                                                                        "OPENBLAS_NUM_THREADS": "1",
                                                                        "MKL_NUM_THREADS": "1",
                                                                        "NUMBA_NUM_THREADS": "1"})
    return distributed.Client(cluster), cluster


class _Folder:
    """A sweep's ``--out``: created if needed and locked for this sweep alone.

    The lock (``.masilc-sweep.lock``, held while the sweep runs; :mod:`masilc._locks`)
    refuses a second sweep into the same folder at once.  A folder holding a
    masilc result set (the manifest of run, compare, ...) is refused, so that
    neither set is spoilt.  If the sweep fails before it wrote anything, a
    folder it created is removed again.
    """

    LOCK = ".masilc-sweep.lock"

    def __init__(self, out: Path):
        self.out = out
        self.created = False
        self._fd = None

    def __enter__(self) -> "_Folder":
        out = self.out
        if out.exists() or out.is_symlink():
            if not out.is_dir():
                raise MasilcError(f"--out: {out} exists and is not a directory")
            if (out / MANIFEST).exists():
                raise MasilcError(f"--out: {out} holds the results of another masilc command ({MANIFEST}); "
                                  "pick another folder for the study")
        else:
            try:
                out.mkdir(parents=True)
            except OSError as exc:
                raise MasilcError(f"--out: {out}: cannot create it ({exc.strerror})") from None
            self.created = True
        try:
            self._fd = try_lock(out / self.LOCK)
        except OSError as exc:
            self._undo()
            raise MasilcError(f"--out: {out}: cannot write in it ({exc.strerror})") from None
        if self._fd is None:
            raise MasilcError(f"--out: another masilc sweep is writing {out}; wait for it to finish or pick "
                              "another folder")
        return self

    def _undo(self) -> None:
        if self.created:
            try:
                (self.out / self.LOCK).unlink(missing_ok=True)
                self.out.rmdir()      # only if empty: nothing written
            except OSError:
                pass

    def __exit__(self, kind, exc, tb) -> None:
        if self._fd is not None:
            self._fd.release(remove=True)
            self._fd = None
        if kind is not None and self.created and not any(self.out.iterdir()):
            self._undo()


def _quiet_shutdown():
    """Dask's own loggers silenced while a cluster and its client close (a heartbeat that meets a
    closed comm logs a traceback although every point has finished)."""
    @contextlib.contextmanager
    def quiet():
        names = ("distributed", "tornado", "asyncio")
        loggers = [logging.getLogger(n) for n in names]
        levels = [lg.level for lg in loggers]
        for lg in loggers:
            lg.setLevel(logging.CRITICAL + 1)
        try:
            yield
        finally:
            for lg, level in zip(loggers, levels):
                lg.setLevel(level)

    return quiet()


def sweep(study: Study, out, *, scheduler: str | None = None, workers: int | None = None,
          retry_failed: bool = False, progress: bool | None = None, figure: bool = True) -> SweepResult:
    """Run every point of ``study`` not yet in ``out/results.parquet``.

    Each row records the fingerprint of the base scenario it ran from
    (``base``, :attr:`Study.fingerprint`).  On a resume, a row of a point of
    the grid whose fingerprint differs (the base was edited, or another base
    file given) is stale: the point runs again and its row is replaced.  Rows
    of points that are not in the grid are kept in the table but take no part
    in the counts or the figure.

    Parameters
    ----------
    study : Study
    out : path
        The study's folder (created; locked while the sweep runs, so a second
        sweep into it is refused).
    scheduler : str, optional
        Address of a running Dask scheduler (``tcp://host:8786``); by default
        an embedded LocalCluster.
    workers : int, optional
        Workers of the embedded cluster (default: the number of cores; at most
        :func:`max_workers`).
    retry_failed : bool
        Run the points whose row has ``status = "error"`` again.
    progress : bool, optional
        A progress bar on stderr (default: when stderr is a terminal).
    figure : bool
        Write ``figure.png`` (the study's ``[figure]`` y against x, spread over seeds)
        and ``report.html``; one that cannot be drawn is a warning and a note
        (``SweepResult.notes``), never a lost table.
    """
    check_options(scheduler, workers)
    out = Path(out)
    with _Folder(out):
        return _sweep(study, out, scheduler, workers, retry_failed, progress, figure)


def _sweep(study, out, scheduler, workers, retry_failed, progress, figure) -> SweepResult:
    from masilc.plotting import draw   # start-up: plotting loads matplotlib, only where a figure is drawn

    fingerprint = study.fingerprint
    rows = read_table(out / TABLE) if (out / TABLE).exists() else []
    grid = {point_id(p) for p in study.points()}
    stale = [r for r in rows if r["point"] in grid and r.get("base") != fingerprint]
    gone = {id(r) for r in stale}
    keep = [r for r in rows if id(r) not in gone
            and not (retry_failed and r["point"] in grid and r.get("status") != "ok")]
    done = {r["point"] for r in keep}
    todo = [p for p in study.points() if point_id(p) not in done]
    skipped = study.n_points - len(todo)
    rows = keep
    t0 = time.perf_counter()
    failed = 0
    if todo:
        distributed = _need("dask.distributed")
        client, cluster = _client(scheduler, workers)
        from tqdm import tqdm   # start-up: tqdm (~0.08 s) is loaded where a progress bar is shown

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
                row["base"] = fingerprint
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
            with _quiet_shutdown():
                client.close()
                if cluster is not None:
                    cluster.close()
    elif rows:
        _write_table(rows, out)
    current = [r for r in rows if r["point"] in grid]
    fig, notes = None, []
    if figure and any(r.get("status") == "ok" for r in current):
        note = draw(plot_study, out / FIGURE, study, current)
        if note is None:
            fig = out / FIGURE
        else:
            notes.append(note)
    if figure and current:
        note = draw(lambda st, rs, path: write_report(st, rs, path), out / REPORT, study, current)
        if note is not None:
            notes.append(note)
    return SweepResult(rows=rows, ran=len(todo), skipped=skipped, failed=failed, seconds=time.perf_counter() - t0,
                       table=out / TABLE, csv=out / CSV, figure=fig, stale=len(stale), notes=tuple(notes),
                       all_failed=bool(current) and all(r.get("status") != "ok" for r in current))


def write_report(study: Study, rows: list[dict], path) -> bool:
    """``report.html`` of the study (:func:`masilc.reports.write_sweep_report`) when plotly is installed."""
    # start-up: the reports load jinja2 and plotly (optional) where a page is written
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
    from matplotlib.figure import Figure   # start-up: matplotlib is loaded only where a figure is drawn

    from masilc.plotting import drawable, plain   # start-up: plotting loads matplotlib, only where a figure is drawn

    x, y = study.figure_x, study.figure_y
    others = [k for k in study.keys if k not in (x, "seed")]
    ok = []
    for r in rows:   # the settings from the point's JSON: exact, whatever type the table column got
        if r.get("status") == "ok" and isinstance(r.get(y), (int, float)) and np.isfinite(r[y]) and r.get("point"):
            settings = json.loads(r["point"])
            ok.append({**{k: _plotted(settings.get(k)) for k in study.keys}, y: float(r[y])})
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
        line, = ax.plot(xs, drawable(med), "o-", label=plain(name))
        if any(h > l for h, l in zip(hi, lo)):
            ax.fill_between(xs, lo, hi, color=line.get_color(), alpha=0.2, linewidth=0)
    n_seeds = len(study.values[study.keys.index("seed")]) if "seed" in study.keys else 1
    if not numeric_x:
        ax.set_xticks(range(len(xs_all)), [plain(v) for v in xs_all])
    elif len(xs_all) > 1 and all(v > 0 for v in xs_all) and max(xs_all) / min(xs_all) >= 50:
        ax.set_xscale("log")
    if positive:
        ax.set_yscale("log")
    ax.set_xlabel(plain(x))
    ax.set_ylabel(y)
    ax.set_title(f"{plain(study.name)}: median over {n_seeds} seed(s), band from min to max")
    if len(groups) > 1 or others:
        ax.legend(fontsize="small")
    ax.grid(True, alpha=0.3)
    fig.tight_layout()
    atomic_write(path, lambda fh: fig.savefig(fh, format="png", dpi=110))


def _plotted(value):
    """A setting as plotted: numbers and strings as they are, lists and tables as their JSON text."""
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    return json.dumps(value, sort_keys=True)
