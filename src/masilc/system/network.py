"""What each agent receives: the consensus error of eq. 3.12 over a real network.

The paper's consensus error (eq. 3.12) assumes that agent j receives every
neighbour's output and, if pinned, the leader's y_d at every iteration::

    ξ_{j,k}(t+1) = Σ_i a_{j,i} (y_{i,k}(t+1) − y_{j,k}(t+1)) + s_j (y_d(t+1) − y_{j,k}(t+1)).

Here ξ_j is what agent j can compute from what it *received*.  A network
object has one method, ``consensus(k, outputs, reference) -> (xi, record)``,
called once per learning iteration k = 0, 1, 2, ... with the measured
outputs ``(M, N)``; ``record`` is a JSON-able dict of what failed (or None).

* :class:`PerfectNetwork`: ξ = P e (eq. 3.18), the paper's assumption.
* :class:`FaultyNetwork`: packet loss per link i → j and per leader link
  (independent per iteration, probability p, global or per link), with the
  policy ``"hold"`` (use the last trajectory received on that link) or
  ``"drop"`` (leave the term out, optionally renormalising the remaining
  weights); a switching graph (:class:`Switching`, checked against
  Assumption 1 in its joint form); agent dropout (an agent misses a trial:
  it sends no output, computes nothing and keeps its input); and delays of
  whole trials (link i → j delivers y_{i,k−d}).

Every random draw of iteration k comes from its own generator,
``default_rng(SeedSequence(seed, spawn_key=(0, k)))``, in a fixed order (all
links of the union graph, then the leader links, then dropout, then the
graph choice), so a run is reproducible from its seed and replaying a
campaign gives the same faults.

Records use 0-based agent indices (as arrays do): ``lost`` lists the links
``[j, i]`` (agent j did not receive agent i) of the active graph that failed
at iteration k, ``held`` those of them for which j used an older trajectory,
``leader_lost`` the pinned agents that missed y_d, ``dropped`` the agents
that missed the trial, and ``graph`` the index of the active graph.

Every ξ is summed by :func:`~masilc.system.consensus.consensus_sum` (eq.
3.12 term by term), so a row computed alone (``rows=[j]``, what a deployed
agent computes) is the row of the all-agents call bit for bit.
:meth:`FaultyNetwork.inbox` gives, for one agent, exactly the data the
vectorised ξ was computed from, so the per-agent path
(:func:`~masilc.laws.reciprocal.agent_consensus_error`) gives the same ξ_j.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, Sequence, runtime_checkable

import numpy as np

from masilc._validation import as_float_array, check_shape
from masilc.errors import AssumptionError, MasilcError
from masilc.system.consensus import consensus_sum, topology_consensus
from masilc.system.topology import Topology, distinct_values, unreachable_agents

__all__ = ["Network", "PerfectNetwork", "FaultyNetwork", "Switching", "Inbox", "POLICIES", "SWITCHING_RULES",
           "iteration_rng", "network_to_dict", "network_from_dict"]

POLICIES = ("hold", "drop")
SWITCHING_RULES = ("cyclic", "random", "sequence")


def iteration_rng(seed, k: int) -> np.random.Generator:
    """The generator of the network faults of iteration k: ``SeedSequence(seed, spawn_key=(0, k))``.

    (Plant faults of trial i use ``spawn_key=(1, i)``: the two streams never coincide.)
    """
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(0, int(k))))


@runtime_checkable
class Network(Protocol):
    """What a campaign asks a network: ξ_k from the outputs of iteration k."""

    def consensus(self, k: int, outputs: np.ndarray, reference: np.ndarray) -> tuple[np.ndarray, dict | None]:
        """ξ_k ``(M, N)`` and a JSON-able record of the faults of iteration k (or None)."""
        ...


@dataclass(frozen=True)
class Inbox:
    """What one agent received at an iteration (the per-agent path's input).

    Attributes
    ----------
    online : bool
        False if the agent missed the trial (then it computes nothing).
    neighbours : ndarray of int, shape (q,)
        Senders whose trajectory the agent uses.
    weights : ndarray, shape (q,)
        The weights it applies to them (a_{j,i}, renormalised if asked).
    outputs : ndarray, shape (q, N)
        The trajectories it uses (current, delayed or held).
    pinning : float
        The weight it applies to the leader's term (0 if it has no y_d).
    reference : ndarray, shape (N,)
        The y_d it uses (meaningful when ``pinning`` > 0).
    """

    online: bool
    neighbours: np.ndarray
    weights: np.ndarray
    outputs: np.ndarray
    pinning: float
    reference: np.ndarray


class PerfectNetwork:
    """Every output arrives every iteration: ξ = P e (eq. 3.18), the paper's setting.

    Parameters
    ----------
    topology : Topology
    """

    def __init__(self, topology: Topology):
        if not isinstance(topology, Topology):
            raise MasilcError(f"topology: expected a Topology, got {type(topology).__name__}")
        self.topology = topology
        self._last = None

    @property
    def n_agents(self) -> int:
        return self.topology.n_agents

    def consensus(self, k, outputs, reference):
        """ξ_k of eq. 3.12 (= P (y_d − y_k)), ``(M, N)``; the record is None (nothing fails)."""
        y = np.asarray(outputs, dtype=float)
        ref = np.asarray(reference, dtype=float)
        self._last = (y, ref)
        return topology_consensus(y, ref, self.topology), None

    def inbox(self, j: int) -> Inbox:
        """Agent j's data at the last :meth:`consensus` call."""
        if self._last is None:
            raise MasilcError("inbox: consensus has not been computed yet")
        y, ref = self._last
        idx, w = self.topology.neighbours(j)
        return Inbox(True, idx, w, y[idx], float(self.topology.pinning[j]), ref)


# ---------------------------------------------------------------------------
# switching graphs


def _reach_union(graphs: Sequence[Topology]) -> list[int]:
    """Agents (0-based) the leader cannot reach in the union of ``graphs``."""
    links = [g.links() for g in graphs]
    pinned = np.flatnonzero(sum(g.pinning for g in graphs))
    return unreachable_agents(graphs[0].n_agents, np.concatenate([r for r, _, _ in links]),
                              np.concatenate([i for _, i, _ in links]), pinned)


class Switching:
    """A switching communication graph: which graph is active at iteration k.

    Parameters
    ----------
    graphs : sequence of Topology
        The graphs σ = 0..n−1, all with M agents.  Each need not satisfy
        Assumption 1 on its own (build them with ``check_reachable=False``).
    rule : {"cyclic", "random", "sequence"}
        ``cyclic``: graph k mod n; ``sequence``: graph ``sequence[k mod len]``;
        ``random``: drawn independently at every iteration with ``probabilities``.
    probabilities : sequence of float, optional
        For ``random`` (default: uniform).
    sequence : sequence of int, optional
        For ``sequence``: 0-based graph indices, repeated.

    Notes
    -----
    Assumption 1 is checked in its joint form: over one window (one cycle,
    one pass of the sequence, or the graphs drawn with positive probability
    for ``random``) the union of the active graphs must let the leader reach
    every agent.  Otherwise :class:`AssumptionError` names the agents left out.
    """

    def __init__(self, graphs: Sequence[Topology], rule: str = "cyclic", *, probabilities=None, sequence=None):
        graphs = list(graphs)
        if not graphs:
            raise MasilcError("switching: the list of graphs is empty")
        for g, topo in enumerate(graphs):
            if not isinstance(topo, Topology):
                raise MasilcError(f"switching: graph {g}: expected a Topology, got {type(topo).__name__}")
            if topo.n_agents != graphs[0].n_agents:
                raise MasilcError(f"switching: graph {g} has {topo.n_agents} agents, graph 0 has {graphs[0].n_agents}")
        if rule not in SWITCHING_RULES:
            raise MasilcError(f"switching: rule: expected one of {', '.join(SWITCHING_RULES)}, got {rule!r}")
        n = len(graphs)
        self.graphs = tuple(graphs)
        self.rule = rule
        self.probabilities = None
        self.sequence = None
        if probabilities is not None and rule != "random":
            raise MasilcError("switching: probabilities are only for rule = \"random\"")
        if sequence is not None and rule != "sequence":
            raise MasilcError("switching: sequence is only for rule = \"sequence\"")
        if rule == "random":
            p = np.full(n, 1.0 / n) if probabilities is None else as_float_array(probabilities, "switching: probabilities", ndim=1)
            check_shape(p, (n,), "switching: probabilities")
            if np.any(p < 0) or np.any(p > 1) or abs(p.sum() - 1.0) > 1e-9:
                raise MasilcError(f"switching: probabilities must lie in [0, 1] and sum to 1, got {p.tolist()}")
            self.probabilities = p / p.sum()
        if rule == "sequence":
            if sequence is None or len(sequence) == 0:
                raise MasilcError("switching: rule = \"sequence\" needs a non-empty sequence of graph indices")
            seq = []
            for i, s in enumerate(sequence):
                if isinstance(s, (bool, np.bool_)) or not isinstance(s, (int, np.integer)) or not 0 <= s < n:
                    raise MasilcError(f"switching: sequence[{i}]: expected a graph index 0..{n - 1}, got {s!r}")
                seq.append(int(s))
            self.sequence = tuple(seq)
        missing = self.unreachable()
        if missing:
            raise AssumptionError(
                "Assumption 1 (joint form) violated: over a switching window the leader never reaches agent(s) "
                + ", ".join(str(j + 1) for j in missing)
                + f" ({self.window_text()})")

    @property
    def n_agents(self) -> int:
        return self.graphs[0].n_agents

    def window(self) -> tuple[int, ...]:
        """The graphs (indices) of one window of the joint Assumption 1."""
        if self.rule == "cyclic":
            return tuple(range(len(self.graphs)))
        if self.rule == "sequence":
            return tuple(sorted(set(self.sequence)))
        return tuple(int(g) for g in np.flatnonzero(self.probabilities > 0))

    def window_text(self) -> str:
        """The window of the joint Assumption 1, in words (for check)."""
        return {"cyclic": "one cycle of all graphs", "sequence": "one pass of the sequence",
                "random": "all graphs with positive probability"}[self.rule]

    def unreachable(self) -> list[int]:
        """Agents (0-based) not reached by the leader in the union over a window."""
        return _reach_union([self.graphs[g] for g in self.window()])

    def graph_index(self, k: int, rng: np.random.Generator) -> int:
        """Index of the graph active at iteration k (``rng``: that iteration's generator)."""
        u = rng.random()  # drawn for every rule, so the other draws do not depend on it
        n = len(self.graphs)
        if self.rule == "cyclic":
            return k % n
        if self.rule == "sequence":
            return self.sequence[k % len(self.sequence)]
        return int(min(np.searchsorted(np.cumsum(self.probabilities), u, side="right"), n - 1))

    def period(self) -> tuple[int, ...] | None:
        """The periodic graph sequence (cyclic, sequence), or None for random switching."""
        if self.rule == "cyclic":
            return tuple(range(len(self.graphs)))
        if self.rule == "sequence":
            return self.sequence
        return None


# ---------------------------------------------------------------------------
# the faulty network


def _probability(value, name: str, shape: tuple) -> np.ndarray:
    p = as_float_array(value, name, ndim=(0, len(shape)))
    if p.ndim == 0:
        p = np.full(shape, float(p))
    check_shape(p, shape, name)
    if np.any(p < 0) or np.any(p > 1):
        bad = p[(p < 0) | (p > 1)][0]
        raise MasilcError(f"{name}: a probability must lie in [0, 1], got {bad:g}")
    return p


class FaultyNetwork:
    """Consensus errors from what each agent received over a lossy, switching network.

    Parameters
    ----------
    graph : Topology or Switching
        The communication graph, fixed or switching.
    packet_loss : float or array_like, shape (M, M)
        Probability that the transmission i → j fails at an iteration; entry
        ``[j, i]`` for the link from i to j (rows as in the adjacency).
    leader_loss : float or array_like, shape (M,), optional
        Probability that a pinned agent misses y_d at an iteration (default:
        ``packet_loss`` if it is a number, else 0).
    policy : {"hold", "drop"}
        A failed link uses the trajectory last received on it (``hold``; the
        term is left out until something has arrived) or is left out (``drop``).
    renormalise : bool
        Scale agent j's remaining weights (neighbours and leader alike) by
        (Σ_i a_{j,i} + s_j) / (the part that is present), so its total gain
        stays that of the nominal graph.  An agent with nothing present has ξ_j = 0.
    dropout : float or array_like, shape (M,)
        Probability that an agent misses a trial: it sends nothing, computes
        nothing (ξ_j = 0) and keeps its input (the campaign sees ``dropped``).
    delay : int or array_like of int, shape (M, M)
        Whole-trial delays: link i → j delivers y_{i,k−d} at iteration k
        (nothing before k = d; the policy applies).  Entry ``[j, i]``.
    seed : int or None
        Seed of every fault draw (see the module doc).

    Examples
    --------
    >>> import numpy as np
    >>> topo = Topology([[0.0, 0.0], [-0.5, 0.5]], [1.0, 0.0])
    >>> net = FaultyNetwork(topo, packet_loss=0.0)
    >>> xi, record = net.consensus(0, np.zeros((2, 3)), np.ones(3))
    >>> np.array_equal(xi, topo.P @ np.ones((2, 3))), record["lost"]
    (True, [])
    """

    def __init__(self, graph, *, packet_loss=0.0, leader_loss=None, policy: str = "hold",
                 renormalise: bool = False, dropout=0.0, delay=0, seed: int | None = None):
        if isinstance(graph, Topology):
            graph = Switching([graph], "cyclic")
        if not isinstance(graph, Switching):
            raise MasilcError(f"graph: expected a Topology or a Switching, got {type(graph).__name__}")
        if policy not in POLICIES:
            raise MasilcError(f"policy: expected one of {', '.join(POLICIES)}, got {policy!r}")
        if seed is not None and (isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0):
            raise MasilcError(f"seed: expected a non-negative integer or None, got {seed!r}")
        self.switching = graph
        M = graph.n_agents
        self.policy = policy
        self.renormalise = bool(renormalise)
        self.seed = int(np.random.SeedSequence().entropy) if seed is None else int(seed)  # recorded, so reproducible
        self.link_loss = _probability(packet_loss, "packet_loss", (M, M))
        if leader_loss is None:
            leader_loss = packet_loss if np.ndim(packet_loss) == 0 else 0.0
        self.leader_loss = _probability(leader_loss, "leader_loss", (M,))
        self.dropout = _probability(dropout, "dropout", (M,))
        d = np.asarray(delay)
        if d.dtype.kind not in "iu" or np.any(d < 0):
            raise MasilcError(f"delay: expected non-negative whole numbers of trials, got {delay!r}")
        self.delay = np.broadcast_to(d, (M, M)).astype(int) if d.ndim == 0 else check_shape(d.astype(int), (M, M), "delay")
        # the union of the links of every graph: hold memory is kept per (receiver, sender) pair
        links = [g.links() for g in graph.graphs]
        union = distinct_values(np.concatenate([r * M + i for r, i, _ in links]))   # sorted by receiver, then sender
        self._rows = (union // M).astype(int)   # receiver j
        self._cols = (union % M).astype(int)    # sender i
        # per graph: the weight of each union link (0 where the graph has no such link) and the diagonal of P
        self._w = []
        self._diag = []
        for g, (r, i, w) in zip(graph.graphs, links):
            weights = np.zeros(union.size)
            weights[np.searchsorted(union, r * M + i)] = w
            self._w.append(weights)
            self._diag.append(g.laplacian_diagonal() + g.pinning)
        self._pin_loss = self.leader_loss
        self._link_p = self.link_loss[self._rows, self._cols] if self._rows.size else np.zeros(0)
        self._link_d = self.delay[self._rows, self._cols] if self._rows.size else np.zeros(0, int)
        self.reset()

    @property
    def n_agents(self) -> int:
        return self.switching.n_agents

    @property
    def graphs(self) -> tuple[Topology, ...]:
        return self.switching.graphs

    @property
    def links(self) -> tuple[np.ndarray, np.ndarray]:
        """The links of the union of the graphs, ``(receivers, senders)``, each ``(L,)`` int,
        sorted by receiver, then sender (the order of ``missed`` in :meth:`consensus`)."""
        return self._rows.copy(), self._cols.copy()

    def link_weights(self, graph: int) -> np.ndarray:
        """The weight a_{j,i} of each link of :attr:`links` in graph ``graph`` (0 where it has none)."""
        return self._w[int(graph)].copy()

    @property
    def max_delay(self) -> int:
        return int(self.delay.max()) if self.delay.size else 0

    def graph_diagonal(self, graph: int) -> np.ndarray:
        """The diagonal of graph ``graph``'s P = L + S, ``(M,)``."""
        return self._diag[int(graph)].copy()

    @property
    def link_loss_probabilities(self) -> np.ndarray:
        """The probability that each link of :attr:`links` loses a trial's packet, ``(L,)``."""
        return self._link_p.copy()

    def reset(self) -> None:
        """Forget what was received (done automatically when k = 0 comes again)."""
        self._next_k = 0
        self._held = None        # (links, N): last trajectory received on each union link
        self._has = None         # (links,) bool
        self._held_ref = None    # (M, N): last y_d received by each agent
        self._has_ref = None
        self._past: list[tuple[np.ndarray, np.ndarray]] = []  # recent (outputs, dropped), newest last
        self._inboxes = None

    def to_dict(self) -> dict:
        """A JSON-able description of the faults (for metadata)."""
        sw = self.switching
        return {"kind": "faulty", "policy": self.policy, "renormalise": self.renormalise, "seed": self.seed,
                "packet_loss": self.link_loss.tolist() if np.ptp(self.link_loss) else float(self.link_loss.flat[0]),
                "leader_loss": self.leader_loss.tolist() if np.ptp(self.leader_loss) else float(self.leader_loss[0]),
                "dropout": self.dropout.tolist() if np.ptp(self.dropout) else float(self.dropout[0]),
                "delay": self.delay.tolist() if np.ptp(self.delay) else int(self.delay.flat[0]),
                "graphs": len(sw.graphs), "rule": sw.rule,
                "sequence": None if sw.sequence is None else list(sw.sequence),
                "probabilities": None if sw.probabilities is None else sw.probabilities.tolist()}

    # -- the draws of one iteration -------------------------------------
    def draw(self, k: int) -> dict:
        """The random events of iteration k: ``link_fail`` (union links), ``leader_fail`` (M,),
        ``dropped`` (M,), ``graph`` (index).  A pure function of (seed, k)."""
        rng = iteration_rng(self.seed, k)
        M = self.n_agents
        link_fail = rng.random(self._rows.size) < self._link_p
        leader_fail = rng.random(M) < self._pin_loss
        dropped = rng.random(M) < self.dropout
        graph = self.switching.graph_index(k, rng)
        return {"link_fail": link_fail, "leader_fail": leader_fail, "dropped": dropped, "graph": graph}

    # -- consensus ---------------------------------------------------------
    def consensus(self, k, outputs, reference, *, missed=None, rows=None):
        """ξ_k ``(M, N)`` from what each agent received at iteration k, and the record.

        Must be called for k = 0, 1, 2, ... in order (k = 0 starts afresh).
        ``missed`` (bool, one entry per link of :attr:`links`) marks transmissions
        that really failed (a deployed agent's message that missed its deadline):
        they are handled by the policy exactly as the drawn losses are.
        ``rows`` (agent indices), if given, limits ξ to those agents (the other
        rows are 0; a deployed agent computes its own row): only these
        agents' hold memory is kept, and ``reference`` may be None when none
        of them is pinned (y_d is read only by the pinned agents).

        Each row is eq. 3.12 over what agent j used, summed as
        :func:`~masilc.system.consensus.consensus_sum` sums it::

            ξ_j = c_j [ Σ_{i used} a_{j,i} (ỹ_{j,i} − y_j) + s_j^used (ỹ_{d,j} − y_j) ]

        with ỹ the trajectory used on each link (this iteration's, a delayed or
        a held one), ỹ_{d,j} the y_d agent j holds, and c_j the renormalisation
        (1 without it).  With everything on time this is the fault-free ξ, bit for bit.
        """
        k = int(k)
        if k == 0:
            self.reset()
        if k != self._next_k:
            raise MasilcError(f"network: expected iteration {self._next_k}, got {k} (iterations must come in order)")
        y = np.asarray(outputs, dtype=float)
        M = self.n_agents
        if y.ndim != 2 or y.shape[0] != M:
            raise MasilcError(f"outputs: expected shape ({M}, N), got {y.shape}")
        N = y.shape[1]
        mine = np.ones(M, bool)
        if rows is not None:
            mine = np.zeros(M, bool)
            mine[np.asarray(rows, dtype=np.intp)] = True
        ev = self.draw(k)
        g = ev["graph"]
        w, diag0 = self._w[g], self._diag[g]
        topo = self.switching.graphs[g]
        s = topo.pinning
        pinned = (s > 0) & mine
        if reference is None:
            if pinned.any():
                raise MasilcError("network: a pinned agent's consensus error needs the reference y_d")
            ref = None
        else:
            ref = np.asarray(reference, dtype=float)
            check_shape(ref, (N,), "reference")
        if self._held is None:
            self._held = np.zeros((self._rows.size, N))
            self._has = np.zeros(self._rows.size, bool)
            self._held_ref = np.zeros((M, N))
            self._has_ref = np.zeros(M, bool)
        dropped = ev["dropped"]
        self._past.append((y, dropped))
        del self._past[:-(self.max_delay + 1)]

        rows, cols = self._rows, self._cols
        active = (w > 0) & mine[rows]                    # links of the active graph (into the agents computed)
        # what arrives on each union link now: the output of iteration k - d from an online sender
        lag = self._link_d
        avail = lag <= len(self._past) - 1
        sent_dropped = np.zeros(rows.size, bool)
        for lag_value in np.unique(lag[avail]) if rows.size else []:
            sel = avail & (lag == lag_value)
            sent_dropped[sel] = self._past[-1 - lag_value][1][cols[sel]]
        receiver_on = ~dropped[rows]
        arrives = active & avail & ~sent_dropped & ~ev["link_fail"] & receiver_on
        if missed is not None:
            missed = np.asarray(missed, dtype=bool)
            check_shape(missed, (rows.size,), "missed")
            arrives &= ~missed
        ref_arrives = pinned & ~ev["leader_fail"] & ~dropped

        # update the hold memory with what arrived
        for lag_value in np.unique(lag[arrives]) if rows.size else []:
            sel = arrives & (lag == lag_value)
            self._held[sel] = self._past[-1 - lag_value][0][cols[sel]]
        self._has |= arrives
        if ref_arrives.any():
            self._held_ref[ref_arrives] = ref
        self._has_ref |= ref_arrives

        failed = active & receiver_on & ~arrives          # links whose transmission of iteration k failed
        leader_failed = pinned & ~dropped & ~ref_arrives
        if self.policy == "hold":
            used = active & receiver_on & self._has       # includes everything that just arrived
            ref_used = pinned & ~dropped & self._has_ref
        else:
            used = arrives
            ref_used = ref_arrives
        held = used & ~arrives
        fresh = arrives & (lag == 0)

        record = {"k": k, "graph": int(g),
                  "lost": [[int(rows[l]), int(cols[l])] for l in np.flatnonzero(failed)],
                  "held": [[int(rows[l]), int(cols[l])] for l in np.flatnonzero(held & failed)],
                  "leader_lost": [int(j) for j in np.flatnonzero(leader_failed)],
                  "dropped": [int(j) for j in np.flatnonzero(dropped & mine)]}

        exact = (bool(np.all(fresh == active)) and bool(np.all(ref_arrives == pinned)) and not (dropped & mine).any())
        factor = np.ones(M)
        if exact:   # everything arrived on time: the fault-free ξ of eq. 3.12, bit for bit
            xi = consensus_sum(y, rows[active], cols[active], w[active], y, np.where(pinned, s, 0.0), ref)
        else:
            links = np.flatnonzero(used)
            traj = self._held[links]   # what arrived now was just written there: this iteration's or a delayed output
            pin = np.where(ref_used, s, 0.0)
            xi = consensus_sum(y, rows[links], np.arange(links.size), w[links], traj, pin,
                               self._held_ref if ref_used.any() else None)
            if self.renormalise:
                absent_w = np.bincount(rows[active & ~used], weights=w[active & ~used], minlength=M)
                absent_s = np.where(pinned & ~ref_used, s, 0.0)
                present = diag0 - absent_w - absent_s
                nothing = (np.bincount(rows[used], minlength=M) == 0) & ~ref_used
                present[nothing] = 0.0          # not a rounding residue of the subtraction
                with np.errstate(divide="ignore", invalid="ignore"):
                    factor = np.where(present > 0, diag0 / present, 0.0)
                xi = factor[:, None] * xi
            xi[dropped] = 0.0
        # what each agent used, for inbox()
        self._inboxes = (y, ref, used, fresh, w, factor, ref_used, s, dropped)
        self._next_k = k + 1
        return xi, record

    def inbox(self, j: int) -> Inbox:
        """Exactly the data agent j used at the last :meth:`consensus` call."""
        if self._inboxes is None:
            raise MasilcError("inbox: consensus has not been computed yet")
        if not 0 <= j < self.n_agents:
            raise MasilcError(f"agent index: expected 0..{self.n_agents - 1}, got {j}")
        y, ref, used, fresh, w, factor, ref_used, s, dropped = self._inboxes
        N = y.shape[1]
        if ref is None:   # computed for agents that do not see the leader only
            ref = np.zeros(N)
        if dropped[j]:
            return Inbox(False, np.zeros(0, int), np.zeros(0), np.zeros((0, N)), 0.0, ref)
        links = np.flatnonzero(used & (self._rows == j))
        traj = np.where(fresh[links, None], y[self._cols[links]], self._held[links])
        pin = float(factor[j] * s[j]) if ref_used[j] else 0.0
        r = self._held_ref[j] if ref_used[j] else ref
        return Inbox(True, self._cols[links].copy(), factor[j] * w[links], traj, pin, r.copy())


# ---------------------------------------------------------------------------
# persistence (checkpoints rebuild the network of a campaign)


def network_to_dict(network: FaultyNetwork) -> dict:
    """Everything that defines a :class:`FaultyNetwork`, as JSON-able data (graphs included)."""
    if not isinstance(network, FaultyNetwork):
        raise MasilcError(f"network: only a FaultyNetwork can be saved, got {type(network).__name__}")
    sw = network.switching
    return {"graphs": [{"laplacian": g.laplacian.tolist(), "pinning": g.pinning.tolist()} for g in sw.graphs],
            "rule": sw.rule, "probabilities": None if sw.probabilities is None else sw.probabilities.tolist(),
            "sequence": None if sw.sequence is None else list(sw.sequence),
            "packet_loss": network.link_loss.tolist(), "leader_loss": network.leader_loss.tolist(),
            "policy": network.policy, "renormalise": network.renormalise, "dropout": network.dropout.tolist(),
            "delay": network.delay.tolist(), "seed": network.seed}


def network_from_dict(data: dict) -> FaultyNetwork:
    """The network saved by :func:`network_to_dict`."""
    try:
        graphs = [Topology(g["laplacian"], g["pinning"], check_reachable=False) for g in data["graphs"]]
        sw = Switching(graphs, data["rule"], probabilities=data["probabilities"], sequence=data["sequence"])
        return FaultyNetwork(sw, packet_loss=data["packet_loss"], leader_loss=data["leader_loss"],
                             policy=data["policy"], renormalise=data["renormalise"], dropout=data["dropout"],
                             delay=np.array(data["delay"], dtype=int), seed=data["seed"])
    except (KeyError, TypeError) as exc:
        raise MasilcError(f"network: incomplete description ({exc})") from None
