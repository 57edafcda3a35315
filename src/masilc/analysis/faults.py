"""What theory says about learning under faults (switching graphs, packet loss, initial shifts).

Reordered time-major, every error map of the learning law is block lower
triangular with M×M diagonal blocks I − R_t P (R_t = diag(g_j(t) h_j(t)),
the identity for the paper's law on exactly identified IOCPs; see
:mod:`masilc.analysis.convergence`).  Products, means and second moments of
such maps keep that structure, so the asymptotic figures below follow from
the diagonal blocks alone and are exact, not bounds:

* **switching graphs** (:func:`network_analysis`): the sufficient condition
  max_σ ‖I − P_σ‖₂ < 1 (Theorem 2's λ-norm argument applied iteration by
  iteration, so it holds for *any* switching sequence), each graph's
  ρ(I − P_σ), and for a periodic rule the exact rate
  ρ(Π_σ (I − R P_σ))^{1/n} per iteration;
* **random packet loss and random switching**: the links fail
  independently, so the error is a random linear recursion.  Its mean
  obeys E[z_{k+1}] = E[A] E[z_k] and its second moment
  E[z z^T] the map E[A ⊗ A]; masilc computes both exactly (enumerating
  each receiving agent's link outcomes) and reports the *mean rate*
  ρ(E[A]) and the *mean-square rate* ρ(E[A ⊗ A])^{1/2}.  With the ``drop``
  policy the state is e itself and E[A] = I − R E[P_k]; with ``hold`` the
  state also carries the trajectory last received on every link (an
  augmented Markov-jump system), and the held values are exact after the
  first delivery, so leader loss has no asymptotic effect under ``hold``.
  A mean-square rate below 1 means E‖e_k‖² → 0 (and e_k → 0 almost surely);
  it is not a bound on one realisation's transient.  No deterministic
  guarantee exists under loss: a realisation may drop an agent's every link.
* **dropout and delays**: no figure is computed (the outcomes are products
  of events; say so, do not guess);
* **initial-state shifts** (:func:`shift_analysis`): with e_k = y_d − G u_k − O Δ_k
  and a constant-gain linear law, e_{k+1} = T e_k − O(Δ_{k+1} − Δ_k); for
  i.i.d. shifts of covariance σ² I the stationary covariance is
  O Σ Oᵀ + Y with Y = T Y Tᵀ + (T − I) O Σ Oᵀ (T − I)ᵀ, and for shifts
  bounded by β the error is bounded by β (‖O‖_∞ + Σ_i ‖T^i (T − I) O‖_∞)
  in every sample once the transient has gone.  A decreasing gain with
  Σ γ_k = ∞, Σ γ_k² < ∞ (stochastic approximation) lets u_k converge, and
  the floor is then the free response O Δ_k alone.  O needs the agents'
  model (a scenario's agents, not identified data).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field

import numpy as np

from masilc._threads import blas_threads
from masilc.errors import MasilcError

__all__ = ["NetworkAnalysis", "network_analysis", "ShiftAnalysis", "shift_analysis"]

#: Largest augmented state for which the second-moment map (size D² x D²) is formed.
MS_STATE_LIMIT = 40
#: Largest number of random outcomes enumerated for one receiving agent.
ENUMERATION_LIMIT = 1 << 14


@dataclass(frozen=True)
class NetworkAnalysis:
    """Convergence figures of learning over a faulty network (see the module doc).

    Attributes
    ----------
    graph_rho : tuple of float
        ‖I − P_σ‖₂ per graph.
    graph_spectral_radius : tuple of float
        ρ(I − P_σ) per graph.
    sufficient : bool
        max_σ ‖I − P_σ‖₂ < 1 with no packet loss or dropout (any switching sequence converges).
    joint_unreachable : tuple of int
        Agents (1-based) the leader never reaches over a window (empty: joint Assumption 1 holds).
    mean_rate : float or None
        Asymptotic rate of E[e_k] per iteration (exact).
    mean_square_rate : float or None
        ρ(E[A ⊗ A])^{1/2}: the rate of the RMS error per iteration (exact).
    exact_rate : float or None
        Deterministic asymptotic rate (periodic switching without random faults).
    notes : tuple of str
        What is and is not guaranteed, in words.
    """

    graph_rho: tuple
    graph_spectral_radius: tuple
    sufficient: bool
    joint_unreachable: tuple
    mean_rate: float | None
    mean_square_rate: float | None
    exact_rate: float | None
    notes: tuple = field(default_factory=tuple)

    def to_dict(self) -> dict:
        return {"graph_rho": list(self.graph_rho), "graph_spectral_radius": list(self.graph_spectral_radius),
                "sufficient": self.sufficient, "joint_unreachable": list(self.joint_unreachable),
                "mean_rate": self.mean_rate, "mean_square_rate": self.mean_square_rate,
                "exact_rate": self.exact_rate, "notes": list(self.notes)}


def _rho(A: np.ndarray) -> float:
    return float(np.max(np.abs(np.linalg.eigvals(A)))) if A.size else 0.0


def _graph_moments(net, g: int, r: np.ndarray, second: bool):
    """Mean map E[A] (D, D) and, if asked, E[A ⊗ A] of one iteration on graph g with gain ratios r (M,)."""
    M = net.n_agents
    rows, cols = net.links
    L = rows.size
    hold = net.policy == "hold"
    D = M + L if hold else M
    w = net.link_weights(g)
    topo = net.switching.graphs[g]
    s = topo.pinning
    diag0 = net.graph_diagonal(g)
    link_p = net.link_loss_probabilities
    mean = np.zeros((D, D))
    groups = []   # (row indices, list of (prob, rows (len, D)))
    for j in range(M):
        links = [l for l in range(L) if rows[l] == j and w[l] > 0]
        pinned = s[j] > 0
        events = [(l, float(link_p[l])) for l in links]
        if pinned and not hold:
            events.append(("pin", float(net.leader_loss[j])))
        idx = [j] + ([M + l for l in range(L) if rows[l] == j] if hold else [])
        outcomes = []
        n_ev = len(events)
        if 2 ** n_ev > ENUMERATION_LIMIT:
            raise MasilcError(f"network analysis: agent {j + 1} has {n_ev} random links, too many to enumerate")
        for bits in itertools.product((1, 0), repeat=n_ev):
            prob = 1.0
            ok = {}
            for (ev, p), b in zip(events, bits):
                prob *= (1.0 - p) if b else p
                ok[ev] = bool(b)
            if prob == 0.0:
                continue
            vals = np.zeros((len(idx), D))
            # xi_j = c [ present e_j - sum_used w (used value) ] ; e_j' = e_j - r_j xi_j
            xi = np.zeros(D)
            pin_on = pinned and (hold or ok.get("pin", True))
            present = (s[j] if pin_on else 0.0)
            used_w = []
            for l in links:
                delivered = ok[l]
                if hold or delivered:
                    present += w[l]
                    used_w.append((l, delivered))
            c = 1.0
            if net.renormalise and not hold:
                c = diag0[j] / present if present > 0 else 0.0
            xi[j] += c * present
            for l, delivered in used_w:
                if delivered:
                    xi[cols[l]] -= c * w[l]
                else:
                    xi[M + l] -= c * w[l]
            vals[0] = -r[j] * xi
            vals[0, j] += 1.0
            if hold:
                for pos, l in enumerate([l for l in range(L) if rows[l] == j], start=1):
                    if w[l] > 0 and ok[l]:
                        vals[pos, cols[l]] = 1.0        # the fresh trajectory becomes the held one
                    else:
                        vals[pos, M + l] = 1.0          # kept (lost, or not a link of this graph)
            outcomes.append((prob, vals))
        for prob, vals in outcomes:
            mean[idx] += prob * vals
        groups.append((idx, outcomes))
    if not second:
        return mean, None
    # E[A ⊗ A]: rows of different groups are independent; within a group, enumerate
    K = np.kron(mean, mean)
    for idx, outcomes in groups:
        for a, ra in enumerate(idx):
            for b, rb in enumerate(idx):
                block = sum(prob * np.outer(vals[a], vals[b]) for prob, vals in outcomes)
                K[ra * D + rb] = block.reshape(-1)
    return mean, K


@blas_threads()
def network_analysis(network, *, ratios=None) -> NetworkAnalysis:
    """Convergence figures of a :class:`~masilc.system.network.FaultyNetwork` (module doc).

    Parameters
    ----------
    network : FaultyNetwork
    ratios : array_like, shape (M, N) or (M,), optional
        g_j(t) h_j(t), the product of the true (or identified) IOCP and the
        law's diagonal gain; 1 (exact IOCPs, the paper's law) by default.
        The rates are maxima over the distinct time samples.
    """
    from masilc.system.network import FaultyNetwork   # start-up: the network faults are loaded where they are analysed

    if not isinstance(network, FaultyNetwork):
        raise MasilcError(f"network: expected a FaultyNetwork, got {type(network).__name__}")
    sw = network.switching
    M = network.n_agents
    graphs = sw.graphs
    eye = np.eye(M)
    graph_rho = tuple(float(np.linalg.norm(eye - g.P, 2)) for g in graphs)
    graph_srad = tuple(_rho(eye - g.P) for g in graphs)
    random_loss = bool(np.any(network.link_loss > 0) or np.any(network.leader_loss > 0))
    notes = []
    if np.any(network.dropout > 0) or network.max_delay > 0:
        what = " and ".join(w for w, on in (("dropout", np.any(network.dropout > 0)), ("delays", network.max_delay > 0)) if on)
        notes.append(f"{what}: no convergence figure is computed; none is known to masilc for this model")
        return NetworkAnalysis(graph_rho, graph_srad, False, tuple(j + 1 for j in sw.unreachable()), None, None, None,
                               tuple(notes))
    R = np.ones((1, M)) if ratios is None else np.atleast_2d(np.asarray(ratios, dtype=float))
    if R.shape[-1] != M and R.shape[0] == M:
        R = R.T
    R = np.unique(R.reshape(-1, M), axis=0)
    period = sw.period()
    hold = network.policy == "hold"
    D = M + network.links[0].size if hold else M
    second = D <= MS_STATE_LIMIT and R.shape[0] <= 8
    mean_rate = ms_rate = 0.0
    for r in R:
        ops = [_graph_moments(network, g, r, second) for g in range(len(graphs))]
        if period is not None:
            A = np.eye(D)
            B = np.eye(D * D) if second else None
            for g in period:
                A = ops[g][0] @ A
                if second:
                    B = ops[g][1] @ B
            n = len(period)
            mean_rate = max(mean_rate, _rho(A) ** (1.0 / n))
            if second:
                ms_rate = max(ms_rate, _rho(B) ** (1.0 / (2 * n)))
        else:
            pi = sw.probabilities
            A = sum(p * ops[g][0] for g, p in enumerate(pi))
            mean_rate = max(mean_rate, _rho(A))
            if second:
                B = sum(p * ops[g][1] for g, p in enumerate(pi))
                ms_rate = max(ms_rate, np.sqrt(_rho(B)))
    exact = None
    if period is not None and not random_loss:
        exact, mean_rate, ms_rate = mean_rate, None, None
        notes.append(f"periodic switching without random faults: exact asymptotic rate {exact:.4f} per iteration")
    else:
        notes.append(f"mean error E[e_k] converges at rate {mean_rate:.4f} per iteration (exact, asymptotic)")
        if second:
            notes.append(f"RMS error converges at rate {ms_rate:.4f} per iteration (mean-square, exact, asymptotic); "
                         "one realisation's transient is not bounded by it")
        else:
            ms_rate = None
            notes.append("mean-square rate not computed (state too large)")
        if random_loss:
            notes.append("no deterministic guarantee under random packet loss: a realisation may cut an agent off")
    sufficient = max(graph_rho) < 1 and not random_loss
    if not random_loss:
        notes.append(("max over graphs of ||I - P_s||_2 = %.4f %s 1: " % (max(graph_rho), "<" if sufficient else ">="))
                     + ("every switching sequence converges (sufficient condition holds)" if sufficient else
                        "the sufficient condition fails; convergence rests on the figures above"))
    return NetworkAnalysis(graph_rho, graph_srad, sufficient, tuple(j + 1 for j in sw.unreachable()),
                           None if mean_rate is None else float(mean_rate),
                           None if ms_rate is None else float(ms_rate),
                           None if exact is None else float(exact), tuple(notes))


# ---------------------------------------------------------------------------
# initial-state shifts


@dataclass(frozen=True)
class ShiftAnalysis:
    """Predicted error floor under iteration-varying initial shifts (module doc).

    Attributes
    ----------
    std_constant : ndarray, shape (M, N) or None
        Stationary std of e_j(t) for Gaussian (or any i.i.d.) shifts with a constant gain.
    std_decreasing : ndarray, shape (M, N) or None
        The floor with a decreasing gain: the std of the free response O Δ alone.
    bound_constant : float or None
        For shifts bounded by β: the asymptotic bound on max_{j,t} |e| with a constant gain.
    """

    std_constant: np.ndarray | None
    std_decreasing: np.ndarray | None
    bound_constant: float | None

    def to_dict(self) -> dict:
        f = (lambda a: None if a is None else float(np.max(a)))
        return {"max_std_constant": f(self.std_constant), "max_std_decreasing": f(self.std_decreasing),
                "bound_constant": self.bound_constant}


def shift_analysis(error_map: np.ndarray, free_responses, *, std: float | None = None,
                   bound: float | None = None, max_terms: int = 20000) -> ShiftAnalysis:
    """Error floor for i.i.d. initial shifts (``std``) or bounded ones (``bound``).

    Parameters
    ----------
    error_map : ndarray, shape (M·N, M·N)
        T = I − blkdiag(G_j K_j)(P ⊗ I_N), agent-major
        (:func:`masilc.analysis.convergence.lifted_error_map`); ρ(T) < 1 required.
    free_responses : sequence of ndarray, shape (N, n_j)
        O_j (:func:`masilc.system.faults.free_response`).
    std, bound : float, optional
        Per-state std of Gaussian shifts, or the bound of bounded ones.
    """
    T = np.asarray(error_map, dtype=float)
    O_blocks = [np.asarray(O, dtype=float) for O in free_responses]
    M = len(O_blocks)
    N = O_blocks[0].shape[0]
    if T.shape != (M * N, M * N):
        raise MasilcError(f"error_map: expected shape ({M * N}, {M * N}), got {T.shape}")
    n_tot = sum(O.shape[1] for O in O_blocks)
    O = np.zeros((M * N, n_tot))
    c = 0
    for j, Oj in enumerate(O_blocks):
        O[j * N:(j + 1) * N, c:c + Oj.shape[1]] = Oj
        c += Oj.shape[1]
    if std is not None:
        # start-up: scipy.linalg is not loaded to read or check a scenario
        from scipy.linalg import solve_discrete_lyapunov   # before the cap: it covers the BLAS this loads
    with blas_threads():
        return _shift_floors(T, O, std, bound, max_terms, M, N, solve_discrete_lyapunov if std is not None else None)


def _shift_floors(T, O, std, bound, max_terms, M, N, lyapunov) -> ShiftAnalysis:
    rho = _rho(T)
    if rho >= 1:
        raise MasilcError(f"shift analysis: rho(T) = {rho:.4g} >= 1, learning does not converge; no floor exists")
    std_c = std_d = bnd = None
    TI = T - np.eye(M * N)
    if std is not None:
        Q = std ** 2 * (O @ O.T)
        Y = lyapunov(T, TI @ Q @ TI.T)
        std_d = np.sqrt(np.clip(np.diag(Q), 0, None)).reshape(M, N)
        std_c = np.sqrt(np.clip(np.diag(Q + Y), 0, None)).reshape(M, N)
    if bound is not None:
        X = TI @ O
        total = np.abs(O).sum(axis=1).max()
        for _ in range(max_terms):
            term = np.abs(X).sum(axis=1).max()
            total += term
            if term < 1e-14 * total:
                break
            X = T @ X
        bnd = float(bound * total)
    return ShiftAnalysis(std_c, std_d, bnd)
