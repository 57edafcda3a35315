"""What a run keeps of its learning iterations: summaries always, signals by policy.

Every iteration k adds its per-iteration summaries (max_t |e_{j,k}(t)| per
agent, ‖e_k‖₂ over all agents, the same from noise-free outputs when the
plant gives them); the full signals u_k, y_k, ξ_k (and noise-free y_k) are
kept by a policy:

``"all"``     every iteration (the default);
``"last"``    the last iteration only;
``k`` (int)   iterations 0, k, 2k, ... and the last;
``"none"``    no signals, summaries only.

With ``stream=DIR`` every iteration's signals go to disk as they come, in
``DIR/inputs.npy``, ``outputs.npy``, ``consensus.npy`` and
``true_outputs.npy``: plain ``.npy`` files preallocated for K+1 iterations
and written through a memory map, so the run's memory does not grow with K
and :meth:`History.load <masilc.running.history.History.load>` maps them
back without reading them into memory.  ``.npy`` needs nothing beyond
numpy, is appended to in place (a zip ``.npz`` would be rewritten) and is
read by any numpy; HDF5 or zarr would add a dependency for chunking and
compression that signals of random-looking floats do not repay.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from masilc._threads import blas_threads
from masilc.errors import MasilcError

__all__ = ["SignalStore", "check_keep", "SIGNALS", "STREAM_FORMAT"]

SIGNALS = ("inputs", "outputs", "consensus", "true_outputs")
STREAM_FORMAT = "masilc-history-stream"


def _norm(e: np.ndarray) -> float:
    """‖e‖₂ on one BLAS thread: beyond 10⁴ entries OpenBLAS splits the dot product over its
    threads, and with the other core busy that waits for it (~12 ms instead of 0.3 ms at 10⁶)."""
    with blas_threads():
        return float(np.linalg.norm(e))


def check_keep(keep):
    """Validate a keep policy; returns it ("all", "last", "none" or an int >= 1)."""
    if keep in ("all", "last", "none"):
        return keep
    if isinstance(keep, (int, np.integer)) and not isinstance(keep, bool) and keep >= 1:
        return int(keep)
    raise MasilcError(f"keep: expected 'all', 'last', 'none' or an integer k >= 1 (every k-th iteration), got {keep!r}")


class SignalStore:
    """Per-iteration summaries and the signals a keep policy retains.

    Parameters
    ----------
    reference : ndarray, shape (N,)
    n_agents : int
    iterations : int
        K, the most iterations the run may have (sizes streamed files).
    keep : "all", "last", "none" or int
    stream : path, optional
        A folder to stream every iteration's signals to (``keep`` then
        applies to memory only, and defaults to "none").
    """

    def __init__(self, reference, n_agents: int, iterations: int, *, keep="all", stream=None):
        self.reference = np.asarray(reference, dtype=float)
        self.M, self.N = int(n_agents), self.reference.shape[0]
        self.K = int(iterations)
        self.keep = check_keep(keep)
        self._mem: dict[str, dict[int, np.ndarray]] = {name: {} for name in SIGNALS}
        # keep="all": one (K+1, M, N) array per signal, filled in place (pages are
        # committed as iterations arrive), so the history needs no second copy
        self._all: dict[str, np.ndarray] = {}
        self._sum: dict[str, list] = {"error_max": [], "error_norm": [], "true_error_max": [], "true_error_norm": []}
        self.count = 0
        self.stream = None if stream is None else Path(stream)
        self._maps: dict[str, np.ndarray] = {}
        self._true_count = 0
        if self.stream is not None:
            self.stream.mkdir(parents=True, exist_ok=True)
            if any(self.stream.iterdir()):
                raise MasilcError(f"stream: {self.stream} is not empty; pick a new folder")

    # -- adding iterations ------------------------------------------------
    def _retained(self, k: int) -> bool:
        if self.keep == "all":
            return True
        if isinstance(self.keep, int):
            return k % self.keep == 0
        return False  # "last" keeps the newest only (see _prune); "none" keeps nothing

    def _prune(self, k: int) -> None:
        """After iteration k is added: drop what the policy no longer keeps."""
        if self.keep in ("last",) or isinstance(self.keep, int):
            for name in SIGNALS:
                for old in [i for i in self._mem[name] if i < k and not self._retained(i)]:
                    del self._mem[name][old]

    def _write(self, name: str, k: int, value: np.ndarray) -> None:
        if self.stream is not None:
            m = self._maps.get(name)
            if m is None:
                m = np.lib.format.open_memmap(self.stream / f"{name}.npy", mode="w+", dtype=float,
                                              shape=(self.K + 1, self.M, self.N))
                self._maps[name] = m
            m[k] = value
        if self.keep == "all":
            if name not in self._all:
                self._all[name] = np.empty((self.K + 1, self.M, self.N))
            self._all[name][k] = value
        elif self.keep != "none":
            self._mem[name][k] = np.array(value, dtype=float, copy=True)

    def append(self, u: np.ndarray, y: np.ndarray, xi: np.ndarray) -> int:
        """Add iteration k = ``count``: input, measured output, consensus error; returns k."""
        k = self.count
        if k > self.K:
            raise MasilcError(f"store: iteration {k} beyond the K = {self.K} planned")
        e = self.reference[None, :] - y
        self._sum["error_max"].append(np.abs(e).max(axis=1))
        self._sum["error_norm"].append(_norm(e))
        for name, value in (("inputs", u), ("outputs", y), ("consensus", xi)):
            self._write(name, k, value)
        self.count += 1
        self._prune(k)
        return k

    def append_true(self, y_true: np.ndarray) -> None:
        """Add the noise-free output of the next iteration that has none yet."""
        k = self._true_count
        if k >= self.count:
            raise MasilcError("store: a noise-free output for an iteration not yet recorded")
        e = self.reference[None, :] - y_true
        self._sum["true_error_max"].append(np.abs(e).max(axis=1))
        self._sum["true_error_norm"].append(_norm(e))
        self._write("true_outputs", k, y_true)
        self._true_count += 1
        self._prune(k)

    @property
    def true_count(self) -> int:
        """Iterations (from 0) whose noise-free outputs are recorded."""
        return self._true_count

    @property
    def has_true(self) -> bool:
        return self._true_count > 0 and self._true_count == self.count

    # -- reading back -----------------------------------------------------
    def kept_iterations(self) -> np.ndarray:
        """Indices k whose signals are held in memory."""
        if self.keep == "all":
            return np.arange(self.count)
        return np.array(sorted(self._mem["inputs"]), dtype=int)

    def signals(self, name: str) -> np.ndarray | None:
        """The kept iterations of one signal, ``(len(kept), M, N)``, or None."""
        if name == "true_outputs" and not self.has_true:
            return None
        ks = self.kept_iterations()
        if not ks.size:
            return np.empty((0, self.M, self.N))
        if self.keep == "all":   # iterations 0..count-1, a view of the filled part
            return self._all[name][:ks.size]
        return np.stack([self._mem[name][int(k)] for k in ks])

    def summary(self) -> dict:
        """Per-iteration summaries: ``error_max (K+1, M)``, ``error_norm (K+1,)`` and,
        with noise-free outputs, ``true_error_max`` and ``true_error_norm``."""
        out = {"error_max": np.array(self._sum["error_max"]).reshape(self.count, self.M),
               "error_norm": np.array(self._sum["error_norm"], dtype=float)}
        if self.has_true:
            out["true_error_max"] = np.array(self._sum["true_error_max"]).reshape(self.count, self.M)
            out["true_error_norm"] = np.array(self._sum["true_error_norm"], dtype=float)
        return out

    def close(self, meta: dict | None = None) -> None:
        """Flush the streamed files and write ``stream.json`` (iterations recorded)."""
        if self.stream is None:
            return
        for m in self._maps.values():
            m.flush()
        info = {"format": STREAM_FORMAT, "iterations": self.count, "true_outputs": self.has_true,
                "shape": [self.K + 1, self.M, self.N]}
        (self.stream / "stream.json").write_text(json.dumps(info))
        self._maps.clear()
