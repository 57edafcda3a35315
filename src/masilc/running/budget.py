"""What a run needs, estimated before anything is allocated: peak memory and plant trials.

A run of M agents over N samples with Q identification experiments and K
learning iterations costs Q·(N+1) + K plant trials, and its memory is the
sum of the arrays it holds at its peak.  :func:`estimate_run` adds them up
part by part (each part is one line below, in float64 words, so a change
of the memory profile, e.g. streaming identification, is a change of one
line), and :func:`check` compares the total with what this machine can
give (:func:`available_memory`: free RAM, the address-space limit of
``ulimit -v`` and the cgroup limit, whichever is smallest) and refuses,
with both figures in the message, a run that cannot fit.  An explicit
override (``allow_large=True``, ``--allow-large``) lets a user who knows
better go on.
"""

from __future__ import annotations

import ctypes
import os
import sys
try:
    import resource
except ImportError:  # Windows: no rlimits
    resource = None
from dataclasses import dataclass, field

from masilc.errors import MasilcError
from masilc.identification.model import DEFAULT_BATCH_MEMORY, DEFAULT_MEMORY, band_length, lifted_kept, trial_bytes

__all__ = ["Estimate", "BudgetError", "estimate_run", "estimate_prediction", "estimate_scenario",
           "available_memory", "check", "format_bytes", "MAX_TRIALS"]

_WORD = 8  # bytes of a float64
#: Dense lifted error maps T are built up to this many rows (analysis/spectral.py: DENSE_NORM_LIMIT).
_DENSE_MAP_LIMIT = 400
#: Baseline of the interpreter with numpy, scipy and matplotlib loaded.
_BASELINE = 200 * 2**20
#: Most plant trials one run may plan (a run of 10^12 iterations would never end).
MAX_TRIALS = 10**9


class BudgetError(MasilcError):
    """A run would need more memory (or trials) than this machine can give."""


@dataclass(frozen=True)
class Estimate:
    """An estimated peak and its parts.

    Attributes
    ----------
    what : str
        What is estimated ("run", "prediction", "scenario").
    parts : dict of str to int
        Bytes per part; the peak is their sum.
    trials : int
        Plant trials the run plans.
    """

    what: str
    parts: dict = field(default_factory=dict)
    trials: int = 0

    @property
    def peak_bytes(self) -> int:
        return int(sum(self.parts.values()))

    def describe(self) -> str:
        top = sorted(self.parts.items(), key=lambda kv: -kv[1])[:3]
        return ", ".join(f"{name} {format_bytes(b)}" for name, b in top if b)


def format_bytes(n: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if abs(n) < 1024 or unit == "PiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.3g} {unit}"
        n /= 1024
    return f"{n:.3g} EiB"  # pragma: no cover


def _sim_words(M: int, N: int, state: int) -> int:
    """The simulator's stacked A (N, n, n, M), b and c (N, n, M)."""
    return N * M * (state * state + 2 * state)


def _dense_map_words(M: int, N: int) -> int:
    """The analysis: dense T up to the dense limit, else the Lanczos vectors of ||T||_2 (analysis/spectral.py)."""
    rows = M * N
    return 3 * rows * rows if rows <= _DENSE_MAP_LIMIT else 24 * M * N


def _lifted_words(kept, M: int, N: int) -> int:
    """Floats of the retained Ĝ: whole, a packed band of lag w, or none."""
    if kept == "full":
        return M * N * N
    if kept == "none":
        return 0
    return M * band_length(int(kept), N)


def estimate_run(M: int, N: int, Q: int, K: int, *, state: int = 1, analysis: bool = True,
                 true_outputs: bool = True, batch_memory: int | None = -1, memory: int | None = -1,
                 keep="all", needs: str = "iocp", lifted="auto") -> Estimate:
    """Peak memory and trials of :func:`masilc.run` on the built-in simulator.

    Parameters
    ----------
    M, N, Q, K : int
        Agents, horizon, identification experiments (0: an identification
        passed in), learning iterations.
    state : int
        Largest state size n of an agent.
    analysis : bool
        Whether the convergence figures are computed.
    true_outputs : bool
        Whether noise-free outputs of every iteration are kept (simulators).
    batch_memory : int, optional
        Bytes one batch of identification trials may take (trials stream in
        batches; default that of :func:`masilc.run`); None: all Q(N+1) trials at once.
    memory : int, optional
        Bytes the retained identification estimate may take (Ĝ is banded
        beyond half of it; default that of :func:`masilc.run`); None: the full Ĝ.
    keep : "all", "last", "none" or int
        Which iterations' signals the history keeps.
    needs : "none", "iocp" or "lifted"
        What the law needs (``law.needs``): a law that needs the lifted
        matrices keeps the whole Ĝ_j whatever ``memory`` and ``analysis``,
        and builds its own K_j ``(M, N, N)`` from it.
    lifted : "auto", "full", "none" or int
        The ``lifted`` option of :func:`masilc.run` (what of Ĝ the analysis keeps).

    Notes
    -----
    The parts follow what :class:`~masilc.running.campaign.Campaign` allocates:
    Ĝ is kept whole when the law needs it, else (analysis on) as
    :func:`~masilc.identification.model.lifted_kept` resolves
    ``lifted`` within ``memory``, else not at all.
    """
    batch_memory = DEFAULT_BATCH_MEMORY if batch_memory == -1 else batch_memory
    memory = DEFAULT_MEMORY if memory == -1 else memory
    trials = Q * (N + 1)
    signal = M * N
    if batch_memory is None:
        batch = trials * signal * _WORD
    else:  # whole trials: at least one, however small the budget
        batch = min(trials, max(1, int(batch_memory) // trial_bytes(M, N))) * signal * _WORD
    if needs == "lifted":
        kept = "full"
    elif not analysis or Q == 0:   # nothing kept, or an identification passed in (already in memory)
        kept = "none"
    else:
        kept = lifted_kept(lifted, M, N, DEFAULT_MEMORY if memory is None else int(memory))
    lifted_bytes = (3 * M * N * N if memory is None else _lifted_words(kept, M, N)) * _WORD if Q else 0
    # the single experiments and base outputs are kept when they fit a quarter of ``memory``
    kept_experiments = 2 * Q * signal if memory is None or 16 * Q * signal <= int(memory) // 4 else 5 * signal
    if isinstance(keep, str) and keep in ("last", "none"):
        kept_its = 1
    elif isinstance(keep, int) and not isinstance(keep, bool) and keep >= 1:
        kept_its = K // keep + 2
    else:  # "all" (an invalid policy is refused by the campaign)
        kept_its = K + 1
    # a law on the lifted matrices holds K_j (M, N, N); its analysis takes a scaled copy of it
    law_bytes = M * N * N * _WORD if needs == "lifted" else 2 * signal * _WORD
    analysis_bytes = 0
    if analysis and (needs == "lifted" or kept != "none"):
        # T (dense or its Lanczos vectors; Ĝ is read in place: measured 5 MiB at M = 50, N = 400)
        # and the law's operator γ K_j, a copy of K_j
        analysis_bytes = _dense_map_words(M, N) * _WORD + (law_bytes if needs == "lifted" else 0)
    parts = {
        "agents": _sim_words(M, N, state) * _WORD,
        # one batch of identification inputs and outputs, the simulator's copy and the estimate's accumulators
        "identification trials": 4 * batch + kept_experiments * _WORD if Q else 0,
        # the identified lifted matrices (whole, or their packed band within ``memory``)
        "lifted matrices": lifted_bytes,
        "law": law_bytes,
        # u, y, xi (and noise-free y) of the kept iterations, one temporary of that size, and summaries
        "learning history": ((4 if true_outputs else 3) + 1) * kept_its * signal * _WORD + 4 * (K + 1) * M * _WORD,
        "analysis": analysis_bytes,
        "interpreter": _BASELINE,
    }
    return Estimate("run", parts, trials + K)


def estimate_prediction(M: int, N: int, K: int, *, state: int = 1) -> Estimate:
    """``masilc check --predict``: noise-free identification (N+1 trials), the analysis and e_k for k = 0..K."""
    parts = {
        "agents": _sim_words(M, N, state) * _WORD,
        "identification trials": 4 * (N + 1) * M * N * _WORD,
        "lifted matrices": 3 * M * N * N * _WORD,
        "analysis": _dense_map_words(M, N) * _WORD,
        "predicted errors": 2 * (K + 1) * M * N * _WORD,
        "interpreter": _BASELINE,
    }
    return Estimate("prediction", parts, N + 1)


def estimate_scenario(M: int, N: int, groups: list[int]) -> Estimate:
    """What loading a scenario file builds: the reference, u0, each group's matrices (state sizes ``groups``)."""
    parts = {
        "reference and u0": (3 * N + 2 * M * N) * _WORD,
        # each formula entry is evaluated over t with a few temporaries
        "agent matrices": sum(N * (n * n + 2 * n) * 4 for n in groups) * _WORD,
        "interpreter": _BASELINE,
    }
    return Estimate("scenario", parts, 0)


def _meminfo_available() -> int | None:
    """Available RAM: Linux's MemAvailable, else the OS's figure (:func:`_os_available`)."""
    if not os.path.exists("/proc/meminfo"):
        return _os_available()
    try:
        with open("/proc/meminfo", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        return None
    return None


def _os_available() -> int | None:
    """Free RAM where there is no /proc: ``sysconf`` (the BSDs, some macOS builds) or
    ``GlobalMemoryStatusEx`` (Windows); None if the OS tells nothing (the budget is then not checked)."""
    if sys.platform == "win32":
        class _Status(ctypes.Structure):
            _fields_ = [("dwLength", ctypes.c_ulong), ("dwMemoryLoad", ctypes.c_ulong),
                        ("ullTotalPhys", ctypes.c_ulonglong), ("ullAvailPhys", ctypes.c_ulonglong),
                        ("ullTotalPageFile", ctypes.c_ulonglong), ("ullAvailPageFile", ctypes.c_ulonglong),
                        ("ullTotalVirtual", ctypes.c_ulonglong), ("ullAvailVirtual", ctypes.c_ulonglong),
                        ("ullAvailExtendedVirtual", ctypes.c_ulonglong)]

        status = _Status()
        status.dwLength = ctypes.sizeof(_Status)
        if ctypes.windll.kernel32.GlobalMemoryStatusEx(ctypes.byref(status)):  # type: ignore[attr-defined]
            return int(status.ullAvailPhys)
        return None
    try:
        return int(os.sysconf("SC_AVPHYS_PAGES")) * int(os.sysconf("SC_PAGE_SIZE"))
    except (ValueError, OSError, AttributeError):
        return None


def _address_space_left() -> int | None:
    if resource is None:
        return None
    soft, _ = resource.getrlimit(resource.RLIMIT_AS)
    if soft == resource.RLIM_INFINITY:
        return None
    used = 0
    try:
        with open("/proc/self/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("VmSize:"):
                    used = int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return max(soft - used, 0)


def _cgroup_left() -> int | None:
    try:
        with open("/sys/fs/cgroup/memory.max", encoding="ascii") as fh:
            limit = fh.read().strip()
        if limit == "max":
            return None
        with open("/sys/fs/cgroup/memory.current", encoding="ascii") as fh:
            current = int(fh.read().strip())
        return max(int(limit) - current, 0)
    except (OSError, ValueError):
        return None


def available_memory() -> tuple[int | None, str]:
    """Bytes this process can still allocate, and where the figure comes from (None if unknown)."""
    figures = [(v, name) for v, name in ((_meminfo_available(), "available RAM"),
                                          (_address_space_left(), "address space left under ulimit -v"),
                                          (_cgroup_left(), "cgroup memory limit left"))
               if v is not None]
    if os.environ.get("MASILC_MEMORY_LIMIT"):
        try:
            figures.append((int(float(os.environ["MASILC_MEMORY_LIMIT"])), "MASILC_MEMORY_LIMIT"))
        except ValueError:
            pass
    if not figures:
        return None, "unknown"
    return min(figures)


def check(estimate: Estimate, *, allow_large: bool = False, option: str = "allow_large=True") -> Estimate:
    """Refuse ``estimate`` if it cannot fit, unless ``allow_large``.

    Raises
    ------
    BudgetError
        With the estimate, its largest parts and the machine's figure.
    """
    if allow_large:
        return estimate
    if estimate.trials > MAX_TRIALS:
        raise BudgetError(f"{estimate.what}: plans {estimate.trials:.3g} plant trials, more than the "
                          f"{MAX_TRIALS:.0e} masilc runs; lower the iterations or horizon, or pass {option}")
    free, source = available_memory()
    if free is not None and estimate.peak_bytes > free:
        raise BudgetError(f"{estimate.what}: needs an estimated {format_bytes(estimate.peak_bytes)} of memory "
                          f"({estimate.describe()}), but this machine has {format_bytes(free)} ({source}); "
                          f"lower the horizon, agents, repeats or iterations, or pass {option} to try anyway")
    return estimate
