"""The identified model: what identification hands to the laws, the analysis and the run.

Every identification design gives one of the types here, and every consumer
reads it through the attributes of :class:`IdentifiedModel`, which all of them
carry:

* :class:`IdentificationResult`: the paper's N-step estimate (Theorems 1, 3;
  Remark 4) of the IOCPs ĝ_j(t) and of the lifted matrices Ĝ_j (eq. 3.1);
* :class:`DesignResult`: the same from a least-squares perturbation design
  (comb, random, auto), with its band and the residual noise estimate;
* :class:`NoIdentification`: ``method = "none"``, no trials and no model.

The lifted matrices are kept whole ``(M, N, N)``, as a :class:`LiftedBand`
(the entries of lag t − s <= w only) or not at all; how much is kept follows
from the memory given (:func:`lifted_kept`), and the trials of one batch are
sized by :func:`batch_size`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from masilc._validation import positive_int
from masilc.errors import MasilcError

__all__ = ["IdentifiedModel", "IdentificationResult", "DesignResult", "NoIdentification", "method_of",
           "LiftedBand", "band_length", "DEFAULT_MEMORY", "lifted_kept", "DEFAULT_BATCH_MEMORY", "trial_bytes",
           "batch_size"]


class IdentifiedModel:
    """What every identification result carries (the base of the result types).

    Attributes
    ----------
    method : str
        The design that ran: "n-step", "comb", "random", "auto" or "none".
    trials : int
        Plant trials the identification used.
    repeats : int
        Q, experiments averaged (0 without identification).
    iocp : ndarray, shape (M, N), or None
        ĝ_j(t) = ĉ_j(t+1) b̂_j(t); None without identification.
    lifted : ndarray, shape (M, N, N), or LiftedBand, or None
        Ĝ_j (eq. 3.1), None when not kept.
    variance : ndarray, shape (M, N), or None
        Sample variance of the single-experiment IOCP estimates (Q > 1).
    experiments : ndarray, shape (Q, M, N), or None
        The single-experiment estimates, when kept.
    base_outputs : ndarray, shape (Q, M, N), or None
        Measured outputs of the base trials (input u0).
    delta : ndarray, shape (M, N), or None
        The perturbations δ_j(t).
    noise_std : float or None
        An estimate of the noise level χ from the fit's residuals (designs
        with spare trials), None otherwise.
    base_estimate : ndarray, shape (M, N), or None
        The least-squares estimate of the noise-free output of u0.
    bandwidth : int or None
        w: Markov parameters identified per row; None for every lag.
    details : dict or None
        JSON-able facts of the design.
    diagnostics : dict or None
        What the trials say about their own noise
        (:func:`masilc.identification.diagnostics.diagnose`).
    estimator : object or None
        The normal equations of a least-squares design
        (:class:`~masilc.identification.banded.BandedLeastSquares`), which
        online refinement continues; None for the N-step estimate.

    The property :attr:`standard_error` is the standard error of ``iocp``,
    sqrt(variance / Q) (Theorem 3).
    """

    __slots__ = ()

    @property
    def standard_error(self) -> np.ndarray | None:
        """Standard error of ``iocp`` (sqrt(variance / Q)), or None if there is no variance."""
        return None if self.variance is None else np.sqrt(self.variance / self.repeats)


@dataclass(frozen=True)
class IdentificationResult(IdentifiedModel):
    """Identified IOCPs and lifted matrices.

    Attributes
    ----------
    iocp : ndarray, shape (M, N)
        ĝ_j(t), the mean over Q experiments of the estimate (Remark 4).
    variance : ndarray, shape (M, N), or None
        Sample variance (ddof = 1) over the Q experiments of the
        single-experiment estimate (tends to 2χ²/δ², Theorem 3); None if Q = 1.
    experiments : ndarray, shape (Q, M, N), or None
        The single-experiment estimates (None when not kept).
    lifted : ndarray, shape (M, N, N), or LiftedBand, or None
        Ĝ_j: the mean output differences divided by δ, column t from trial t
        (lower triangular by causality of eq. 2.1); a :class:`LiftedBand`
        (the entries of lag t − s <= w only) or None when the identification
        was asked to keep less (see
        :class:`~masilc.identification.nstep.IdentificationAccumulator`).
    base_outputs : ndarray, shape (Q, M, N)
        Measured outputs of the base trials (input u0); ``(1, M, N)``, the
        first experiment's, when the single experiments were not kept.
    delta : ndarray, shape (M, N)
    repeats : int
    trials : int
        Plant trials used, Q·(N+1).
    diagnostics : dict or None
        What the trials say about their own noise and whether the estimate
        carries information (:func:`masilc.identification.diagnostics.diagnose`).
    method, bandwidth, noise_std, base_estimate, details, estimator
        As in :class:`IdentifiedModel` ("n-step", every lag, no residual
        estimate, no details for the paper's method).
    """

    iocp: np.ndarray
    variance: np.ndarray | None
    experiments: np.ndarray
    lifted: np.ndarray
    base_outputs: np.ndarray
    delta: np.ndarray
    repeats: int
    trials: int
    diagnostics: dict | None = None
    method: str = "n-step"
    bandwidth: int | None = None
    noise_std: float | None = None
    base_estimate: np.ndarray | None = None
    details: dict | None = None
    estimator: object = field(default=None, compare=False, repr=False)


@dataclass(frozen=True)
class DesignResult(IdentificationResult):
    """An identification by least squares on a perturbation design.

    :class:`IdentificationResult` with the design's name, its band and the
    residual noise estimate (every consumer of one accepts it).  Its
    attributes besides those of IdentificationResult:

    Attributes
    ----------
    method : str
        "comb", "random", "auto" (what ran).
    bandwidth : int
        w: Markov parameters identified per row (``lifted`` is zero below the band).
    noise_std : float or None
        Residual standard deviation of the fit (an estimate of χ), None
        without spare trials.
    base_estimate : ndarray, shape (M, N), or None
        The least-squares estimate of the noise-free output of u0
        (``base_outputs`` holds the measured base trial, as for N-step).
    details : dict
        JSON-able facts of the design (spacing, trials, what auto chose and why).
    """

    method: str = "comb"
    bandwidth: int | None = 1


@dataclass(frozen=True)
class NoIdentification(IdentifiedModel):
    """``method = "none"``: no identification trials and no model.

    Only laws with ``needs = "none"`` (model-free ones) can learn with it.
    """

    n_agents: int
    horizon: int
    method: str = "none"
    trials: int = 0
    iocp: None = None
    lifted: None = None
    variance: None = None
    repeats: int = 0
    details: dict | None = None
    experiments: None = None
    base_outputs: None = None
    delta: None = None
    diagnostics: None = None
    noise_std: None = None
    base_estimate: None = None
    bandwidth: int | None = 0
    estimator: None = None


def method_of(identification) -> str:
    """The design name of an identification result, "none" for None."""
    return "none" if identification is None else identification.method


# --------------------------------------------------------------------------- the lifted band

def band_length(lag: int, horizon: int) -> int:
    """Entries of one agent's band of lag w over N samples: (w+1)·N − w(w+1)/2."""
    return (lag + 1) * horizon - lag * (lag + 1) // 2


class LiftedBand:
    """The identified Ĝ_j kept as a band: the entries of lag ``0 <= t − s <= w``.

    Stored packed (Ĝ is causal, eq. 2.1: nothing above the diagonal is
    kept, nor the corner past t = N − 1): lag d's N − d entries
    ``Ĝ_j[s + d, s]``, s = 0..N−d−1, one after the other, d = 0..w, in
    :attr:`packed` ``(M, (w+1)·N − w(w+1)/2)``.

    Parameters
    ----------
    data : ndarray, shape (M, w+1, N)
        ``data[j, d, s] = Ĝ_j[s + d, s]``; entries with s + d >= N are ignored.

    Notes
    -----
    Memory M·((w+1)·N − w(w+1)/2) floats instead of M·N².  Analysis on a
    band treats the entries beyond the lag as zero, so its figures are
    those of Ĝ with the Markov parameters of lag > w dropped (exact when
    they vanish).
    """

    def __init__(self, data: np.ndarray):
        data = np.asarray(data, dtype=float)
        if data.ndim != 3 or data.shape[1] < 1 or data.shape[1] > data.shape[2]:
            raise MasilcError(f"band: expected shape (M, w+1, N) with 0 <= w < N, got {data.shape}")
        M, w1, N = data.shape
        packed = np.empty((M, band_length(w1 - 1, N)))
        self._set(packed, w1 - 1, N)
        for d in range(w1):
            self.lag_entries(d)[:] = data[:, d, :N - d]

    @classmethod
    def from_packed(cls, packed: np.ndarray, horizon: int) -> "LiftedBand":
        """A band from its :attr:`packed` entries ``(M, L)`` (not copied); the lag follows from L and N."""
        packed = np.asarray(packed, dtype=float)
        N = positive_int(horizon, "horizon N")
        lengths = np.cumsum(N - np.arange(N))           # band_length(w, N) for w = 0..N-1
        L = packed.shape[1] if packed.ndim == 2 else -1
        w = int(np.searchsorted(lengths, L))
        if packed.ndim != 2 or w >= N or lengths[w] != L:
            raise MasilcError(f"band: expected packed entries (M, (w+1)·N − w(w+1)/2) with N = {N}, "
                              f"got shape {packed.shape}")
        band = cls.__new__(cls)
        band._set(packed, w, N)
        return band

    def _set(self, packed: np.ndarray, lag: int, horizon: int) -> None:
        self.packed = packed
        self._lag, self._n = lag, horizon
        d = np.arange(lag + 2)
        self._offsets = d * horizon - d * (d - 1) // 2   # where lag d starts

    def lag_entries(self, d: int) -> np.ndarray:
        """``Ĝ_j[s + d, s]`` for s = 0..N−d−1, ``(M, N − d)`` (a view)."""
        return self.packed[:, self._offsets[d]:self._offsets[d + 1]]

    @property
    def lag(self) -> int:
        """w, the largest lag t − s kept."""
        return self._lag

    @property
    def shape(self) -> tuple[int, int, int]:
        return (self.packed.shape[0], self._n, self._n)

    @property
    def data(self) -> np.ndarray:
        """The band as ``(M, w+1, N)``, ``data[j, d, s] = Ĝ_j[s + d, s]``, zero where s + d >= N (a new array)."""
        M, N, _ = self.shape
        out = np.zeros((M, self._lag + 1, N))
        for d in range(self._lag + 1):
            out[:, d, :N - d] = self.lag_entries(d)
        return out

    def diagonal(self) -> np.ndarray:
        """ĝ_j(t) = Ĝ_j[t, t], ``(M, N)``."""
        return self.lag_entries(0)

    def to_dense(self) -> np.ndarray:
        """Ĝ_j with zeros beyond the lag, ``(M, N, N)`` (for small sizes)."""
        M, N, _ = self.shape
        G = np.zeros((M, N, N))
        for d in range(self._lag + 1):
            s = np.arange(N - d)
            G[:, s + d, s] = self.lag_entries(d)
        return G

    def matvec(self, x: np.ndarray) -> np.ndarray:
        """``Ĝ_j x_j`` for every agent: x ``(M, N)`` -> ``(M, N)``."""
        out = self.lag_entries(0) * x
        N = x.shape[1]
        for d in range(1, self._lag + 1):
            out[:, d:] += self.lag_entries(d) * x[:, :N - d]
        return out

    def rmatvec(self, y: np.ndarray) -> np.ndarray:
        """``Ĝ_jᵀ y_j`` for every agent: y ``(M, N)`` -> ``(M, N)``."""
        out = self.lag_entries(0) * y
        N = y.shape[1]
        for d in range(1, self._lag + 1):
            out[:, :N - d] += self.lag_entries(d) * y[:, d:]
        return out

    def __eq__(self, other) -> bool:
        return (isinstance(other, LiftedBand) and self.shape == other.shape and self.lag == other.lag
                and np.array_equal(self.packed, other.packed))

    def __repr__(self) -> str:
        M, N, _ = self.shape
        return f"LiftedBand(M={M}, N={N}, lag={self.lag})"


# --------------------------------------------------------------------------- memory sizing

#: Memory for the identification's working set when not told otherwise (bytes).
DEFAULT_MEMORY = 1 << 30


def lifted_kept(lifted, M: int, N: int, memory: int):
    """Resolve the ``lifted`` option to "full", "none" or a lag w (int)."""
    if lifted in ("full", "none"):
        return lifted
    if lifted == "auto":
        if 8 * M * N * N <= memory // 2:
            return "full"
        w = int(memory // 2 // (8 * M * N)) - 1
        return max(0, min(w, N - 1))
    if isinstance(lifted, (int, np.integer)) and not isinstance(lifted, bool) and lifted >= 0:
        return "full" if lifted >= N - 1 else int(lifted)
    raise MasilcError(f"lifted: expected 'auto', 'full', 'none' or a lag w >= 0, got {lifted!r}")


def trial_bytes(n_agents: int, horizon: int) -> int:
    """Working memory of one trial in a batch: input, output and the simulator's copies."""
    return 6 * 8 * n_agents * horizon


#: Memory for one batch of trials when not told otherwise (bytes).
DEFAULT_BATCH_MEMORY = 256 << 20


def batch_size(n_agents: int, horizon: int, batch_memory: int = DEFAULT_BATCH_MEMORY) -> int:
    """Trials per batch that fit ``batch_memory`` bytes (at least one)."""
    return max(1, int(batch_memory) // trial_bytes(n_agents, horizon))
