"""The record of one run: identification, every learning iteration, analysis.

Saved as one ``.npz`` file (arrays) with a JSON metadata block, written
atomically; :meth:`History.load` gives back an equal object.
"""

from __future__ import annotations

import dataclasses
import importlib
import json
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np

from masilc._html import format_value, html_table
from masilc._io import atomic_write
from masilc.analysis.convergence import ConvergenceAnalysis
from masilc.errors import MasilcError
from masilc.identification.model import IdentificationResult, LiftedBand, NoIdentification
from masilc.running.npzfile import DIGEST_KEY, array_digest, check_digest, read_npz
from masilc.running.store import SIGNALS, STREAM_FORMAT

__all__ = ["History"]

FORMAT = "masilc-history"
FORMAT_VERSION = 2   # 2: with the sha256 of its arrays (running/npzfile.py)


@dataclass(frozen=True, repr=False)
class History:
    """Everything a run produced.  Iteration 0 is the trial with u0.

    Attributes
    ----------
    reference : ndarray, shape (N,)
        y_d(t), t = 1..N.
    inputs : ndarray, shape (K+1, M, N)
        u_k for k = 0..K.
    outputs : ndarray, shape (K+1, M, N)
        Measured y_k.
    true_outputs : ndarray, shape (K+1, M, N), or None
        Noise-free y_k when the plant can give them.
    consensus : ndarray, shape (K+1, M, N)
        ξ_k (eq. 3.12) from the measured y_k.
    identification : IdentificationResult
    analysis : ConvergenceAnalysis or None
        Figures from the identified data.
    learning_trials : int
        Plant trials run by the learning phase (iteration 0 reuses the
        identification's base trial when identification ran in this run).
    metadata : dict
        JSON-able facts of the run (name, law, settings, seed).
    summary : dict or None
        Per-iteration summaries kept whatever the keep policy
        (:mod:`masilc.running.store`): ``error_max (K+1, M)``,
        ``error_norm (K+1,)`` and, with noise-free outputs,
        ``true_error_max`` and ``true_error_norm``.  None: computed from
        the signals (all iterations kept).
    kept : ndarray of int, or None
        The iterations k whose signals ``inputs``, ``outputs``, ``consensus``
        and ``true_outputs`` hold, in order (their first axis); None: all,
        k = 0..K.

    Notes
    -----
    ``errors`` and ``true_errors`` are of the kept iterations; ``error_max``,
    ``true_error_max`` and ``iterations`` are of every iteration.
    """

    reference: np.ndarray
    inputs: np.ndarray
    outputs: np.ndarray
    true_outputs: np.ndarray | None
    consensus: np.ndarray
    identification: IdentificationResult
    analysis: ConvergenceAnalysis | None
    learning_trials: int
    metadata: dict = field(default_factory=dict)
    summary: dict | None = None
    kept: np.ndarray | None = None

    @property
    def iterations(self) -> int:
        """K, the number of learning updates applied."""
        if self.summary is not None:
            return self.summary["error_max"].shape[0] - 1
        return self.inputs.shape[0] - 1

    @property
    def kept_iterations(self) -> np.ndarray:
        """The iterations whose full signals this history holds."""
        return np.arange(self.inputs.shape[0]) if self.kept is None else np.asarray(self.kept, dtype=int)

    @property
    def identification_trials(self) -> int:
        return self.identification.trials

    @property
    def errors(self) -> np.ndarray:
        """e_k = y_d − y_k from measured outputs, ``(K+1, M, N)``."""
        return self.reference[None, None, :] - self.outputs

    @property
    def true_errors(self) -> np.ndarray | None:
        """e_k from noise-free outputs, or None."""
        return None if self.true_outputs is None else self.reference[None, None, :] - self.true_outputs

    @property
    def error_max(self) -> np.ndarray:
        """max_t |e_{j,k}(t)|, ``(K+1, M)``, measured."""
        if self.summary is not None:
            return self.summary["error_max"]
        return np.abs(self.errors).max(axis=2)

    @property
    def true_error_max(self) -> np.ndarray | None:
        """max_t |e_{j,k}(t)| from noise-free outputs, ``(K+1, M)``, or None."""
        if self.summary is not None:
            return self.summary.get("true_error_max")
        e = self.true_errors
        return None if e is None else np.abs(e).max(axis=2)

    # -- display ---------------------------------------------------------
    def _headline(self) -> list[tuple[str, object]]:
        """The figures a reader looks at first: sizes, trials, final errors, stop reason."""
        M, N = self.error_max.shape[1], self.reference.shape[0]
        final = float(self.error_max[-1].max())
        true = self.true_error_max
        rows: list[tuple[str, object]] = [
            ("agents M, horizon N, iterations K", f"{M}, {N}, {self.iterations}"),
            ("plant trials", f"{self.identification_trials} identification + {self.learning_trials} learning"),
            ("final max |e| (measured)", final),
        ]
        if true is not None:
            rows.append(("final max |e| (noise-free)", float(true[-1].max())))
        law = self.metadata.get("law")
        if isinstance(law, dict):
            law = law.get("kind")
        if law:
            rows.append(("law", str(law)))
        if self.analysis is not None:
            rows.append(("asymptotic rate, ||T||_2", f"{self.analysis.asymptotic_rate:.4g}, "
                                                      f"{self.analysis.monotonic_norm:.4g}"))
        rows.append(("stop", str(self.metadata.get("stop_reason", "-"))))
        return rows

    def __repr__(self) -> str:
        M, N = self.error_max.shape[1], self.reference.shape[0]
        true = self.true_error_max
        noise_free = "" if true is None else f" (noise-free {format_value(float(true[-1].max()))})"
        name = self.metadata.get("scenario") or self.metadata.get("name")
        return (f"<History{' ' + repr(name) if name else ''}: M = {M}, N = {N}, K = {self.iterations}; "
                f"{self.identification_trials} identification + {self.learning_trials} learning trials; "
                f"final max|e| {format_value(float(self.error_max[-1].max()))}{noise_free}; "
                f"stop {self.metadata.get('stop_reason', '-')}>")

    def _repr_html_(self) -> str:
        name = self.metadata.get("scenario") or self.metadata.get("name") or ""
        return html_table(f"masilc History {name}".strip(), self._headline())

    def plot(self, kind: str = "error", *, iterations=None, log: bool = True):
        """A matplotlib Figure of this run (shown inline in a notebook).

        Parameters
        ----------
        kind : {"error", "outputs", "iocp"}
            ``"error"``: max_t |e_{j,k}(t)| against k per agent (noise-free
            dashed); ``"outputs"``: y_{j,k}(t) against y_d(t) at ``iterations``
            (default: 0 and the last kept); ``"iocp"``: the identified ĝ_j(t)
            with ±2 standard errors.
        iterations : sequence of int, optional
            For ``"outputs"``.
        log : bool
            For ``"error"``: log scale.

        Returns
        -------
        matplotlib.figure.Figure
        """
        # imported here: matplotlib's import takes about as long again as importing this module (measured),
        # and History is read by commands that draw nothing
        # start-up: plotting loads matplotlib, only where a figure is drawn
        from masilc.plotting import plot_identified_iocp, plot_outputs, plot_tracking_error

        if kind == "error":
            return plot_tracking_error(self, log=log)
        if kind == "outputs":
            kept = self.kept_iterations
            its = [int(kept[0]), int(kept[-1])] if iterations is None else [int(k) for k in iterations]
            return plot_outputs(self, its)
        if kind == "iocp":
            if self.identification.iocp is None:
                raise MasilcError("plot: kind 'iocp' needs an identification; this run identified nothing")
            return plot_identified_iocp(self)
        raise MasilcError(f"plot: kind must be 'error', 'outputs' or 'iocp', got {kind!r}")

    # -- tables ----------------------------------------------------------
    def to_dataframe(self):
        """A tidy table: one row per (iteration k, agent j), with the measured and noise-free max |e|.

        Columns ``iteration``, ``agent`` (1-based), ``error_max`` and, when the
        plant gave noise-free outputs, ``true_error_max``; (K+1)·M rows.
        Needs pandas (``pip install 'masilc[tables]'``).

        Returns
        -------
        pandas.DataFrame
        """
        pd = _optional("pandas", "to_dataframe")
        emax = self.error_max
        kk, M = emax.shape
        data = {"iteration": np.repeat(np.arange(kk), M), "agent": np.tile(np.arange(1, M + 1), kk),
                "error_max": emax.reshape(-1)}
        true = self.true_error_max
        if true is not None:
            data["true_error_max"] = np.asarray(true).reshape(-1)
        return pd.DataFrame(data)

    def to_xarray(self):
        """The signals as an :class:`xarray.Dataset` with dimensions (iteration, agent, t).

        Variables ``input`` u, ``output`` y (measured), ``true_output`` (if
        any), ``error`` e = y_d − y, ``consensus`` ξ on the kept iterations;
        ``reference`` y_d over t; ``error_max`` (and ``true_error_max``) over
        every iteration (dimension ``k``).  Coordinates: ``iteration`` (the
        kept k), ``k`` = 0..K, ``agent`` = 1..M, ``t`` = 1..N (outputs; input
        u(t) is stored at t − 1, as in eq. 2.1).  Needs xarray
        (``pip install 'masilc[tables]'``).

        Returns
        -------
        xarray.Dataset
        """
        xr = _optional("xarray", "to_xarray")
        kk, M, N = self.inputs.shape
        dims = ("iteration", "agent", "t")
        data = {"input": (dims, np.asarray(self.inputs)), "output": (dims, np.asarray(self.outputs)),
                "error": (dims, np.asarray(self.errors)), "consensus": (dims, np.asarray(self.consensus)),
                "reference": (("t",), self.reference), "error_max": (("k", "agent"), self.error_max)}
        if self.true_outputs is not None:
            data["true_output"] = (dims, np.asarray(self.true_outputs))
        if self.true_error_max is not None:
            data["true_error_max"] = (("k", "agent"), np.asarray(self.true_error_max))
        coords = {"iteration": self.kept_iterations, "k": np.arange(self.iterations + 1),
                  "agent": np.arange(1, M + 1), "t": np.arange(1, N + 1)}
        attrs = {"identification_trials": self.identification_trials, "learning_trials": self.learning_trials}
        return xr.Dataset(data, coords=coords, attrs=attrs)

    # -- persistence ----------------------------------------------------
    def save(self, path) -> None:
        """Write an ``.npz`` with a JSON metadata block, atomically."""
        ident = self.identification
        arrays = {
            "reference": self.reference,
            "inputs": self.inputs,
            "outputs": self.outputs,
            "consensus": self.consensus,
        }
        if ident.iocp is not None:  # method "none" identifies nothing
            arrays.update({"iocp": ident.iocp, "iocp_base_outputs": ident.base_outputs, "iocp_delta": ident.delta})
            if ident.experiments is not None:
                arrays["iocp_experiments"] = ident.experiments
            if isinstance(ident.lifted, LiftedBand):
                arrays["iocp_lifted_packed"] = ident.lifted.packed
            elif ident.lifted is not None:
                arrays["iocp_lifted"] = ident.lifted
        if self.summary is not None:
            arrays.update({f"summary_{k}": np.asarray(v) for k, v in self.summary.items()})
        if self.kept is not None:
            arrays["kept"] = np.asarray(self.kept, dtype=int)
        if self.true_outputs is not None:
            arrays["true_outputs"] = self.true_outputs
        if ident.variance is not None:
            arrays["iocp_variance"] = ident.variance
        meta = {
            "format": FORMAT,
            "version": FORMAT_VERSION,
            "learning_trials": self.learning_trials,
            "identification": {"repeats": ident.repeats, "trials": ident.trials,
                               "method": ident.method, "diagnostics": ident.diagnostics},
            "analysis": None if self.analysis is None else self.analysis.to_dict(),
            "metadata": self.metadata,
        }
        arrays["metadata_json"] = np.array(json.dumps(meta))
        arrays = {k: np.asarray(v) for k, v in arrays.items()}
        arrays[DIGEST_KEY] = np.array(array_digest(arrays))
        atomic_write(path, lambda fh: np.savez_compressed(fh, **arrays))

    @classmethod
    def load(cls, path) -> "History":
        """Read a file written by :meth:`save`, or a run folder streamed to disk
        (``Campaign(..., options=RunOptions(stream=DIR))``: its signals are memory-mapped, not read)."""
        if Path(path).is_dir():
            return cls._load_stream(Path(path))
        arrays = read_npz(path, "masilc history")
        try:
            meta = json.loads(str(arrays["metadata_json"]))
        except (KeyError, ValueError, RecursionError):
            raise MasilcError(f"{path}: not a masilc history file (no readable metadata)") from None
        if not isinstance(meta, dict) or meta.get("format") != FORMAT or meta.get("version") not in (1, FORMAT_VERSION):
            raise MasilcError(f"{path}: not a masilc history file of version 1 or {FORMAT_VERSION}")
        check_digest(path, arrays, required=meta["version"] >= 2)
        arrays.pop("metadata_json"), arrays.pop(DIGEST_KEY, None)
        try:
            if "iocp" not in arrays and meta["identification"].get("method") == "none":
                ident = NoIdentification(n_agents=arrays["inputs"].shape[1], horizon=arrays["inputs"].shape[2])
            else:
                lifted = arrays.get("iocp_lifted")
                if "iocp_lifted_band" in arrays:      # a band saved whole, (M, w+1, N)
                    lifted = LiftedBand(arrays["iocp_lifted_band"])
                if "iocp_lifted_packed" in arrays:    # a band saved packed (LiftedBand.packed)
                    lifted = LiftedBand.from_packed(arrays["iocp_lifted_packed"], arrays["inputs"].shape[2])
                ident = IdentificationResult(
                    iocp=arrays["iocp"], variance=arrays.get("iocp_variance"),
                    experiments=arrays.get("iocp_experiments"), lifted=lifted,
                    base_outputs=arrays["iocp_base_outputs"], delta=arrays["iocp_delta"],
                    repeats=int(meta["identification"]["repeats"]), trials=int(meta["identification"]["trials"]),
                    diagnostics=meta["identification"].get("diagnostics"),
                )
            analysis = None if meta["analysis"] is None else ConvergenceAnalysis.from_dict(meta["analysis"])
            summary = {k[len("summary_"):]: v for k, v in arrays.items() if k.startswith("summary_")} or None
            if summary is not None:
                summary = {k: (v if v.ndim else float(v)) for k, v in summary.items()}
            history = cls(reference=arrays["reference"], inputs=arrays["inputs"], outputs=arrays["outputs"],
                          true_outputs=arrays.get("true_outputs"), consensus=arrays["consensus"],
                          identification=ident, analysis=analysis, learning_trials=int(meta["learning_trials"]),
                          metadata=meta["metadata"], summary=summary, kept=arrays.get("kept"))
        except MasilcError as exc:
            raise MasilcError(f"{path}: inconsistent masilc history ({exc})") from None
        except (KeyError, TypeError, ValueError, AttributeError, IndexError) as exc:
            what = f"missing {exc}" if isinstance(exc, KeyError) else f"{type(exc).__name__}: {exc}"
            raise MasilcError(f"{path}: incomplete or inconsistent masilc history ({what})") from None
        _check_consistent(history, path)
        return history

    @classmethod
    def _load_stream(cls, folder) -> "History":
        """A run folder written while streaming: ``history.npz`` + ``*.npy`` signals."""
        try:
            info = json.loads((folder / "stream.json").read_text())
            if not isinstance(info, dict) or info.get("format") != STREAM_FORMAT:
                raise KeyError("format")
            n = int(info["iterations"])
        except (OSError, ValueError, KeyError, TypeError, UnicodeDecodeError, RecursionError) as exc:
            raise MasilcError(f"{folder}: not a streamed masilc history ({type(exc).__name__}: {exc})") from None
        base = cls.load(folder / "history.npz")
        want = (n, base.identification.iocp.shape[0] if base.identification.iocp is not None else base.inputs.shape[1],
                base.reference.shape[0])
        sig = {}
        for name in SIGNALS:
            f = folder / f"{name}.npy"
            if name == "true_outputs" and not info.get("true_outputs"):
                sig[name] = None
                continue
            try:
                sig[name] = np.load(f, mmap_mode="r", allow_pickle=False)[:n]
            except Exception as exc:
                raise MasilcError(f"{f}: unreadable streamed signal ({type(exc).__name__}: {exc})") from None
            if sig[name].dtype.kind != "f" or sig[name].shape != want:
                raise MasilcError(f"{f}: expected floats of shape {want}, got {sig[name].dtype} {sig[name].shape}")
        return dataclasses.replace(base, inputs=sig["inputs"], outputs=sig["outputs"], consensus=sig["consensus"],
                                   true_outputs=sig["true_outputs"], kept=None)

    def equals(self, other: "History") -> bool:
        """True if every array and every field of ``other`` is identical (the CPU seconds of
        ``metadata["timings"]``, a clock reading, aside)."""
        def same(a, b):
            if isinstance(a, dict) and isinstance(b, dict):
                return a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
            if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
                return a is not None and b is not None and a.shape == b.shape and np.array_equal(a, b)
            return a == b
        for f in fields(self):
            a, b = getattr(self, f.name), getattr(other, f.name)
            if f.name == "identification":
                if not all(same(getattr(a, g.name), getattr(b, g.name)) for g in fields(a)):
                    return False
            elif f.name == "metadata":
                if not same({k: v for k, v in a.items() if k != "timings"}, {k: v for k, v in b.items() if k != "timings"}):
                    return False
            elif not same(a, b):
                return False
        return True


def _optional(module: str, method: str):
    """Import an optional dependency or say which extra installs it."""
    try:
        return importlib.import_module(module)
    except ImportError:
        raise MasilcError(f"History.{method} needs {module} (pip install 'masilc[tables]')") from None


def _check_consistent(h: History, path) -> None:
    """Shapes, dtypes and values of a loaded history agree with each other; else a MasilcError naming ``path``."""
    def bad(what: str):
        return MasilcError(f"{path}: inconsistent masilc history: {what}")

    def real(a, name, shape):
        if not isinstance(a, np.ndarray) or a.dtype.kind != "f" or a.ndim != len(shape) \
                or any(s is not None and s != d for s, d in zip(shape, a.shape)):
            got = (a.dtype, a.shape) if isinstance(a, np.ndarray) else type(a).__name__
            raise bad(f"{name} should be floats of shape {shape}, got {got}")
        if not np.all(np.isfinite(a)):
            raise bad(f"{name} holds non-finite values")

    real(h.reference, "reference", (None,))
    N = h.reference.shape[0]
    real(h.inputs, "inputs", (None, None, N))
    kk, M = h.inputs.shape[:2]
    for name in ("outputs", "consensus", "true_outputs"):
        if name != "true_outputs" or h.true_outputs is not None:
            real(getattr(h, name), name, (kk, M, N))
    ident = h.identification
    if ident.iocp is not None:
        real(ident.iocp, "iocp", (M, N))
        real(ident.delta, "iocp_delta", (M, N))
        real(ident.base_outputs, "iocp_base_outputs", (None, M, N))
        if ident.variance is not None:
            real(ident.variance, "iocp_variance", (M, N))
        if ident.experiments is not None:
            real(ident.experiments, "iocp_experiments", (None, M, N))
        lifted = ident.lifted
        if isinstance(lifted, LiftedBand):
            real(lifted.packed, "iocp_lifted_packed", (M, None))
        elif lifted is not None:
            real(lifted, "iocp_lifted", (M, N, N))
    if not isinstance(h.learning_trials, int) or h.learning_trials < 0 or not isinstance(h.metadata, dict):
        raise bad("learning_trials or metadata")
    K = h.iterations
    if h.summary is not None:
        real(h.summary.get("error_max"), "summary_error_max", (None, M))
    if h.kept is not None:
        kept = np.asarray(h.kept)
        if kept.dtype.kind not in "iu" or kept.shape != (kk,) or np.any(np.diff(kept) <= 0) \
                or (kk and (kept[0] < 0 or kept[-1] > K)):
            raise bad(f"kept should be {kk} increasing iterations in 0..{K}")
    elif kk != K + 1:
        raise bad(f"{kk} iterations of signals for K = {K}")
