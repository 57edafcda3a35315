"""The record of one run: identification, every learning iteration, analysis.

Saved as one ``.npz`` file (arrays) with a JSON metadata block, written
atomically; :meth:`History.load` gives back an equal object.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field, fields

import numpy as np

from masilc._io import atomic_write
from masilc.analysis.convergence import ConvergenceAnalysis
from masilc.errors import MasilcError
from masilc.identification import IdentificationResult
from masilc.identification.nstep import LiftedBand
from masilc.identification.result import NoIdentification

__all__ = ["History"]

FORMAT = "masilc-history"
FORMAT_VERSION = 1


@dataclass(frozen=True)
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
                arrays["iocp_lifted_band"] = ident.lifted.data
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
                               "method": getattr(ident, "method", "n-step")},
            "analysis": None if self.analysis is None else self.analysis.to_dict(),
            "metadata": self.metadata,
        }
        arrays["metadata_json"] = np.array(json.dumps(meta))
        atomic_write(path, lambda fh: np.savez_compressed(fh, **arrays))

    @classmethod
    def load(cls, path) -> "History":
        """Read a file written by :meth:`save`, or a run folder streamed to disk
        (``Campaign(..., stream=DIR)``: its signals are memory-mapped, not read)."""
        from pathlib import Path

        if Path(path).is_dir():
            return cls._load_stream(Path(path))
        try:
            with np.load(path, allow_pickle=False) as data:
                arrays = {k: data[k] for k in data.files}
        except (OSError, ValueError) as exc:
            raise MasilcError(f"{path}: not a readable masilc history ({exc})") from None
        try:
            meta = json.loads(str(arrays.pop("metadata_json")))
            if meta.get("format") != FORMAT:
                raise KeyError("format")
            if "iocp" not in arrays and meta["identification"].get("method") == "none":
                ident = NoIdentification(n_agents=arrays["inputs"].shape[1], horizon=arrays["inputs"].shape[2])
            else:
                lifted = arrays.get("iocp_lifted")
                if "iocp_lifted_band" in arrays:
                    lifted = LiftedBand(arrays["iocp_lifted_band"])
                ident = IdentificationResult(
                    iocp=arrays["iocp"], variance=arrays.get("iocp_variance"),
                    experiments=arrays.get("iocp_experiments"), lifted=lifted,
                    base_outputs=arrays["iocp_base_outputs"], delta=arrays["iocp_delta"],
                    repeats=int(meta["identification"]["repeats"]), trials=int(meta["identification"]["trials"]),
                )
            analysis = None if meta["analysis"] is None else ConvergenceAnalysis.from_dict(meta["analysis"])
            summary = {k[len("summary_"):]: v for k, v in arrays.items() if k.startswith("summary_")} or None
            if summary is not None:
                summary = {k: (v if v.ndim else float(v)) for k, v in summary.items()}
            return cls(reference=arrays["reference"], inputs=arrays["inputs"], outputs=arrays["outputs"],
                       true_outputs=arrays.get("true_outputs"), consensus=arrays["consensus"],
                       identification=ident, analysis=analysis, learning_trials=int(meta["learning_trials"]),
                       metadata=meta["metadata"], summary=summary, kept=arrays.get("kept"))
        except (KeyError, TypeError, ValueError) as exc:
            raise MasilcError(f"{path}: not a masilc history file (missing {exc})") from None

    @classmethod
    def _load_stream(cls, folder) -> "History":
        """A run folder written while streaming: ``history.npz`` + ``*.npy`` signals."""
        from masilc.running.store import SIGNALS, STREAM_FORMAT

        try:
            info = json.loads((folder / "stream.json").read_text())
            if info.get("format") != STREAM_FORMAT:
                raise KeyError("format")
        except (OSError, ValueError, KeyError) as exc:
            raise MasilcError(f"{folder}: not a streamed masilc history ({exc})") from None
        base = cls.load(folder / "history.npz")
        n = int(info["iterations"])
        sig = {}
        for name in SIGNALS:
            f = folder / f"{name}.npy"
            if name == "true_outputs" and not info.get("true_outputs"):
                sig[name] = None
                continue
            try:
                sig[name] = np.load(f, mmap_mode="r", allow_pickle=False)[:n]
            except (OSError, ValueError) as exc:
                raise MasilcError(f"{f}: unreadable streamed signal ({exc})") from None
        return dataclasses.replace(base, inputs=sig["inputs"], outputs=sig["outputs"], consensus=sig["consensus"],
                                   true_outputs=sig["true_outputs"], kept=None)

    def equals(self, other: "History") -> bool:
        """True if every array and every field of ``other`` is identical."""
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
            elif not same(a, b):
                return False
        return True
