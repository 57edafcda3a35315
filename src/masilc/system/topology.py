"""The leader-follower communication graph: L, S and P = L + S (Section 2.1).

Orientation
-----------
Row j of the adjacency matrix holds the weights a_{j,i} with which agent j
receives the other agents' outputs; ``L = diag(row sums) - adjacency``,
``S = diag(s_j)`` with ``s_j > 0`` for agents that see the leader, and
``P = L + S``.  Then the consensus error of eq. 3.12 is ``ξ(t+1) = P e(t+1)``
at every t (eq. 3.18).  In a networkx DiGraph an edge ``u -> v`` means
information flows from u to v: agent v receives u's output.

Assumption 1 is checked in its directed form: every agent must be reachable
from the leader along directed edges.
"""

from __future__ import annotations

import sys
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from masilc._threads import blas_threads
from masilc._validation import as_float_array, check_shape
from masilc.errors import AssumptionError, MasilcError
from masilc.numerics.radius import Bounds, norm2_bounds, radius_bounds

if TYPE_CHECKING:
    import scipy.sparse as sp

__all__ = ["Topology"]

#: Up to this many agents, norms and spectra are computed densely (beyond: certain sparse bounds).
DENSE_LIMIT = 200


def _is_sparse(matrix) -> bool:
    """Whether ``matrix`` is a scipy.sparse array or matrix (without importing scipy.sparse for one that is not)."""
    sparse = sys.modules.get("scipy.sparse")
    return sparse is not None and sparse.issparse(matrix)


class _CSR(NamedTuple):
    """A matrix in CSR form without explicit zeros or duplicates, columns ascending in each row."""

    shape: tuple[int, int]
    data: np.ndarray
    indices: np.ndarray
    indptr: np.ndarray

    @property
    def rows(self) -> np.ndarray:
        """The row of each stored entry."""
        return np.repeat(np.arange(self.shape[0]), np.diff(self.indptr))


def _as_csr(matrix, name: str) -> _CSR:
    """A dense or scipy.sparse matrix (or a :class:`_CSR`) as a :class:`_CSR` of finite floats.

    A dense matrix is converted with numpy alone (scipy.sparse is imported where sparse algebra
    is done); the arrays equal those of ``scipy.sparse.csr_array`` of the same matrix.
    """
    if isinstance(matrix, _CSR):
        return matrix
    if _is_sparse(matrix):
        import scipy.sparse as sp   # start-up: scipy.sparse (~0.1 s) is loaded where sparse algebra is done

        csr = sp.csr_array(matrix, dtype=float, copy=True)   # sorted and pruned in place below
        if not np.all(np.isfinite(csr.data)):
            raise MasilcError(f"{name}: non-finite entries")
        csr.sum_duplicates()
        csr.eliminate_zeros()
        return _CSR(csr.shape, csr.data, csr.indices.astype(np.intp), csr.indptr.astype(np.intp))
    dense = as_float_array(matrix, name, ndim=2)
    rows, cols = np.nonzero(dense)
    indptr = np.zeros(dense.shape[0] + 1, dtype=np.intp)
    np.cumsum(np.bincount(rows, minlength=dense.shape[0]), out=indptr[1:])
    return _CSR(dense.shape, dense[rows, cols], cols.astype(np.intp), indptr)


def _row_sums(L: _CSR) -> np.ndarray:
    """Row sums of ``L``, summed as scipy.sparse's ``sum(axis=1)`` of a CSR array sums them."""
    out = np.zeros(L.shape[0])
    nonempty = np.flatnonzero(np.diff(L.indptr))
    if nonempty.size:
        out[nonempty] = np.add.reduceat(L.data, L.indptr[nonempty])
    return out


def unreachable_agents(n_agents: int, receivers: np.ndarray, senders: np.ndarray, pinned: np.ndarray) -> list[int]:
    """Agents (0-based) the leader cannot reach along the links ``senders[k] -> receivers[k]``,
    the leader sending to the agents ``pinned`` (breadth-first search; Assumption 1)."""
    M = n_agents
    source = np.concatenate([senders, np.full(pinned.size, M)]).astype(np.intp)   # the leader is node M
    target = np.concatenate([receivers, pinned]).astype(np.intp)
    order = np.argsort(source, kind="stable")
    indptr = np.zeros(M + 2, dtype=np.intp)
    np.cumsum(np.bincount(source, minlength=M + 1), out=indptr[1:])
    indices = target[order]
    seen = np.zeros(M + 1, bool)
    seen[M] = True
    frontier = np.array([M])
    while frontier.size:
        nxt = np.concatenate([indices[indptr[f]:indptr[f + 1]] for f in frontier])
        nxt = distinct_values(nxt[~seen[nxt]])
        seen[nxt] = True
        frontier = nxt
    return [int(j) for j in np.flatnonzero(~seen[:M])]


def distinct_values(values: np.ndarray) -> np.ndarray:
    """The distinct values, ascending (as np.unique, which would import numpy.ma)."""
    values = np.sort(values)
    return values[np.r_[True, values[1:] != values[:-1]]] if values.size else values


class Topology:
    """A leader-follower graph of M agents.

    Parameters
    ----------
    laplacian : array_like or scipy.sparse matrix, shape (M, M)
        L: non-positive off-diagonal entries and zero row sums.
    pinning : array_like, shape (M,)
        s_j >= 0; s_j > 0 for the agents that receive the leader's trajectory.
    check_reachable : bool
        Raise :class:`AssumptionError` if an agent cannot be reached from the
        leader (Assumption 1, directed form).

    Examples
    --------
    The topology of the paper's Example 1:

    >>> L = [[0.4, -0.4, 0, 0], [-0.2, 0.7, -0.5, 0], [0, -0.2, 0.7, -0.5], [0, 0, -0.2, 0.2]]
    >>> topo = Topology(L, [0.2, 0, 0, 0.2])
    >>> round(topo.rho, 4), round(topo.spectral_radius, 3)
    (0.9428, 0.886)
    """

    def __init__(self, laplacian, pinning, *, check_reachable: bool = True):
        L = _as_csr(laplacian, "laplacian")
        M = L.shape[0]
        if L.shape != (M, M) or M < 1:
            raise MasilcError(f"laplacian: expected a square (M, M) matrix, got shape {L.shape}")
        s = check_shape(as_float_array(pinning, "pinning", ndim=1), (M,), "pinning")
        if np.any(s < 0):
            raise MasilcError(f"pinning: s_j must be >= 0, got {s[s < 0][0]} for agent {int(np.argmax(s < 0)) + 1}")
        rows = L.rows
        positive = (L.indices != rows) & (L.data > 0)
        if np.any(positive):
            k = int(np.argmax(positive))
            raise MasilcError(
                f"laplacian: off-diagonal entries must be <= 0 (edge weights >= 0), got "
                f"{L.data[k]} at row {rows[k] + 1}, column {L.indices[k] + 1}"
            )
        sums = _row_sums(L)
        scale = max(1.0, float(np.abs(L.data).max()) if L.data.size else 1.0)
        if np.any(np.abs(sums) > 1e-9 * scale):
            j = int(np.argmax(np.abs(sums) > 1e-9 * scale))
            raise MasilcError(f"laplacian: row sums must be zero, row {j + 1} sums to {sums[j]:.6g}")
        self._L = L
        self._L_sparse = None   # scipy.sparse form, built on first use
        self._s = s
        if check_reachable:
            missing = self.unreachable()
            if missing:
                raise AssumptionError(
                    "Assumption 1 violated: the leader cannot reach agent(s) "
                    + ", ".join(str(j + 1) for j in missing)
                    + " along directed edges (pin one of them or add edges into them)"
                )

    # -- constructors ---------------------------------------------------
    @classmethod
    def from_adjacency(cls, adjacency, pinning, *, check_reachable: bool = True) -> "Topology":
        """From a weighted adjacency: row j holds the weights with which agent j receives.

        ``L = diag(row sums) - adjacency``; the diagonal of ``adjacency`` must be zero.
        """
        Adj = _as_csr(adjacency, "adjacency")
        if Adj.shape[0] != Adj.shape[1]:
            raise MasilcError(f"adjacency: expected a square (M, M) matrix, got shape {Adj.shape}")
        if np.any(Adj.data < 0):
            raise MasilcError(f"adjacency: weights must be >= 0, got {Adj.data[Adj.data < 0][0]}")
        M, rows = Adj.shape[0], Adj.rows
        loops = Adj.indices == rows
        if np.any(loops):
            k = int(np.argmax(loops))
            raise MasilcError(f"adjacency: the diagonal must be zero (no self-loops), row {rows[k] + 1} has {Adj.data[k]}")
        deg = _row_sums(Adj)
        diagonal = np.flatnonzero(deg)
        rows, cols = np.concatenate([rows, diagonal]), np.concatenate([Adj.indices, diagonal])
        order = np.lexsort((cols, rows))   # L = diag(deg) - Adj, columns ascending in each row
        indptr = np.zeros(M + 1, dtype=np.intp)
        np.cumsum(np.bincount(rows, minlength=M), out=indptr[1:])
        L = _CSR(Adj.shape, np.concatenate([-Adj.data, deg[diagonal]])[order], cols[order], indptr)
        return cls(L, pinning, check_reachable=check_reachable)

    @classmethod
    def from_networkx(cls, graph, pinning, *, nodelist=None, weight: str = "weight",
                      check_reachable: bool = True) -> "Topology":
        """From a networkx (Di)Graph; an edge ``u -> v`` means agent v receives u's output.

        Parameters
        ----------
        graph : networkx.Graph or networkx.DiGraph
        pinning : sequence of float, or dict node -> s
            s_j in the order of ``nodelist`` (default: ``list(graph.nodes)``).
        """
        try:
            import networkx as nx   # optional: the graph extra
        except ImportError:  # pragma: no cover - depends on the environment
            raise MasilcError("from_networkx needs networkx: pip install 'masilc[graph]'") from None
        nodes = list(graph.nodes) if nodelist is None else list(nodelist)
        if isinstance(pinning, dict):
            unknown = set(pinning) - set(nodes)
            if unknown:
                raise MasilcError(f"pinning: nodes not in the graph: {sorted(map(str, unknown))}")
            pinning = [pinning.get(n, 0.0) for n in nodes]
        send = nx.to_scipy_sparse_array(graph, nodelist=nodes, weight=weight, dtype=float)  # send[u, v]: u -> v
        return cls.from_adjacency(send.T.tocsr(), pinning, check_reachable=check_reachable)

    # -- the matrices ---------------------------------------------------
    @property
    def n_agents(self) -> int:
        return self._L.shape[0]

    def _sparse(self) -> "sp.csr_array":
        """L as a scipy.sparse CSR array (imported and built on first use; not to be modified)."""
        if self._L_sparse is None:
            import scipy.sparse as sp   # start-up: scipy.sparse (~0.1 s) is loaded where sparse algebra is done

            self._L_sparse = sp.csr_array((self._L.data, self._L.indices, self._L.indptr), shape=self._L.shape)
        return self._L_sparse

    @property
    def laplacian(self) -> np.ndarray:
        """L, dense ``(M, M)``."""
        out = np.zeros(self._L.shape)
        out[self._L.rows, self._L.indices] = self._L.data
        return out

    @property
    def laplacian_sparse(self) -> "sp.csr_array":
        """L as a CSR sparse array."""
        return self._sparse().copy()

    @property
    def pinning(self) -> np.ndarray:
        """s, ``(M,)``."""
        return self._s.copy()

    @property
    def adjacency(self) -> np.ndarray:
        """Receiving adjacency, dense ``(M, M)``: ``diag(L) - L``."""
        L = self.laplacian
        return np.diag(np.diag(L)) - L

    @property
    def P(self) -> np.ndarray:
        """P = L + S, dense ``(M, M)``."""
        return self.laplacian + np.diag(self._s)

    @property
    def P_sparse(self) -> "sp.csr_array":
        """P = L + S as a CSR sparse array."""
        import scipy.sparse as sp   # start-up: scipy.sparse (~0.1 s) is loaded where sparse algebra is done

        return (self._sparse() + sp.diags_array(self._s)).tocsr()

    def neighbours(self, j: int) -> tuple[np.ndarray, np.ndarray]:
        """Indices and weights a_{j,i} of the agents whose outputs agent j receives."""
        if not 0 <= j < self.n_agents:
            raise MasilcError(f"agent index: expected 0..{self.n_agents - 1}, got {j}")
        row = slice(self._L.indptr[j], self._L.indptr[j + 1])
        cols, weights = self._L.indices[row], self._L.data[row]
        keep = cols != j
        return cols[keep].astype(int), -weights[keep]

    # -- Assumption 1 and the convergence figures -----------------------
    def unreachable(self) -> list[int]:
        """Agents (0-based) not reachable from the leader along directed edges."""
        receivers, senders, _ = self.links()
        return unreachable_agents(self.n_agents, receivers, senders, np.flatnonzero(self._s))

    def links(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Receivers j, senders i and weights a_{j,i} > 0 of every link, row by row, columns ascending."""
        L = self._L
        rows = L.rows
        off = L.indices != rows
        return rows[off], L.indices[off], -L.data[off]

    def laplacian_diagonal(self) -> np.ndarray:
        """The diagonal of L, ``(M,)``."""
        L = self._L
        rows = L.rows
        on = L.indices == rows
        out = np.zeros(self.n_agents)
        out[rows[on]] = L.data[on]
        return out

    @property
    def rho(self) -> float:
        """The paper's ρ = ‖I − P‖₂ (Theorem 2: sufficient for convergence if < 1).

        Dense up to :data:`DENSE_LIMIT` agents; beyond, the upper end of
        :meth:`rho_bounds` (a certain upper bound, so ``rho < 1`` never
        claims the paper's condition on an estimate below the truth).
        """
        return self.rho_bounds().upper

    @property
    def spectral_radius(self) -> float:
        """Spectral radius of I − P: the exact asymptotic rate when ĝ equals the true IOCP.

        Dense up to :data:`DENSE_LIMIT` agents; beyond, the upper end of
        :meth:`spectral_radius_bounds`.
        """
        return self.spectral_radius_bounds().upper

    def rho_bounds(self, *, rtol: float = 1e-12):
        """``lower <= ‖I − P‖₂ <= upper`` (:func:`masilc.numerics.radius.norm2_bounds`; dense: [v, v])."""
        if self.n_agents <= DENSE_LIMIT:
            with blas_threads():
                v = float(np.linalg.norm(np.eye(self.n_agents) - self.P, 2))
            return Bounds(v, v, "dense")
        import scipy.sparse as sp   # start-up: scipy.sparse (~0.1 s) is loaded where sparse algebra is done

        return norm2_bounds(sp.eye_array(self.n_agents) - self.P_sparse, rtol=rtol)

    def spectral_radius_bounds(self, *, rtol: float = 1e-12):
        """``lower <= ρ(I − P) <= upper`` (:func:`masilc.numerics.radius.radius_bounds`; dense: [v, v])."""
        if self.n_agents <= DENSE_LIMIT:
            with blas_threads():
                v = float(np.max(np.abs(np.linalg.eigvals(np.eye(self.n_agents) - self.P))))
            return Bounds(v, v, "dense")
        import scipy.sparse as sp   # start-up: scipy.sparse (~0.1 s) is loaded where sparse algebra is done

        return radius_bounds(sp.eye_array(self.n_agents) - self.P_sparse, rtol=rtol)

    def __repr__(self) -> str:
        return f"Topology(M={self.n_agents}, pinned={np.flatnonzero(self._s).tolist()})"
