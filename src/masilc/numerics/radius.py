"""Certified bounds on the spectral radius and the 2-norm of a sparse matrix.

The analysis needs ρ(A) for sparse M × M matrices A = I − diag(r) P
(eq. 3.21 reordered time-major; Topology's ρ(I − P)) and ‖B‖₂ for
B = I − P (Theorem 2), with M up to 10⁵.  Graphs with a long cycle (a
ring) have eigenvalues of nearly equal modulus, on which ARPACK and power
iteration stall; this module returns an interval ``[lower, upper]``
instead of a single estimate, and figures that decide convergence use
``upper``.

Nonnegative matrices (the usual case: r ≥ 0 and r_j P_jj ≤ 1 make
I − diag(r) P ≥ 0 entrywise) get bounds that are certain and tight, by
the Collatz–Wielandt inequalities: for A ≥ 0 and any vector x > 0,

    min_i (A x)_i / x_i  <=  ρ(A)  <=  max_i (A x)_i / x_i.

The vector x comes from

1. power iteration on A + cI (c > 0 removes periodicity and leaves the
   ratios shifted by exactly c), capped at ``power_steps`` products: fast
   where the graph mixes quickly (random sparse graphs);
2. where it does not (a ring, a long chain closed into a cycle), Noda's
   inverse iteration x <- (σ I − A)⁻¹ x with σ the current upper bound
   (Noda 1971; quadratically convergent).  σ I − A is then a nonsingular
   M-matrix, so its sparse LU needs no pivoting and keeps x > 0; it is
   factorised in reverse Cuthill–McKee order and only when the envelope
   of that order (which bounds the fill) is at most :data:`LU_ENTRIES`.

Each ratio is a sum of k_i nonnegative terms and one division, so its
computed value is within (k_i + 2)·ε of the exact one; both ends are
widened by that much, and the interval is then certain up to that
rounding.  The stopping rule is ``upper − lower <= rtol · upper``.

Signed matrices: strongly connected components (a permutation makes A
block triangular, so ρ(A) is the largest ρ of the diagonal blocks) are
treated one by one; a block of one entry is exact; a nonnegative (or
nonpositive) block as above; other blocks up to :data:`DENSE_LIMIT` rows by
a dense eigenvalue routine (``[v, v]``, exact up to rounding amplified by
the eigenvalue's condition number), larger ones by the certain upper
bounds ρ(A) <= ρ(|A^k|)^(1/k), k = 1, 2, 4, 8 (|A^2k| <= |A^k|², so they
decrease with k and tend to ρ(A); powers are formed while they stay
sparse, :data:`POWER_NNZ_FACTOR`), the certain lower bounds
(|tr(A^k)|/m)^(1/k) from the same powers, and, when the off-diagonal entries are nonnegative
(a Metzler block, A + cI ≥ 0), the certain lower bound |α| with α the
Perron root of A + cI minus c, an eigenvalue of A.

‖B‖₂² = ρ(BᵀB): for B of one sign BᵀB ≥ 0 and the bounds above apply;
otherwise, up to :data:`DENSE_LIMIT` rows, one dense SVD, and beyond it
‖B‖₂ <= ‖|B|‖₂ (certain) and a Rayleigh quotient of BᵀB at a
Lanczos vector (certain lower bound) give the interval.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from masilc._threads import blas_threads
from masilc.errors import MasilcError

if TYPE_CHECKING:   # scipy.sparse is imported by the functions that compute (Bounds alone needs none)
    import scipy.sparse as sp

__all__ = ["Bounds", "DENSE_LIMIT", "LU_ENTRIES", "collatz_wielandt", "perron_bounds", "block_bounds",
           "quick_upper", "radius_bounds", "norm2_bounds", "strong_components"]

EPS = float(np.finfo(float).eps)
#: Signed blocks up to this many rows get a dense eigenvalue routine.
DENSE_LIMIT = 2000
#: Largest envelope (entries of L and U together) of a sparse LU for Noda's iteration.
LU_ENTRIES = 20_000_000
#: Products of the power phase when the LU would be too large.
POWER_STEPS_NO_LU = 3000
#: Powers A^k of a signed block are formed while their nonzeros stay within this multiple of A's.
POWER_NNZ_FACTOR = 16
#: Relative width beyond which a signed block's interval is narrowed by powers of A.
WIDE = 1e-3
#: Default relative width of an interval at which iterations stop.
RTOL = 1e-12


@dataclass(frozen=True)
class Bounds:
    """An interval ``lower <= value <= upper`` of a spectral radius or norm.

    Attributes
    ----------
    lower, upper : float
    method : str
        How it was obtained ("exact", "dense", "perron", "abs", "metzler", "rayleigh", ...).
    iterations : int
        Matrix products or factorisations spent.
    order : tuple or None
        The envelope ordering a Perron iteration used (reused for a matrix of the same pattern).
    """

    lower: float
    upper: float
    method: str
    iterations: int = 0
    order: tuple | None = field(default=None, repr=False, compare=False)

    @property
    def width(self) -> float:
        """upper − lower."""
        return self.upper - self.lower

    def to_list(self) -> list[float]:
        return [float(self.lower), float(self.upper)]

    def scaled(self, fn) -> "Bounds":
        """The interval mapped through a nondecreasing function ``fn``."""
        return Bounds(float(fn(self.lower)), float(fn(self.upper)), self.method, self.iterations)


def _csr(A, name: str = "A") -> sp.csr_array:
    import scipy.sparse as sp   # start-up: scipy.sparse (~0.1 s) is loaded where sparse algebra is done

    A = sp.csr_array(A, dtype=float) if sp.issparse(A) else sp.csr_array(np.asarray(A, dtype=float))
    if A.ndim != 2 or A.shape[0] != A.shape[1]:
        raise MasilcError(f"{name}: expected a square matrix, got shape {A.shape}")
    if not np.all(np.isfinite(A.data)):
        raise MasilcError(f"{name}: non-finite entries")
    A.sum_duplicates()
    A.eliminate_zeros()
    return A


def _margin(A: sp.csr_array) -> float:
    """Relative rounding error of a computed Collatz–Wielandt ratio: (max row length + 2)·ε."""
    rowlen = int(np.diff(A.indptr).max()) if A.shape[0] else 0
    return (rowlen + 2) * EPS


def collatz_wielandt(A, x, *, margin: float | None = None) -> tuple[float, float]:
    """Certain bounds ``(lower, upper)`` on ρ(A) of a nonnegative A from a vector x > 0.

    Parameters
    ----------
    A : sparse matrix, shape (m, m), entries >= 0
    x : ndarray, shape (m,), entries > 0
    margin : float, optional
        Relative widening for rounding (default (max row length + 2)·ε).

    Returns
    -------
    lower, upper : float
        ``(0, inf)`` if x is not positive and finite.
    """
    x = np.asarray(x, dtype=float)
    if not (np.all(x > 0) and np.all(np.isfinite(x))):
        return 0.0, np.inf
    with np.errstate(over="ignore", invalid="ignore"):
        ratio = (A @ x) / x
    if not np.all(np.isfinite(ratio)):
        return 0.0, np.inf
    mg = _margin(A) if margin is None else margin
    return max(0.0, float(ratio.min()) * (1 - mg)), float(ratio.max()) * (1 + mg)


def _envelope_order(A: sp.csr_array):
    """Reverse Cuthill–McKee order of A's symmetrised pattern and the envelope it gives."""
    # start-up: scipy.sparse (~0.1 s) is loaded where sparse algebra is done
    import scipy.sparse as sp   # start-up: scipy.sparse (~0.1 s) is loaded where sparse algebra is done
    from scipy.sparse.csgraph import reverse_cuthill_mckee

    pattern = sp.csr_array((np.ones(A.nnz), A.indices, A.indptr), shape=A.shape)
    sym = (pattern + pattern.T).tocsr()
    order = reverse_cuthill_mckee(sym, symmetric_mode=True)
    B = sym[order][:, order].tocsr()
    first = np.minimum.reduceat(B.indices, B.indptr[:-1]) if B.nnz else np.zeros(0, int)
    envelope = int(np.sum(np.arange(A.shape[0]) - np.minimum(first, np.arange(A.shape[0]))))
    return order, 2 * envelope + A.shape[0]


def perron_bounds(A, *, rtol: float = RTOL, x0=None, power_steps: int | None = None, noda_steps: int = 40,
                  lu_entries: int | None = None, order=None) -> tuple[Bounds, np.ndarray]:
    """Certain bounds on the Perron root ρ(A) of a nonnegative matrix (see the module doc).

    Parameters
    ----------
    A : ndarray or sparse matrix, shape (m, m), entries >= 0
    rtol : float
        Stop once ``upper − lower <= rtol·upper``.
    x0 : ndarray, shape (m,), optional
        A positive starting vector (e.g. the vector of a nearby matrix).
    power_steps : int, optional
        Products of the power phase (default 30, or 3 from a given ``x0``).
    noda_steps : int
        Sparse LU factorisations of Noda's phase.
    lu_entries : int, optional
        Envelope limit of the LU (default :data:`LU_ENTRIES`); beyond it the
        power phase goes on for :data:`POWER_STEPS_NO_LU` more products instead.
    order : tuple, optional
        ``(permutation, envelope)`` of A's pattern from an earlier call
        (``bounds.order``), reused for a matrix of the same pattern.

    Returns
    -------
    bounds : Bounds
    x : ndarray, shape (m,)
        The positive vector the bounds come from (a warm start for a nearby matrix).
    """
    A = _csr(A)
    if A.nnz and A.data.min() < 0:
        raise MasilcError("perron_bounds: A must be entrywise nonnegative")
    m = A.shape[0]
    if m == 0:
        return Bounds(0.0, 0.0, "exact"), np.ones(0)
    if A.nnz == 0:
        return Bounds(0.0, 0.0, "exact"), np.ones(m)
    mg = _margin(A)
    x = np.ones(m) if x0 is None else np.array(x0, dtype=float)
    if x.shape != (m,) or not np.all(x > 0):
        x, x0 = np.ones(m), None
    if power_steps is None:
        power_steps = 30 if x0 is None else 3
    best = [0.0, np.inf, x.copy()]
    steps = 0

    def done():
        return best[1] - best[0] <= rtol * best[1]

    def note(x_new, Ax=None):
        """Take the Collatz–Wielandt bounds of x_new; ``Ax`` if already computed."""
        if Ax is None:
            lo_, up_ = collatz_wielandt(A, x_new, margin=mg)
        else:
            with np.errstate(over="ignore", invalid="ignore"):
                ratio = Ax / x_new
            if not np.all(np.isfinite(ratio)):
                return
            lo_, up_ = max(0.0, float(ratio.min()) * (1 - mg)), float(ratio.max()) * (1 + mg)
        if up_ < best[1]:
            best[1], best[2] = up_, x_new.copy()
        best[0] = max(best[0], lo_)

    def power(n):
        nonlocal x, steps
        Ax = A @ x
        note(x, Ax)
        shift = 0.5 * best[1] if np.isfinite(best[1]) else 1.0
        for _ in range(n):
            if done():
                return
            y = Ax + shift * x                 # (A + cI) x: aperiodic, same Perron vector
            top = y.max()
            if not (np.isfinite(top) and top > 0):
                return
            x = y / top
            Ax = A @ x
            steps += 1
            note(x, Ax)

    power(power_steps)
    if not done():
        limit = LU_ENTRIES if lu_entries is None else lu_entries
        if order is None or len(order[0]) != m:
            order = _envelope_order(A)
        if order[1] <= limit:
            steps += _noda(A, order[0], best, note, done, rtol, noda_steps)
        else:
            power(POWER_STEPS_NO_LU)
    lo, up, x = best
    return Bounds(min(lo, up), up, "perron", steps, order), x


def _noda(A, order, best, note, done, rtol, max_steps) -> int:
    """Noda's inverse iteration in the envelope order; updates ``best`` through ``note``."""
    import scipy.sparse as sp   # start-up: scipy.sparse (~0.1 s) is loaded where sparse algebra is done
    from scipy.sparse.linalg import splu   # start-up: scipy.sparse (~0.1 s) is loaded where sparse algebra is done

    m = A.shape[0]
    with blas_threads():
        inv = np.empty(m, dtype=int)
        inv[order] = np.arange(m)
        Ap = A[order][:, order].tocsc()
        I = sp.eye_array(m, format="csc")
        x = best[2][order]
        steps = 0
        for _ in range(max_steps):
            if done():
                break
            up = best[1]
            sigma = up * (1 + max(1e-3 * rtol, 16 * EPS)) + np.finfo(float).tiny
            try:
                lu = splu(sp.csc_array(sigma * I - Ap), permc_spec="NATURAL", diag_pivot_thresh=0.0,
                          options={"SymmetricMode": True})
            except RuntimeError:           # exactly singular: sigma sits on the root to rounding
                break
            steps += 1
            with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
                y = lu.solve(x)
            top = np.max(y) if y.size else 0.0
            if not (np.all(np.isfinite(y)) and np.all(y > 0) and top > 0):
                break
            x = y / top
            before = best[1]
            note(x[inv])
            if best[1] >= before and not done():   # no progress: rounding floor reached
                break
        return steps


def strong_components(A) -> list[np.ndarray]:
    """Strongly connected components of the graph of A: a list of index arrays."""
    # start-up: scipy.sparse (~0.1 s) is loaded where sparse algebra is done
    from scipy.sparse.csgraph import connected_components

    n, labels = connected_components(_csr(A), directed=True, connection="strong")
    order = np.argsort(labels, kind="stable")
    bounds = np.searchsorted(labels[order], np.arange(n + 1))
    return [order[bounds[i]:bounds[i + 1]] for i in range(n)]


def block_bounds(A, *, rtol: float = RTOL, warm: dict | None = None, dense_limit: int | None = None,
                 lower: bool = True) -> tuple[Bounds, dict | None]:
    """Bounds on ρ(A) of one (irreducible) block of any sign (see the module doc).

    Parameters
    ----------
    A : sparse matrix, shape (m, m)
    rtol : float
    warm : dict, optional
        The state returned for a nearby matrix: positive vectors ``"abs"``
        (of |A|) and ``"shift"`` (of A + cI), used as starting vectors.
    dense_limit : int, optional
        Largest signed block for the dense routine (default :data:`DENSE_LIMIT`).
    lower : bool
        Also the lower bound of a signed block (a second Perron problem)
        and, when the interval is then wider than :data:`WIDE` (relative),
        the powers' bounds; without it the lower end is 0 and the upper
        end is ρ(|A|)'s.

    Returns
    -------
    bounds : Bounds
    state : dict or None
        Warm-start vectors for a nearby matrix (None after the dense routine);
        ``state["abs"]`` gives :func:`quick_upper` its certain bound.
    """
    import scipy.sparse as sp   # start-up: scipy.sparse (~0.1 s) is loaded where sparse algebra is done

    A = _csr(A)
    m = A.shape[0]
    warm = warm or {}
    if m == 1:
        v = abs(float(A.diagonal()[0]))
        return Bounds(v, v, "exact"), None
    lo_entry = float(A.data.min()) if A.nnz else 0.0
    hi_entry = float(A.data.max()) if A.nnz else 0.0
    if lo_entry >= 0 or hi_entry <= 0:
        b, x = perron_bounds(A if lo_entry >= 0 else -A, rtol=rtol, x0=warm.get("abs"), order=warm.get("order"))
        return b, {"abs": x, "order": b.order}
    if m <= (DENSE_LIMIT if dense_limit is None else dense_limit):
        with blas_threads():
            v = float(np.max(np.abs(np.linalg.eigvals(A.toarray()))))
        return Bounds(v, v, "dense"), None
    absb, x_abs = perron_bounds(abs(A), rtol=rtol, x0=warm.get("abs"), order=warm.get("order"))
    state = {"abs": x_abs, "order": absb.order}
    upper, low, method, steps = absb.upper, 0.0, "abs", absb.iterations
    off = A - sp.diags_array(A.diagonal())
    if lower and (off.nnz == 0 or off.data.min() >= 0):       # Metzler: A + cI >= 0
        c = max(0.0, -float(A.diagonal().min()))
        shifted, x_sh = perron_bounds(A + c * sp.eye_array(m), rtol=rtol, x0=warm.get("shift"), order=absb.order)
        state["shift"] = x_sh
        a_lo, a_up = shifted.lower - c, shifted.upper - c      # α, the rightmost eigenvalue of A
        low = max(0.0, a_lo, -a_up)
        upper = min(upper, shifted.upper + c)                   # every eigenvalue lies in |λ + c| <= α + c
        method, steps = "metzler", steps + shifted.iterations
    power, k = A, 1
    rowlen = int(np.diff(A.indptr).max())
    while lower and upper - low > WIDE * upper and k < 8:     # ρ(A) <= ρ(|A^k|)^(1/k), tighter as k doubles
        power = (power @ power).tocsr()
        k *= 2
        if power.nnz > POWER_NNZ_FACTOR * A.nnz:
            break
        bk, _ = perron_bounds(abs(power), rtol=rtol)
        steps += bk.iterations
        if bk.upper ** (1.0 / k) < upper:
            upper = bk.upper ** (1.0 / k)
        # ρ(A)^k >= |tr(A^k)| / m (the trace is the sum of the λ^k); rounding of A^k's entries
        # is at most k·rowlen·ε·(|A|^k), whose trace is at most m·ρ(|A|)^k
        trace = abs(float(power.diagonal().sum())) - k * rowlen * EPS * m * absb.upper ** k
        if trace > 0 and (trace / m) ** (1.0 / k) > low:
            low = (trace / m) ** (1.0 / k)
    return Bounds(low, upper, method if k == 1 else method + "+powers", steps), state


def quick_upper(A, state: dict | None) -> float:
    """A certain upper bound on ρ(A) from one product: Collatz–Wielandt on |A| at ``state["abs"]``.

    ``inf`` without a usable state.
    """
    if not state or state.get("abs") is None:
        return np.inf
    A = _csr(A)
    x = state["abs"]
    if x.shape != (A.shape[0],):
        return np.inf
    return collatz_wielandt(abs(A), x)[1]


def radius_bounds(A, *, rtol: float = RTOL, dense_limit: int | None = None) -> Bounds:
    """Bounds on ρ(A) of a sparse square matrix of any sign (see the module doc).

    Parameters
    ----------
    A : ndarray or sparse matrix, shape (m, m)
    rtol : float
        Relative width at which the iterations on each block stop.
    dense_limit : int, optional
        Largest signed block given to a dense eigenvalue routine (default :data:`DENSE_LIMIT`).
    """
    A = _csr(A)
    lo = up = 0.0
    methods, steps = set(), 0
    diag = A.diagonal()
    comps = strong_components(A)
    single = np.array([c[0] for c in comps if c.size == 1], dtype=int)
    if single.size:
        lo = up = float(np.max(np.abs(diag[single])))
        methods.add("exact")
    for c in comps:
        if c.size > 1:
            b, _ = block_bounds(A[c][:, c], rtol=rtol, dense_limit=dense_limit)
            lo, up = max(lo, b.lower), max(up, b.upper)
            methods.add(b.method)
            steps += b.iterations
    return Bounds(lo, up, "+".join(sorted(methods)) or "exact", steps)


def norm2_bounds(B, *, rtol: float = RTOL, lanczos_steps: int = 300) -> Bounds:
    """Bounds on ‖B‖₂ of a sparse matrix (see the module doc).

    Parameters
    ----------
    B : ndarray or sparse matrix, shape (m, m)
    rtol : float
        Relative width of the interval on ‖B‖₂² at which iterations stop.
    lanczos_steps : int
        Cap on ARPACK's iterations for the lower bound of a signed B.
    """
    B = _csr(B, "B")
    H = (B.T @ B).tocsr()
    if B.nnz == 0:
        return Bounds(0.0, 0.0, "exact")
    if B.data.min() >= 0 or B.data.max() <= 0:
        return radius_bounds(abs(H), rtol=rtol).scaled(np.sqrt)
    if B.shape[0] <= DENSE_LIMIT:
        with blas_threads():
            v = float(np.linalg.norm(B.toarray(), 2))
        return Bounds(v, v, "dense")
    absB = abs(B)
    upper = radius_bounds((absB.T @ absB).tocsr(), rtol=rtol)
    # start-up: scipy.sparse (~0.1 s) is loaded where sparse algebra is done
    from scipy.sparse.linalg import ArpackNoConvergence, eigsh

    with blas_threads():
        v0 = np.random.default_rng(0).standard_normal(B.shape[0])
        try:
            _, vec = eigsh(H, k=1, which="LA", v0=v0, maxiter=lanczos_steps, tol=rtol)
        except ArpackNoConvergence as exc:
            vec = exc.eigenvectors if exc.eigenvectors.size else v0[:, None]
    v = vec[:, 0]
    rq = float(v @ (H @ v)) / float(v @ v) * (1 - _margin(H))
    return Bounds(np.sqrt(max(rq, 0.0)), np.sqrt(upper.upper), "rayleigh+abs", upper.iterations)
