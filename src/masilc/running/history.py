"""The record of one run: identification, every learning iteration, analysis.

Saved as one ``.npz`` file (arrays) with a JSON metadata block, written
atomically; :meth:`History.load` gives back an equal object.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field, fields

import numpy as np

from masilc._io import atomic_write
from masilc.analysis.convergence import ConvergenceAnalysis
from masilc.errors import MasilcError
from masilc.identification import IdentificationResult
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

    @property
    def iterations(self) -> int:
        """K, the number of learning updates applied."""
        return self.inputs.shape[0] - 1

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
        return np.abs(self.errors).max(axis=2)

    @property
    def true_error_max(self) -> np.ndarray | None:
        """max_t |e_{j,k}(t)| from noise-free outputs, ``(K+1, M)``, or None."""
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
            arrays.update({"iocp": ident.iocp, "iocp_experiments": ident.experiments, "iocp_lifted": ident.lifted,
                           "iocp_base_outputs": ident.base_outputs, "iocp_delta": ident.delta})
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
        """Read a file written by :meth:`save`."""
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
                ident = IdentificationResult(
                    iocp=arrays["iocp"], variance=arrays.get("iocp_variance"),
                    experiments=arrays["iocp_experiments"], lifted=arrays["iocp_lifted"],
                    base_outputs=arrays["iocp_base_outputs"], delta=arrays["iocp_delta"],
                    repeats=int(meta["identification"]["repeats"]), trials=int(meta["identification"]["trials"]),
                )
            analysis = None if meta["analysis"] is None else ConvergenceAnalysis.from_dict(meta["analysis"])
            return cls(reference=arrays["reference"], inputs=arrays["inputs"], outputs=arrays["outputs"],
                       true_outputs=arrays.get("true_outputs"), consensus=arrays["consensus"],
                       identification=ident, analysis=analysis, learning_trials=int(meta["learning_trials"]),
                       metadata=meta["metadata"])
        except (KeyError, TypeError, ValueError) as exc:
            raise MasilcError(f"{path}: not a masilc history file (missing {exc})") from None

    def equals(self, other: "History") -> bool:
        """True if every array and every field of ``other`` is identical."""
        def same(a, b):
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
