"""Step sizes from the spectrum of P: the polynomial (finite-time) acceleration of a linear law.

With a model-based base law whose operators invert the identified model,
K_j ≈ Ĝ_j⁻¹ (norm-optimal ILC with a small weight r, factored once per
agent), the lifted error map of one update Δu_j = γ K_j ξ_j is
(eqs. 3.18, 3.21)

    e_{k+1} = (I − γ W) e_k,     W = blkdiag(G_j K_j)(P ⊗ I_N) ≈ P ⊗ I_N,

so its rate is set by the spectrum of P = L + S alone.  A scalar gain
γ_k that changes from trial to trial makes the error after p updates a
polynomial in W:

    e_p = Π_{i=1..p} (I − γ_i W) e_0.

Choosing γ_i = 1/λ_i, one per distinct eigenvalue λ_i of P, makes the
polynomial q(z) = Π_i (1 − z/λ_i) vanish on the spectrum of P; if P is
diagonalisable, q is a multiple of its minimal polynomial and q(P) = 0 by
Cayley–Hamilton, so with an exact model (W = P ⊗ I) the error is zero
after one period of p trials, from any initial error.  (A defective
eigenvalue enters the polynomial as often as its Jordan block needs:
:func:`spectral_schedule` repeats a root until ‖q(P)‖ vanishes.)

**Complex eigenvalues.** One real step cannot realise the factor
(1 − z/λ) of a complex λ; its conjugate pair gives the real quadratic
(1 − z/λ)(1 − z/λ̄) = 1 − αz + βz², α = 2 Re(1/λ), β = 1/|λ|², realised
over two trials with the consensus error of the trial before:

    u_{k+1} = u_k + a K ξ_k,
    u_{k+2} = u_{k+1} + c K ξ_{k+1} + η K ξ_k,

so e_{k+2} = (I − (a + c + η) W + ac W²) e_k; a = c = 1/|λ| and
η = α − 2/|λ| (≤ 0) give exactly 1 − αW + βW².  Each agent keeps only its
own previous ξ_j, so the law stays distributed.  In general step i of the
period is u_{k+1} = u_k + φ_k (γ_i K ξ_k + η_i K ξ_{k−1}), with
η_i = 0 except on the second trial of a pair, and φ_k the base law's own
gain γ·φ_k (1 for the default base; a decreasing base schedule scales every
step and then no longer gives the exact polynomial).

**Order.** The error after a partial period is the partial product, so
max|e_k| ≤ ‖Π_{i≤k}(I − P/λ_i)‖_∞ · max|e_0| with an exact model.  The
order of the roots is chosen to minimise the largest of these ∞-norms over
the period (exhaustively for up to 7 roots or pairs, greedily beyond), so
that the transient stays as close to the initial error as the spectrum
allows; :attr:`SpectralSchedule.transient` reports the bound.

**Many or clustered eigenvalues.** Eigenvalues closer than ``cluster``
(relative to the spectral radius of P) are merged into one root (their
mean); the product then leaves a residual of the order of their spread,
which :attr:`SpectralSchedule.residual` reports.  When the roots would
make a period longer than ``max_period`` trials, the schedule is the
``max_period`` Chebyshev nodes of the interval [min Re λ, max Re λ] (the
roots of the Chebyshev polynomial that is smallest on that interval, the
classical Chebyshev semi-iteration), no longer exact: the analysis
(:func:`masilc.analysis.convergence.periodic_rate`) says what it gives.

**Model error and noise.** With Ĝ_j ≠ G_j, W = blkdiag(G_j K_j)(P ⊗ I)
differs from P ⊗ I by the relative model error, and the error after one
period is q(W) e_0, small but not zero: the schedule is repeated
(periodic) and converges at the rate ρ(q(W))^{1/p} per trial, decided by
the analysis on the identified model, never assumed.  The steps 1/λ_min
are large (1/λ_min ≫ 1 on weakly pinned graphs), so measurement noise in ξ
is amplified by them within a period; :func:`masilc.tuning.recommendation.recommend`
scores the law with the same forecast and safety rules as every other
family (never above the initial max|e|, never beyond the input limit).
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
from dataclasses import dataclass

import numpy as np

from masilc._threads import blas_threads
from masilc._validation import finite_real, positive_int
from masilc.errors import MasilcError
from masilc.laws.base import Law, register_law
from masilc.laws.linear import LinearLaw
from masilc.laws.optimal import NormOptimalLaw

__all__ = ["PolynomialLaw", "PolynomialState", "SpectralSchedule", "spectral_schedule"]

#: Up to this many roots (or pairs) the order is chosen exhaustively.
EXHAUSTIVE_ORDER = 7
#: Above this many agents the order is chosen on the eigenvalues (|q(λ)|) instead of ‖q(P)‖_∞.
MATRIX_ORDER_LIMIT = 300
#: ‖q(P)‖_∞ below this counts as an annihilating polynomial.
EXACT = 1e-8


@dataclass(frozen=True)
class SpectralSchedule:
    """One period of steps computed from the spectrum of P (see the module doc).

    Attributes
    ----------
    roots : tuple of complex
        The roots λ_i in the order they are applied (a conjugate pair once, as λ with Im λ > 0).
    current, previous : tuple of float
        γ_i and η_i of each of the ``period`` steps (Δu = γ_i K ξ_k + η_i K ξ_{k−1}).
    kind : str
        "exact" (‖q(P)‖_∞ <= 1e-8: q annihilates P), "inexact" (merged nearby
        eigenvalues, or a defective one whose repeats do not fit the period) or
        "chebyshev" (the period was capped).
    residual : float
        ‖q(P)‖_∞ of the period's polynomial (0 up to rounding for "exact").
    transient : float
        The largest ‖partial product‖_∞ over the period: the predicted bound on
        max|e_k| / max|e_0| with an exact model.
    """

    roots: tuple
    current: tuple
    previous: tuple
    kind: str
    residual: float
    transient: float

    @property
    def period(self) -> int:
        return len(self.current)

    def step(self, k: int) -> tuple[float, float]:
        """(γ_i, η_i) of update k = 0, 1, ... (the period repeats)."""
        i = k % self.period
        return self.current[i], self.previous[i]

    def to_dict(self) -> dict:
        return {"roots": [[float(np.real(r)), float(np.imag(r))] for r in self.roots], "gains": list(self.current),
                "previous_gains": list(self.previous), "kind": self.kind, "period": self.period,
                "residual": self.residual, "transient": self.transient}


def _unit_factors(root: complex, P: np.ndarray) -> list[np.ndarray]:
    """The partial products a root contributes: (I − P/λ), or for a pair (I − aP) then the quadratic."""
    eye = np.eye(P.shape[0])
    if np.imag(root) == 0:
        return [eye - P / np.real(root)]
    a = 1.0 / abs(root)
    alpha, beta = 2.0 * np.real(1.0 / root), 1.0 / abs(root) ** 2
    return [eye - a * P, eye - alpha * P + beta * (P @ P)]


def _scalar_factors(root: complex, lam: np.ndarray) -> list[np.ndarray]:
    """The same factors evaluated on the eigenvalues (the cheap criterion for large M)."""
    if np.imag(root) == 0:
        return [1 - lam / np.real(root)]
    a = 1.0 / abs(root)
    return [1 - a * lam, (1 - lam / root) * (1 - lam / np.conj(root))]


def _profile(order, factors) -> tuple[float, float, np.ndarray]:
    """(largest partial norm, sum of partial norms, final product) of applying ``order``."""
    prod, peak, area = None, 0.0, 0.0
    for root in order:
        last = prod
        for f in factors[root]:  # each factor is relative to the product before this root (a pair: both trials)
            last = f if prod is None else (f @ prod if f.ndim == 2 else f * prod)
            n = float(np.abs(last).sum(axis=1).max()) if last.ndim == 2 else float(np.abs(last).max())
            peak, area = max(peak, n), area + n
        prod = last
    return peak, area, prod


def _order(roots: list, P: np.ndarray, lam: np.ndarray) -> tuple[list, float, float]:
    """The order minimising the largest partial ∞-norm (ties: the smaller sum); (order, peak, residual)."""
    matrix = P.shape[0] <= MATRIX_ORDER_LIMIT
    keys = list(range(len(roots)))
    factors = {i: (_unit_factors(roots[i], P) if matrix else _scalar_factors(roots[i], lam)) for i in keys}
    if len(keys) <= EXHAUSTIVE_ORDER:
        best = None
        for perm in itertools.permutations(keys):
            peak, area, prod = _profile(perm, factors)
            if best is None or (peak, area) < best[0]:
                best = ((peak, area), perm, prod)
        (peak, _), perm, prod = best
    else:  # greedy: at each position the root that keeps the partial product smallest
        perm, left, prod, peak = [], list(keys), None, 0.0
        while left:
            scored = []
            for i in left:
                p, a, q = _profile([i], {i: [f if prod is None else (f @ prod if f.ndim == 2 else f * prod)
                                             for f in factors[i]]})
                scored.append(((p, a), i, q))
            (p, _), i, prod = min(scored, key=lambda s: s[0])
            peak = max(peak, p)
            perm.append(i)
            left.remove(i)
    if matrix:
        residual = float(np.abs(prod).sum(axis=1).max())
    else:
        residual = float(np.abs(prod).max())
    return [roots[i] for i in perm], float(peak), residual


def _eigenvalues(P) -> np.ndarray:
    lam = np.linalg.eigvals(np.asarray(P, dtype=float))
    if np.any(lam.real <= 0):
        raise MasilcError("law 'polynomial': P = L + S has an eigenvalue with real part <= 0 "
                          f"({lam[np.argmin(lam.real)]:.4g}); no leader reaches every agent (Assumption 1)")
    return lam


def _clusters(lam: np.ndarray, cluster: float) -> list[tuple[complex, int]]:
    """(root, algebraic multiplicity) per cluster of the eigenvalues with Im >= 0, real ones made real."""
    scale = float(np.abs(lam).max())
    tol_imag = 1e-9 * scale
    upper = [complex(z.real, 0.0) if abs(z.imag) <= tol_imag else complex(z) for z in lam if z.imag >= -tol_imag]
    upper.sort(key=lambda z: (z.real, z.imag))
    groups: list[list[complex]] = []
    for z in upper:
        for g in groups:
            if abs(z - np.mean(g)) <= max(cluster * scale, 1e-12 * scale):
                g.append(z)
                break
        else:
            groups.append([z])
    out = []
    for g in groups:
        c = complex(np.mean(g))
        if abs(c.imag) <= tol_imag:
            c = complex(c.real, 0.0)
        out.append((c, len(g)))
    return out


def _steps(order: list) -> tuple[tuple, tuple]:
    current, previous = [], []
    for root in order:
        if np.imag(root) == 0:
            current.append(1.0 / float(np.real(root)))
            previous.append(0.0)
        else:
            a = 1.0 / abs(root)
            current += [a, a]
            previous += [0.0, float(2.0 * np.real(1.0 / root) - 2.0 * a)]
    return tuple(current), tuple(previous)


def _length(roots) -> int:
    return sum(1 if np.imag(r) == 0 else 2 for r in roots)


def spectral_schedule(P, *, max_period: int = 12, cluster: float = 1e-3) -> SpectralSchedule:
    """The steps of one period from the spectrum of P (see the module doc; cached by P's values).

    Parameters
    ----------
    P : array_like, shape (M, M)
        L + S, the graph's matrix (eq. 3.18).
    max_period : int
        Longest period (trials) with one root per eigenvalue; beyond it Chebyshev nodes.
    cluster : float
        Eigenvalues closer than ``cluster`` · ρ(P) are one root.

    Returns
    -------
    SpectralSchedule

    Examples
    --------
    >>> s = spectral_schedule([[2.0, 0.0], [-1.0, 1.0]])
    >>> [round(g, 6) for g in s.current], s.kind, s.residual
    ([0.5, 1.0], 'exact', 0.0)
    """
    P = np.asarray(P, dtype=float)
    if P.ndim != 2 or P.shape[0] != P.shape[1]:
        raise MasilcError(f"law 'polynomial': P must be square, got shape {P.shape}")
    return _cached_schedule(P.tobytes(), P.shape[0], int(max_period), float(cluster))


@functools.lru_cache(maxsize=32)
def _cached_schedule(data: bytes, M: int, max_period: int, cluster: float) -> SpectralSchedule:
    return _schedule(np.frombuffer(data, dtype=float).reshape(M, M), max_period, cluster)


@blas_threads()   # a dense M x M eigenvalue problem and products of M x M factors
def _schedule(P: np.ndarray, max_period: int, cluster: float) -> SpectralSchedule:
    lam = _eigenvalues(P)
    groups = _clusters(lam, cluster)
    roots = [c for c, _ in groups]
    if _length(roots) > max_period:
        a, b = float(lam.real.min()), float(lam.real.max())
        m = max_period
        nodes = (a + b) / 2 + (b - a) / 2 * np.cos((2 * np.arange(1, m + 1) - 1) * np.pi / (2 * m))
        order, peak, residual = _order([complex(x, 0.0) for x in nodes], P, lam)
        kind = "chebyshev"
    else:
        order, peak, residual = _order(roots, P, lam)
        # a defective (or merged) eigenvalue: repeat its root while that shrinks ‖q(P)‖ and fits the period
        uses = {c: 1 for c, _ in groups}
        mult = dict(groups)
        while residual > EXACT:
            options = [c for c in uses if uses[c] < mult[c] and _length(roots) + _length([c]) <= max_period]
            if not options:
                break
            tried = [(_order(roots + [c], P, lam), c) for c in options]
            (o, p, r), c = min(tried, key=lambda t: t[0][2])
            if r >= residual * 0.5:
                break
            roots.append(c)
            uses[c] += 1
            order, peak, residual = o, p, r
        kind = "exact" if residual <= EXACT else "inexact"
    current, previous = _steps(order)
    return SpectralSchedule(roots=tuple(order), current=current, previous=previous, kind=kind,
                            residual=float(residual), transient=float(peak))


# --------------------------------------------------------------------------- the law

@dataclass(frozen=True)
class PolynomialState:
    """The base law's state, the schedule and ξ_{k−1} (None before the first update).

    The same type serves all M agents (``previous`` of shape ``(M, N)``) and one
    agent j (:meth:`PolynomialLaw.agent_state`: agent j's base state, the shared
    schedule and its own ξ_{j,k−1}, ``(N,)``).
    """

    base: object
    schedule: SpectralSchedule
    previous: np.ndarray | None


@register_law
@dataclass(frozen=True)
class PolynomialLaw(Law):
    """Periodic step sizes 1/λ_i(P) around a linear ``base`` law (see the module doc).

    Parameters
    ----------
    base : LinearLaw
        The law whose operators K_j are scaled; norm-optimal (r = 0.01) by default,
        meant with a small weight so that Ĝ_j K_j ≈ I.
    max_period : int
        >= 1: the longest period of trials with one root per eigenvalue of P.
    cluster : float
        >= 0: eigenvalues of P closer than ``cluster`` · ρ(P) share a root.
    """

    base: Law = NormOptimalLaw()
    max_period: int = 12
    cluster: float = 1e-3

    name = "polynomial"
    linear = False

    def __post_init__(self):
        if not isinstance(self.base, LinearLaw):
            raise MasilcError(f"law 'polynomial': base must be a linear law, got "
                              f"{getattr(self.base, 'name', self.base)!r}")
        object.__setattr__(self, "max_period", positive_int(self.max_period, "law 'polynomial' max_period"))
        object.__setattr__(self, "cluster", finite_real(self.cluster, "law 'polynomial' cluster", nonnegative=True))

    @property
    def needs(self) -> str:
        return self.base.needs

    def schedule_for(self, problem) -> SpectralSchedule:
        """The schedule of this law on ``problem``'s graph (it depends on P alone)."""
        return spectral_schedule(problem.topology.P, max_period=self.max_period, cluster=self.cluster)

    def init(self, problem, model, *, safeguards=None) -> PolynomialState:
        return PolynomialState(base=self.base.init(problem, model, safeguards=safeguards),
                               schedule=self.schedule_for(problem), previous=None)

    @staticmethod
    def _combine(k, gamma, eta, d_cur, d_prev):
        if eta == 0:
            return gamma * d_cur
        if d_prev is None:
            raise MasilcError(f"law 'polynomial': update {k} uses the consensus error of the trial before, "
                              "which this state has not seen")
        return gamma * d_cur + eta * d_prev

    def step(self, state: PolynomialState, k: int, u, y, xi):
        u = np.asarray(u, dtype=float)
        gamma, eta = state.schedule.step(k)
        zero = np.zeros_like(u)
        d_cur = self.base.step(state.base, k, zero, y, xi)[0]            # φ_k K_j ξ_{j,k}
        d_prev = None if eta == 0 or state.previous is None else self.base.step(state.base, k, zero, y,
                                                                                state.previous)[0]
        u_next = u + self._combine(k, gamma, eta, d_cur, d_prev)
        return u_next, dataclasses.replace(state, previous=np.array(xi, dtype=float))

    def agent_state(self, state: PolynomialState, j: int) -> PolynomialState:
        prev = None if state.previous is None else state.previous[j].copy()
        return PolynomialState(base=self.base.agent_state(state.base, j), schedule=state.schedule, previous=prev)

    def agent_step(self, agent_state: PolynomialState, k: int, u_j, y_j, xi_j):
        u_j = np.asarray(u_j, dtype=float)
        gamma, eta = agent_state.schedule.step(k)
        zero = np.zeros_like(u_j)
        d_cur = self.base.agent_step(agent_state.base, k, zero, y_j, xi_j)[0]
        d_prev = (None if eta == 0 or agent_state.previous is None
                  else self.base.agent_step(agent_state.base, k, zero, y_j, agent_state.previous)[0])
        u_next = u_j + self._combine(k, gamma, eta, d_cur, d_prev)
        return u_next, dataclasses.replace(agent_state, previous=np.array(xi_j, dtype=float))

    def operator(self, state, k: int):
        return None

    def analysis_operator(self, state, k: int):
        return None

    def period_steps(self, state: PolynomialState, k0: int = 0) -> list:
        """The operators of one period from update k0: ``[(γ_i φ_k K, η_i φ_k K or None), ...]``.

        For :func:`masilc.analysis.convergence.periodic_rate` and
        :func:`~masilc.analysis.convergence.predict_periodic_errors`.
        """
        out = []
        for k in range(k0, k0 + state.schedule.period):
            gamma, eta = state.schedule.step(k)
            K = self.base.operator(state.base, k)
            out.append((gamma * K, None if eta == 0 else eta * K))
        return out
