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

import numpy as np
import scipy.sparse as sp

from masilc._threads import blas_threads
from masilc._validation import as_float_array, check_shape
from masilc.errors import AssumptionError, MasilcError

__all__ = ["Topology"]

#: Up to this many agents, norms and spectra are computed densely (beyond: certain sparse bounds).
DENSE_LIMIT = 200


def _as_sparse(matrix, name: str) -> sp.csr_array:
    """A dense or scipy.sparse matrix as a finite CSR float array."""
    if sp.issparse(matrix):
        out = sp.csr_array(matrix, dtype=float)
        if not np.all(np.isfinite(out.data)):
            raise MasilcError(f"{name}: non-finite entries")
        return out
    return sp.csr_array(as_float_array(matrix, name, ndim=2))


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
        L = _as_sparse(laplacian, "laplacian")
        M = L.shape[0]
        if L.shape != (M, M) or M < 1:
            raise MasilcError(f"laplacian: expected a square (M, M) matrix, got shape {L.shape}")
        s = check_shape(as_float_array(pinning, "pinning", ndim=1), (M,), "pinning")
        if np.any(s < 0):
            raise MasilcError(f"pinning: s_j must be >= 0, got {s[s < 0][0]} for agent {int(np.argmax(s < 0)) + 1}")
        off = (L - sp.diags_array(L.diagonal())).tocoo()
        if np.any(off.data > 0):
            k = int(np.argmax(off.data > 0))
            raise MasilcError(
                f"laplacian: off-diagonal entries must be <= 0 (edge weights >= 0), got "
                f"{off.data[k]} at row {off.row[k] + 1}, column {off.col[k] + 1}"
            )
        rows = np.asarray(L.sum(axis=1)).ravel()
        scale = max(1.0, float(np.abs(L.data).max()) if L.nnz else 1.0)
        if np.any(np.abs(rows) > 1e-9 * scale):
            j = int(np.argmax(np.abs(rows) > 1e-9 * scale))
            raise MasilcError(f"laplacian: row sums must be zero, row {j + 1} sums to {rows[j]:.6g}")
        L.eliminate_zeros()
        self._L = L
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
        Adj = _as_sparse(adjacency, "adjacency")
        if Adj.shape[0] != Adj.shape[1]:
            raise MasilcError(f"adjacency: expected a square (M, M) matrix, got shape {Adj.shape}")
        if np.any(Adj.data < 0):
            raise MasilcError(f"adjacency: weights must be >= 0, got {Adj.data[Adj.data < 0][0]}")
        if np.any(Adj.diagonal() != 0):
            j = int(np.flatnonzero(Adj.diagonal())[0])
            raise MasilcError(f"adjacency: the diagonal must be zero (no self-loops), row {j + 1} has {Adj.diagonal()[j]}")
        deg = np.asarray(Adj.sum(axis=1)).ravel()
        return cls(sp.diags_array(deg) - Adj, pinning, check_reachable=check_reachable)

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
            import networkx as nx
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

    @property
    def laplacian(self) -> np.ndarray:
        """L, dense ``(M, M)``."""
        return self._L.toarray()

    @property
    def laplacian_sparse(self) -> sp.csr_array:
        """L as a CSR sparse array."""
        return self._L.copy()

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
    def P_sparse(self) -> sp.csr_array:
        """P = L + S as a CSR sparse array."""
        return (self._L + sp.diags_array(self._s)).tocsr()

    def neighbours(self, j: int) -> tuple[np.ndarray, np.ndarray]:
        """Indices and weights a_{j,i} of the agents whose outputs agent j receives."""
        if not 0 <= j < self.n_agents:
            raise MasilcError(f"agent index: expected 0..{self.n_agents - 1}, got {j}")
        row = self._L[[j], :].tocoo()
        keep = row.col != j
        return row.col[keep].astype(int), -row.data[keep]

    # -- Assumption 1 and the convergence figures -----------------------
    def unreachable(self) -> list[int]:
        """Agents (0-based) not reachable from the leader along directed edges."""
        M = self.n_agents
        adj = (sp.diags_array(self._L.diagonal()) - self._L).tocoo()  # adj[j, i]: j receives from i
        rows = np.concatenate([adj.col, np.full(np.count_nonzero(self._s), M)])
        cols = np.concatenate([adj.row, np.flatnonzero(self._s)])
        graph = sp.csr_array((np.ones(rows.size), (rows, cols)), shape=(M + 1, M + 1))  # graph[i, j]: i -> j
        graph.sum_duplicates()
        indptr, indices = graph.indptr, graph.indices
        seen = np.zeros(M + 1, bool)     # breadth-first search from the leader (node M)
        seen[M] = True
        frontier = np.array([M])
        while frontier.size:
            nxt = np.concatenate([indices[indptr[f]:indptr[f + 1]] for f in frontier])
            nxt = np.unique(nxt[~seen[nxt]])
            seen[nxt] = True
            frontier = nxt
        return [int(j) for j in np.flatnonzero(~seen[:M])]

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
        """``lower <= ‖I − P‖₂ <= upper`` (:func:`masilc.analysis.radius.norm2_bounds`; dense: [v, v])."""
        from masilc.analysis.radius import Bounds, norm2_bounds

        if self.n_agents <= DENSE_LIMIT:
            with blas_threads():
                v = float(np.linalg.norm(np.eye(self.n_agents) - self.P, 2))
            return Bounds(v, v, "dense")
        return norm2_bounds(sp.eye_array(self.n_agents) - self.P_sparse, rtol=rtol)

    def spectral_radius_bounds(self, *, rtol: float = 1e-12):
        """``lower <= ρ(I − P) <= upper`` (:func:`masilc.analysis.radius.radius_bounds`; dense: [v, v])."""
        from masilc.analysis.radius import Bounds, radius_bounds

        if self.n_agents <= DENSE_LIMIT:
            with blas_threads():
                v = float(np.max(np.abs(np.linalg.eigvals(np.eye(self.n_agents) - self.P))))
            return Bounds(v, v, "dense")
        return radius_bounds(sp.eye_array(self.n_agents) - self.P_sparse, rtol=rtol)

    def __repr__(self) -> str:
        return f"Topology(M={self.n_agents}, pinned={np.flatnonzero(self._s).tolist()})"
