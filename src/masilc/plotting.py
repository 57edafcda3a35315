"""All of masilc's figures (matplotlib, no pyplot state; PNG files written atomically).

Each ``plot_*`` function writes a PNG and returns its path when given a
``path``; without one (``path=None``) it returns the matplotlib
:class:`~matplotlib.figure.Figure`, which a notebook shows inline.

Figures come after the results they show: :func:`draw` runs a figure
function and, if the figure cannot be drawn, warns (:class:`FigureWarning`,
one ``masilc: warning:`` line at the command line) and returns the note
that the result files carry instead of the figure.  User strings enter a
figure through :func:`plain` (a ``$`` is a dollar sign, never mathtext),
and values go through :func:`drawable` (non-finite values and magnitudes
beyond :data:`DRAWABLE`, whose axis span overflows matplotlib's tick
locators, are left out of the line).
"""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Any, Callable, Mapping, Protocol, Sequence

import numpy as np
from matplotlib.figure import Figure

from masilc._io import atomic_write
from masilc.errors import FigureWarning


__all__ = ["plot_tracking_error", "plot_outputs", "plot_iocp_curves", "plot_identified_iocp", "plot_cost_curves",
           "save_figure", "plain_log_ticks", "draw", "plain", "drawable", "DRAWABLE", "RunRecord"]

class RunRecord(Protocol):
    """What the figures read of a run; a :class:`~masilc.running.history.History` has all of it.

    Any object with these attributes can be drawn: ``reference`` ``(N,)``,
    ``inputs`` and ``outputs`` ``(K+1, M, N)``, ``error_max`` and
    ``true_error_max`` ``(K+1, M)`` (the latter None without noise-free
    outputs), ``iterations`` K and ``identification`` (the identified model).
    """

    @property
    def reference(self) -> np.ndarray: ...

    @property
    def inputs(self) -> np.ndarray: ...

    @property
    def outputs(self) -> np.ndarray: ...

    @property
    def error_max(self) -> np.ndarray: ...

    @property
    def true_error_max(self) -> np.ndarray | None: ...

    @property
    def iterations(self) -> int: ...

    @property
    def identification(self) -> Any: ...


#: Largest magnitude drawn on an axis (a span near the float maximum overflows the tick locators).
DRAWABLE = 1e300


def save_figure(fig: Figure, path) -> Path:
    """Save ``fig`` as PNG at ``path`` atomically."""
    return atomic_write(path, lambda fh: fig.savefig(fh, format="png", dpi=120, bbox_inches="tight"))


def plain_log_ticks(axis) -> None:
    """Tick labels of a log axis of counts as plain integers (100, 1,000, 10,000), minor ticks unlabelled."""
    # start-up: matplotlib is loaded only where a figure is drawn
    from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter

    axis.set_major_locator(LogLocator(base=10))
    axis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:,.0f}" if v >= 1 else f"{v:g}"))
    axis.set_minor_formatter(NullFormatter())


def _finish(fig: Figure, path) -> Path | Figure:
    """The PNG's path when ``path`` is given, else the figure itself."""
    return fig if path is None else save_figure(fig, path)


def plain(text) -> str:
    """A user string (a scenario name, a law label) as literal text in a figure: ``$`` escaped."""
    return str(text).replace("$", r"\$")


def drawable(values) -> np.ndarray:
    """``values`` as floats with non-finite entries and |v| > :data:`DRAWABLE` set to NaN (not drawn)."""
    a = np.array(values, dtype=float)
    with np.errstate(invalid="ignore"):
        a[~(np.abs(a) <= DRAWABLE)] = np.nan
    return a


def draw(figure: Callable[..., object], path, *args, **kwargs) -> str | None:
    """Draw ``figure(*args, path, **kwargs)``; return None, or the note saying why it was not drawn.

    A figure that cannot be drawn never costs the results: the failure
    becomes a :class:`FigureWarning` and the returned one-line note
    (``"<file> was not drawn: <reason>"``) for the result files.  A
    ``MemoryError`` and an ``OSError`` (the file cannot be written: disk
    full, permissions) go through, as for any other result file.
    """
    try:
        figure(*args, path, **kwargs)
    except (MemoryError, OSError):   # no memory, or the file cannot be written: the result set's business
        raise
    except Exception as exc:   # any failure inside matplotlib: the data are kept, the figure is not
        reason = " ".join(str(exc).split()) or type(exc).__name__
        note = f"{Path(path).name} was not drawn: {type(exc).__name__}: {reason[:300]}"
        Path(path).unlink(missing_ok=True)
        warnings.warn(note, FigureWarning, stacklevel=2)
        return note
    return None


#: Up to this many agents every agent gets a line and a legend entry; above
#: it, plots show the spread over agents (min-max band, median, worst agent).
MAX_AGENT_LINES = 10


def _agent_label(j: int) -> str:
    return f"Agent {j + 1}"


def _spread(ax, x, values, label: str, color="C0"):
    """values (M, len(x)): min-max band, median and the worst agent (NaN entries, not drawable, skipped)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)   # an all-NaN column is simply not drawn
        peak = np.nanmax(np.abs(values), axis=1)
        worst = int(np.argmax(np.where(np.isnan(peak), -np.inf, peak)))
        low, high, mid = np.nanmin(values, axis=0), np.nanmax(values, axis=0), np.nanmedian(values, axis=0)
    ax.fill_between(x, low, high, color=color, alpha=0.25,
                    label=f"{label}: min-max over {values.shape[0]} agents")
    ax.plot(x, mid, color=color, label=f"{label}: median")
    ax.plot(x, values[worst], color=color, ls=":", label=f"{label}: worst, {_agent_label(worst)}")


def plot_tracking_error(history: RunRecord, path=None, *, title: str = "Tracking error of each agent",
                        log: bool = True) -> Path | Figure:
    """max_t |e_{j,k}(t)| against iteration k for each agent (Figures 2, 6, 9).

    Measured errors are solid; noise-free errors, when the plant gives them, dashed.
    """
    fig = Figure(figsize=(6.4, 4.0))
    ax = fig.subplots()
    k = np.arange(history.iterations + 1)
    true = history.true_error_max
    if history.inputs.shape[1] > MAX_AGENT_LINES:
        _spread(ax, k, drawable(history.error_max.T), "measured")
        if true is not None and not np.array_equal(true, history.error_max):
            ax.plot(k, drawable(true.max(axis=1)), "k--", alpha=0.7, label="noise-free, worst agent")
        true = None
    else:
        for j in range(history.inputs.shape[1]):
            line, = ax.plot(k, drawable(history.error_max[:, j]), label=_agent_label(j))
            if true is not None and not np.array_equal(true, history.error_max):
                ax.plot(k, drawable(true[:, j]), "--", color=line.get_color(), alpha=0.7)
    if log:
        ax.set_yscale("log")
    ax.set_xlabel("iteration k")
    ax.set_ylabel(r"$\max_t |e_{j,k}(t)|$")
    ax.set_title(title + (" (dashed: noise-free)" if true is not None and not np.array_equal(true, history.error_max) else ""))
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    return _finish(fig, path)


def plot_outputs(history: RunRecord, iterations: Sequence[int], path=None, *,
                 title: str = "Outputs of the agents") -> Path | Figure:
    """Measured outputs of every agent against y_d at the given iterations (Figures 3, 7, 10)."""
    kept = [int(k) for k in getattr(history, "kept_iterations", range(history.outputs.shape[0]))]
    pos = {k: i for i, k in enumerate(kept)}   # a keep policy may hold the signals of some iterations only
    iterations = [k for k in iterations if k in pos] or [kept[-1]]
    fig = Figure(figsize=(6.4 * len(iterations), 4.0))
    axes = np.atleast_1d(fig.subplots(1, len(iterations)))
    t = np.arange(1, history.reference.shape[0] + 1)
    for n, (ax, k) in enumerate(zip(axes, iterations)):
        ax.plot(t, history.reference, "k-", lw=2, label="leader $y_d$")
        if history.outputs.shape[1] > MAX_AGENT_LINES:
            _spread(ax, t, drawable(history.outputs[pos[k]]), "outputs")
        else:
            for j in range(history.outputs.shape[1]):
                ax.plot(t, drawable(history.outputs[pos[k], j]), "--", label=_agent_label(j))
        prefix = f"({chr(ord('a') + n)}) " if len(iterations) > 1 else ""
        ax.set_title(f"{prefix}{title}, iteration {k}")
        ax.set_xlabel("t")
        ax.set_ylabel("y")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize="small")
    return _finish(fig, path)


def plot_iocp_curves(curves: Mapping[str, np.ndarray], path=None, *, title: str, ylabel: str,
                     log: bool = False, references: Mapping[str, np.ndarray] | None = None) -> Path | Figure:
    """One line per labelled curve over t = 0..N-1 (Figures 4, 5, 8); optional dotted reference lines."""
    fig = Figure(figsize=(6.4, 4.0))
    ax = fig.subplots()
    for label, values in curves.items():
        line, = ax.plot(np.arange(len(values)), values, marker=".", label=label)
        if references and label in references:
            ax.plot(np.arange(len(values)), references[label], ":", color=line.get_color())
    if log:
        ax.set_yscale("log")
    ax.set_xlabel("t")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    return _finish(fig, path)


def plot_identified_iocp(history: RunRecord, path=None) -> Path | Figure:
    """The identified IOCPs ĝ_j(t) of every agent, with ±2 standard errors when Q > 1."""
    ident = history.identification
    fig = Figure(figsize=(6.4, 4.0))
    ax = fig.subplots()
    t = np.arange(ident.iocp.shape[1])
    se = ident.standard_error
    if ident.iocp.shape[0] > MAX_AGENT_LINES:
        _spread(ax, t, ident.iocp, "IOCP")
    for j in range(ident.iocp.shape[0] if ident.iocp.shape[0] <= MAX_AGENT_LINES else 0):
        line, = ax.plot(t, ident.iocp[j], marker=".", label=_agent_label(j))
        if se is not None:
            ax.fill_between(t, ident.iocp[j] - 2 * se[j], ident.iocp[j] + 2 * se[j],
                            color=line.get_color(), alpha=0.2)
    ax.set_xlabel("t")
    ax.set_ylabel(r"$\hat g_j(t)$")
    ax.set_title(f"Identified IOCPs (Q = {ident.repeats}, {ident.trials} trials)")
    ax.grid(True, alpha=0.3)
    ax.legend()
    return _finish(fig, path)


def plot_cost_curves(curves: Mapping[str, tuple], path=None, *, title: str,
                     tolerance: float | None = None) -> Path | Figure:
    """True max|e| against cumulative plant trials, one line per law, log scales (``masilc compare``).

    ``curves`` maps a label to ``(trials, error_max)``: the plant trials spent
    when each iteration was measured (identification included) and the
    noise-free max_{j,t} |e| of that iteration.  The trials axis is
    logarithmic, so that an identification of thousands of trials and a
    model-free law's few trials are both readable; its ticks are plain
    integers (100, 1,000, 10,000).
    """
    fig = Figure(figsize=(7.0, 4.4))
    ax = fig.subplots()
    for label, (trials, emax) in curves.items():
        emax = drawable(emax)
        ax.plot(trials, np.where(emax > 0, emax, np.nan), marker=".", ms=3, label=label)
    if tolerance is not None:
        ax.axhline(tolerance, color="k", ls=":", lw=1, label=f"tolerance {tolerance:g}")
    ax.set_yscale("log")
    ax.set_xscale("log")
    plain_log_ticks(ax.xaxis)
    ax.set_xlabel("cumulative plant trials (identification included), log scale")
    ax.set_ylabel(r"true $\max_{j,t} |e_{j,k}(t)|$")
    ax.set_title(title)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize="small")
    return _finish(fig, path)
