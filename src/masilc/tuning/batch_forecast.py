"""Forecasts of many candidate laws in one loop: the numbers of :func:`~masilc.analysis.forecast.forecast`, faster.

Scoring a law family runs the law on the identified model
ŷ(u) = ŷ_0 + Ĝ (u − u_0) (eq. 3.1) for K iterations, once per gain or
weight of its grid, with ξ = P(y_d − ŷ) (eq. 3.18).  On the shipped
scenarios (M = 4, N <= 100) one iteration is a few microseconds of
arithmetic and tens of microseconds of Python, so the time goes into the
loop, not the products.  :func:`forecast_many` runs a batch of
candidates in one loop over k, the candidates as the leading axis of
every signal ``(C, M, N)``:

* the model's response Ĝ_j (u − u_0) is one broadcast matrix-vector
  product per candidate and agent, P e one product per candidate;
* a linear law (Δu = γ_k K_j ξ_j, :class:`~masilc.laws.linear.LinearLaw`)
  adds γ_k K_j ξ_j with each candidate's own γ_k, the candidates that
  share K_j (one family's grid of gains) in one product;
* the polynomial law (:class:`~masilc.laws.polynomial.PolynomialLaw`)
  adds γ_i φ_k K_j ξ_k + η_i φ_k K_j ξ_{k−1} with its period's steps;
* heavy-ball momentum (:class:`~masilc.laws.momentum.MomentumLaw`) adds
  μ (u_k − u_{k−1}) to its linear base law's update.

Every operation is the one the law's own ``step`` and ``forecast`` make,
on the same operands in the same order (a matrix-vector product per agent
and candidate, the same elementwise sums and products, the 2-norm as a
dot product), so each :class:`~masilc.analysis.forecast.Forecast` equals
``forecast(law, ..., state=state)`` bit for bit.  A candidate stops where
``forecast`` stops (its max|e| non-finite or past
:data:`~masilc.analysis.forecast.BLOW_UP` times the initial one; the
entries after it stay inf).  Laws of any other kind (projections, gates,
averaging, max-norm) and states that already carry memory run through
``forecast`` itself, one at a time.  No plant trial is spent.
"""

from __future__ import annotations

import numpy as np

from masilc._threads import blas_threads
from masilc._validation import positive_int
from masilc.analysis.forecast import BLOW_UP, DENSE_P_LIMIT, Forecast, forecast, model_operands
from masilc.laws.linear import LinearLaw, LinearState
from masilc.laws.momentum import MomentumLaw, MomentumState
from masilc.laws.polynomial import PolynomialLaw, PolynomialState

__all__ = ["forecast_many", "batchable", "BATCH_BYTES", "candidate_groups"]

#: The batch's signals and distinct operators hold at most about this many bytes; more candidates
#: run in several batches.
BATCH_BYTES = 64 * 2**20


def _plain_linear(law) -> bool:
    """A :class:`LinearLaw` whose update is the base class's (u + γ_k K ξ)."""
    cls = type(law)
    return (isinstance(law, LinearLaw) and cls.step is LinearLaw.step and cls.update is LinearLaw.update
            and cls.gain_at is LinearLaw.gain_at)


def batchable(law, state) -> bool:
    """Whether :func:`forecast_many` runs ``law`` (with its fresh ``state``) in a batch.

    A plain linear law; the polynomial law or heavy-ball momentum around one,
    with no memory of an earlier trial yet (and a polynomial schedule whose
    first step does not use the trial before).
    """
    if _plain_linear(law):
        return isinstance(state, LinearState)
    if type(law) is PolynomialLaw:
        return (isinstance(state, PolynomialState) and state.previous is None and _plain_linear(law.base)
                and isinstance(state.base, LinearState) and state.schedule.step(0)[1] == 0)
    if type(law) is MomentumLaw:
        return (isinstance(state, MomentumState) and state.previous is None and _plain_linear(law.base)
                and isinstance(state.base, LinearState))
    return False


def _apply(ops: np.ndarray, diagonal: bool, gains: np.ndarray, xi: np.ndarray, repeat: int = 1) -> np.ndarray:
    """γ_c K ξ_c for each candidate c as :meth:`LinearLaw.update` forms it: ``(C, M, N)``.

    ``ops`` K_j, diagonal ``(M, N)`` or dense ``(M, N, N)`` shared by the C candidates, or one
    stack per candidate ``(C, M, N)`` / ``(C, M, N, N)``; ``gains`` ``(C,)``.  With ``repeat`` > 1
    each stack serves ``repeat`` consecutive rows of ``xi`` and ``gains``.
    """
    g = gains[:, None, None]
    if repeat > 1 and ops.ndim == (3 if diagonal else 4):
        rows = xi.shape
        xi = xi.reshape(-1, repeat, *rows[1:])
        g = g.reshape(-1, repeat, 1, 1)
        ops = ops[:, None]
        if diagonal:
            return ((g * ops) * xi).reshape(rows)
        return (g * np.matmul(ops, xi[..., None])[..., 0]).reshape(rows)
    if diagonal:
        return (g * ops) * xi                                   # (g * operators) * xi
    return g * np.matmul(ops, xi[..., None])[..., 0]            # g * matvec(operators, xi)


class _Group:
    """Candidates of one kind whose update is one product: a slice of the batch.

    ``ops`` is one agent stack K_j ``(M, N)``/``(M, N, N)`` shared by every
    candidate of the group (one family's grid of gains), or the candidates'
    own stacks side by side ``(C_g, M, N)``/``(C_g, M, N, N)``.
    """

    def __init__(self, kind: str, laws: list, ops: np.ndarray, shared: bool, schedule, iterations: int,
                 repeat: int = 1):
        self.kind, self.size, self.ops, self.schedule = kind, len(laws) * repeat, ops, schedule
        self.diagonal = ops.ndim == (2 if shared else 3)
        self.repeat = 1 if shared else repeat        # rows per candidate that share its stack
        K = max(iterations, 1)
        linear = [law if kind == "linear" else law.base for law in laws]
        gains = np.array([[b.gain_at(k) for k in range(K)] for b in linear], dtype=float).reshape(-1, K)
        self.gains = np.repeat(gains, repeat, axis=0)
        if kind == "momentum":
            self.momentum = np.repeat(np.array([law.momentum for law in laws], dtype=float), repeat)[:, None, None]
        self.previous = None

    def step(self, k: int, u: np.ndarray, xi: np.ndarray) -> np.ndarray:
        """u_{k+1} of the group's candidates from their u_k and ξ_k ``(C_g, M, N)``."""
        g = self.gains[:, k]
        if self.kind == "linear":
            return u + _apply(self.ops, self.diagonal, g, xi, self.repeat)
        if self.kind == "momentum":
            u_base = u + _apply(self.ops, self.diagonal, g, xi, self.repeat)
            prev = u if self.previous is None else self.previous
            self.previous = u.copy()
            return u_base + self.momentum * (u - prev)
        gamma, eta = self.schedule.step(k)
        zero = np.zeros_like(u)
        d_cur = zero + _apply(self.ops, self.diagonal, g, xi, self.repeat)    # base.step(state, k, zero, y, xi)[0]
        if eta == 0:
            step = gamma * d_cur
        else:
            step = gamma * d_cur + eta * (zero + _apply(self.ops, self.diagonal, g, self.previous, self.repeat))
        self.previous = np.array(xi, dtype=float)
        return u + step


def _kind(law) -> str:
    return "linear" if isinstance(law, LinearLaw) else ("polynomial" if type(law) is PolynomialLaw else "momentum")


def _operators(law, state) -> np.ndarray:
    return state.operators if isinstance(law, LinearLaw) else state.base.operators


def _norms(e: np.ndarray) -> np.ndarray:
    """‖e_c‖₂ of each candidate as ``np.linalg.norm`` forms it (the square root of a dot product)."""
    flat = e.reshape(e.shape[0], -1)
    return np.sqrt(np.matmul(flat[:, None, :], flat[:, :, None])[:, 0, 0])


def candidate_groups(entries: list, K: int, repeat: int = 1) -> tuple[list, list]:
    """The batch's groups and the entry index of each of its rows.

    Candidates of one kind (and, for the polynomial law, one period of steps)
    that share their operator object form a group; those of a kind with
    operators of their own are stacked into one group per kind and shape.
    With ``repeat`` > 1 every entry has that many consecutive rows, and row r
    holds entry ``index[r] // repeat``.
    """
    kinds: dict = {}
    for i, (law, state) in enumerate(entries):
        sched = state.schedule if isinstance(state, PolynomialState) else None
        key = (_kind(law), _operators(law, state).ndim,
               None if sched is None else (tuple(sched.current), tuple(sched.previous)))
        kinds.setdefault(key, {}).setdefault(id(_operators(law, state)), []).append(i)
    groups, index = [], []
    for (kind, _, _), by_op in kinds.items():
        # a stack is a C-contiguous copy: an operator held in another layout (e.g. a transposed view)
        # keeps it, since its products would otherwise take another BLAS path with other roundings
        single = [m[0] for m in by_op.values() if len(m) == 1 and _operators(*entries[m[0]]).flags.c_contiguous]
        for members in [m for m in by_op.values() if m[0] not in single] + ([single] if single else []):
            law0, state0 = entries[members[0]]
            shared = members is not single
            ops = _operators(law0, state0) if shared else np.stack([_operators(*entries[i]) for i in members])
            groups.append(_Group(kind, [entries[i][0] for i in members], ops, shared,
                                 getattr(state0, "schedule", None), K, repeat))
            index.extend(i * repeat + r for i in members for r in range(repeat))
    return groups, index


def _run(entries: list, problem, model, K: int) -> list[Forecast]:
    """One batch: every entry batchable."""
    G, y0, u0, ref = model_operands(problem, model, "forecast")
    M = problem.n_agents
    dense = M <= DENSE_P_LIMIT
    P = problem.topology.P if dense else problem.topology.P_sparse
    groups, index = candidate_groups(entries, K)
    C = len(index)
    emax, enorm, umax = (np.full((C, K + 1), np.inf) for _ in range(3))
    u = np.broadcast_to(u0, (C, *u0.shape)).copy()
    alive = np.ones(C, dtype=bool)
    with np.errstate(over="ignore", invalid="ignore"):
        for k in range(K + 1):
            y = y0 + np.matmul(G, (u - u0)[..., None])[..., 0]
            e = ref - y
            a = np.abs(e).max(axis=(1, 2))
            emax[alive, k], enorm[alive, k] = a[alive], _norms(e)[alive]
            umax[alive, k] = np.abs(u).max(axis=(1, 2))[alive]
            if k == K:
                break
            alive &= np.isfinite(a) & ~(a > BLOW_UP * np.maximum(emax[:, 0], 1e-300))
            if not alive.any():
                break
            if dense:
                xi = np.matmul(P, e)
            else:                                      # one sparse product for every candidate's columns
                N = e.shape[2]
                xi = (P @ e.transpose(1, 2, 0).reshape(M, N * C)).reshape(M, N, C).transpose(2, 0, 1)
            nxt, start = [], 0
            for g in groups:
                nxt.append(g.step(k, u[start:start + g.size], xi[start:start + g.size]))
                start += g.size
            u = np.concatenate(nxt) if len(nxt) > 1 else nxt[0]
    out: list = [None] * C
    for row, i in enumerate(index):
        out[i] = Forecast(law=entries[i][0].to_dict(), error_max=emax[row], error_norm=enorm[row],
                          input_max=umax[row])
    return out


@blas_threads()
def forecast_many(entries, problem, model, iterations: int, *, safeguards=None,
                  max_bytes: int = BATCH_BYTES) -> list[Forecast]:
    """The forecast of every ``(law, state)`` on the identified model, in batches (see the module doc).

    Parameters
    ----------
    entries : sequence of (Law, state)
        Each law with the state its ``init`` returned on ``problem`` and ``model``
        (not advanced by a step).
    problem : ILCProblem
    model : IdentificationResult
        Needs ``lifted`` ``(M, N, N)`` and a base output.
    iterations : int
        K.
    safeguards : Safeguards, optional
        Handed to :func:`~masilc.analysis.forecast.forecast` for the laws run one at a time.
    max_bytes : int
        About the most memory one batch's signals and distinct operators take.

    Returns
    -------
    list of Forecast
        In the order of ``entries``; each equal to
        ``forecast(law, problem, model, iterations, safeguards=safeguards, state=state)``.
    """
    K = positive_int(iterations, "iterations K", minimum=0)
    entries = list(entries)
    out: list = [None] * len(entries)
    batch, held, seen = [], 0, set()
    M, N = problem.n_agents, problem.horizon
    per = 8 * M * N * 8                                         # a candidate's signals in one iteration

    def flush():
        nonlocal batch, held
        if batch:
            for (i, _), f in zip(batch, _run([entry for _, entry in batch], problem, model, K)):
                out[i] = f
        batch, held = [], 0
        seen.clear()

    for i, (law, state) in enumerate(entries):
        if not batchable(law, state):
            out[i] = forecast(law, problem, model, K, safeguards=safeguards, state=state)
            continue
        ops = _operators(law, state)
        cost = per + (0 if id(ops) in seen else ops.nbytes)
        if batch and held + cost > max_bytes:
            flush()
            cost = per + ops.nbytes
        seen.add(id(ops))
        batch.append((i, (law, state)))
        held += cost
    flush()
    return out
