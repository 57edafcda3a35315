"""The numbers a deployed agent shares with the others: max-consensus and neighbour exchanges over Zenoh.

A supervisor (:class:`~masilc.running.supervision.Supervisor`) on agent j
holds its own row only and asks an :class:`AgentShared` for what needs the
other agents (the protocol of
:class:`~masilc.running.supervision.SharedNumbers`):

* :meth:`AgentShared.max`: the maxima over all M agents of a few numbers,
  shared in one of two ways (``sharing``), with the same result bit for
  bit (a maximum is exact in floating point):

  - ``"broadcast"``: every agent publishes its numbers once, under its key
    of the run-wide key space ``masilc/<run-id>/all/<k>.<call>/<j>`` to
    which every agent of the run subscribes, and takes the element-wise
    maximum of the M rows in agent order.  One round: M published
    messages, M (M − 1) deliveries (Zenoh's fan-out), each the few
    numbers; every agent learns every agent's numbers, and needs a Zenoh
    path to every other (a session to each, or a router);
  - ``"flood"``: along the communication graph taken both ways: in each of
    D rounds (D the diameter of that undirected graph) every agent sends
    its running maxima to its neighbours and keeps the element-wise
    maximum of what it has and what it received.  After D rounds every
    agent holds the maxima over all agents.  D rounds of M published
    messages, D·2E deliveries (E the undirected links); an agent hears
    only from its neighbours, and only their running maxima.
* :meth:`AgentShared.change` and :meth:`AgentShared.noise_bands`: row j of
  P x (for a predicted output change x = Ĝ Δu, N numbers) and agent j's
  noise band β_j (from χ̂_i, one number), from what its in-neighbours send:
  one message per link, computed as the centralised run computes row j;
* :meth:`AgentShared.nominal`: the nominal ξ_j of the trial (eq. 3.12)
  that the supervisor's measure is on.  Without a loss it is the ξ_j the
  agent computed; over a lossy network (or past a deadline) the outputs
  the data plane lost are asked of their senders again
  (:meth:`~masilc.deploy.transport.AgentLink.fetch`, N numbers per lost
  link, retried until answered): the supervisor's numbers are the control
  plane, delivered whatever the loss pattern, so that its decisions are
  those of the centralised supervisor, whose measure is ξ = P e of the
  whole trial too.

Every message of the control plane is waited for up to the agent's
``timeout``; a neighbour that does not answer by then is gone, and the
agent stops with an error that names it (a supervisor cannot decide
alone: its decisions are the same on every agent or wrong).

A shared number may be infinite (a prediction miss μ_j is inf when an
agent's step predicted no change and one was measured): the maximum of
an inf is exact, so shared messages carry ±inf (never NaN).

Every call that received something is written to the agent's checkpoint
(with what it sent, so that after a restart it serves its neighbours again
what they may have missed); a restarted agent replays them from there.
"""

from __future__ import annotations

import time

import numpy as np

from masilc.errors import MasilcError
from masilc.running.supervision import error_band
from masilc.system.consensus import consensus_sum

__all__ = ["AgentShared", "flood_rounds", "Ledger", "SHARING"]

#: How a max-consensus travels: on the run-wide key space in one round, or flooded along the graph.
SHARING = ("broadcast", "flood")


def flood_rounds(n_agents: int, links: tuple[np.ndarray, np.ndarray], sources=None) -> int:
    """D: rounds after which flooding along ``links`` (taken both ways) has reached every agent.

    The diameter of the undirected graph for up to 2000 agents (breadth-first
    search from every agent), beyond that twice the eccentricity of agent 0
    (an upper bound: more rounds than needed leave the maxima as they are).
    With ``sources`` (agent indices): the rounds after which every agent has
    heard from one of them, the largest distance to the nearest source (one
    breadth-first search from all of them): enough for a number that every
    source holds alike.

    Raises
    ------
    MasilcError
        When the graph, taken both ways, is not connected: the agents of one
        part can never learn the others' numbers.
    """
    M = int(n_agents)
    if M == 1:
        return 0
    rows, cols = (np.asarray(a, dtype=np.intp) for a in links)
    a = np.concatenate([rows, cols])
    b = np.concatenate([cols, rows])
    order = np.argsort(a, kind="stable")
    indptr = np.zeros(M + 1, dtype=np.intp)
    np.cumsum(np.bincount(a, minlength=M), out=indptr[1:])
    nbrs = b[order]

    def frontier_name(source) -> str:
        return ", ".join(str(int(i) + 1) for i in np.asarray(source).reshape(-1)[:5])

    def eccentricity(source) -> int:
        seen = np.zeros(M, bool)
        frontier, depth = np.unique(np.asarray(source, dtype=np.intp).reshape(-1)), 0
        seen[frontier] = True
        while True:
            nxt = np.concatenate([nbrs[indptr[f]:indptr[f + 1]] for f in frontier]) if frontier.size else frontier
            nxt = np.unique(nxt[~seen[nxt]])
            if not nxt.size:
                break
            seen[nxt] = True
            frontier, depth = nxt, depth + 1
        if not seen.all():
            missing = np.flatnonzero(~seen)
            raise MasilcError("supervision cannot run deployed on this graph: agents "
                              + ", ".join(str(i + 1) for i in missing[:5]) + (" ..." if missing.size > 5 else "")
                              + f" share no link, in either direction, with agent {frontier_name(source)}'s part, so their "
                              "max-consensus never meets (set [supervision] enabled = false)")
        return depth

    if sources is not None:
        if not np.size(sources):
            raise MasilcError("flood_rounds: no source agent")
        return eccentricity(sources)
    if M <= 2000:
        return max(eccentricity(s) for s in range(M))
    return 2 * eccentricity(0)


class Ledger:
    """The agent's checkpoint records, in order: written as they come, read back when replaying.

    Parameters
    ----------
    checkpoint : CheckpointFolder
    saved : int
        Records already in the checkpoint (those below are replayed).
    sync : bool
    """

    def __init__(self, checkpoint, saved: int, sync: bool):
        self.checkpoint, self.saved, self.sync = checkpoint, int(saved), bool(sync)
        self.index = 0

    @property
    def replaying(self) -> bool:
        return self.index < self.saved

    def read(self, shape, *, infinite: bool = False) -> np.ndarray:
        """The next record ``shape`` (``infinite``: ±inf allowed, as shared numbers may be)."""
        out = self.checkpoint.read_trial(self.index, shape, infinite=infinite)
        self.index += 1
        return out

    def write(self, array) -> None:
        self.checkpoint.write_trial(self.index, np.asarray(array, dtype=float), sync=self.sync)
        self.index += 1


class AgentShared:
    """Agent j's answers to a supervisor's questions (see the module doc).

    Parameters
    ----------
    link : AgentLink
    index, n_agents, horizon : int
        j (0-based), M, N.
    topology : Topology
        The run's graph (its P is the supervisor's).
    rounds : int
        D (:func:`flood_rounds`).
    ledger : Ledger
    timeout : float
        The longest wait for a neighbour's message, in seconds.
    reference : ndarray, shape (N,), optional
        y_d, for the leader term of the nominal ξ_j of a pinned agent.
    sharing : {"broadcast", "flood"}
        How a max-consensus travels (see the module doc; the link must accept the run's
        members for ``"broadcast"``).
    """

    def __init__(self, link, index: int, n_agents: int, horizon: int, topology, rounds: int, ledger: Ledger,
                 timeout: float, reference=None, sharing: str = "flood"):
        self.link = link
        self.index, self.n_agents, self.horizon = int(index), int(n_agents), int(horizon)
        self.rows = (self.index,)
        self.topology = topology
        if sharing not in SHARING:
            raise MasilcError(f"sharing: expected one of {', '.join(SHARING)}, got {sharing!r}")
        self.sharing = sharing
        self.rounds = int(rounds) if sharing == "flood" or self.n_agents == 1 else 1
        self.ledger = ledger
        self.timeout = float(timeout)
        self.senders, self.weights = topology.neighbours(self.index)   # ascending: eq. 3.12's order
        self.pinning = float(topology.pinning[self.index])
        self.neighbours = tuple(sorted(set(link.senders) | set(link.receivers)))
        self.reference = None if reference is None else np.asarray(reference, dtype=float)
        self.k = -1
        self._call = 0
        self._trial = None       # (own output, what the data plane delivered, whether ξ_j is nominal)
        self.fetched = 0         # outputs asked of their senders again for the nominal ξ_j
        self.calls = 0           # max-consensus calls made
        self.exchanges = 0       # neighbour exchanges made
        self.waits: list[float] = []
        self.seconds = 0.0       # wall time spent in calls (messages, waits and the checkpoint records)

    def begin(self, k: int) -> None:
        """Iteration k starts: calls are numbered afresh (the calls before iteration 0, the supervisor's
        noise band, count as iteration 0's first)."""
        if int(k) != self.k:
            self.k, self._call = int(k), 0

    def _tag(self) -> int:
        self._call += 1
        return self._call

    def received(self, y, delivered: dict, nominal: bool) -> None:
        """Iteration k's own output ``y`` ``(N,)``, the in-neighbours' outputs the data plane ``delivered``
        (sender -> ``(N,)``), and whether the ξ_j computed from them is the nominal one (no loss, no deadline)."""
        self._trial = (np.asarray(y, dtype=float), dict(delivered), bool(nominal))

    # -- the supervisor's protocol --------------------------------------
    def nominal(self, y, xi):
        """ξ_j ``(1, N)`` of the trial, eq. 3.12 from every in-neighbour's output of this trial.

        Lossless, the consensus error the agent computed; otherwise the outputs
        that did not arrive are fetched from their senders (the control plane)
        and ξ_j is summed as the centralised run sums row j.
        """
        trial = self._trial
        if trial is None or trial[2]:
            return np.asarray(xi, dtype=float)
        began = time.perf_counter()
        try:
            return self._nominal(trial)
        finally:
            self.seconds += time.perf_counter() - began

    def _nominal(self, trial) -> np.ndarray:
        own, delivered, _ = trial
        N = own.shape[0]
        missing = [int(i) for i in self.senders if int(i) not in delivered]
        fetched = {}
        if missing:
            self.fetched += len(missing)
            if self.ledger.replaying:
                fetched = dict(zip(missing, self.ledger.read((len(missing), N))))
            else:
                start = time.monotonic()
                fetched = self.link.fetch(self.k, missing, start + self.timeout)
                self.waits.append(time.monotonic() - start)
                absent = [i for i in missing if i not in fetched]
                if absent:
                    raise MasilcError(f"agent {self.index + 1}: agent(s) " + ", ".join(str(i + 1) for i in absent)
                                      + f" did not answer for their output of iteration {self.k} within "
                                      f"{self.timeout:g} s (the supervisor's measure needs it whatever the loss "
                                      "pattern: a neighbour is gone)")
                self.ledger.write(np.array([fetched[i] for i in missing]).reshape(len(missing), N))
        q = len(self.senders)
        rows = np.array([delivered[int(i)] if int(i) in delivered else fetched[int(i)] for i in self.senders])
        return consensus_sum(own[None], np.zeros(q, dtype=np.intp), np.arange(q), self.weights,
                             rows.reshape(q, N), np.array([self.pinning]), self.reference)

    def change(self, x):
        """Row j of P x ``(1, N)`` for agent j's x ``(1, N)``: Σ_i a_{j,i} (x_j − x_i) + s_j x_j (as
        :func:`masilc.system.consensus.apply_P` sums it), from the in-neighbours' x_i."""
        x = np.asarray(x, dtype=float).reshape(1, -1)
        got = self._exchange(x[0])
        q = len(self.senders)
        return -consensus_sum(x, np.zeros(q, dtype=np.intp), np.arange(q), self.weights, got, [self.pinning],
                              np.zeros(x.shape[1]))

    def noise_bands(self, noise_std, horizon: int, false_alarm: float) -> np.ndarray:
        """β_j ``(1,)`` from agent j's χ̂_j and its in-neighbours' (row j of P, as the centralised band)."""
        chi = float(np.asarray(noise_std, dtype=float).reshape(-1)[0])
        got = self._exchange(np.array([chi]))
        sigma = np.zeros(self.n_agents)
        sigma[self.index] = chi
        sigma[list(self.senders)] = got[:, 0]
        row = self.topology.P_sparse[[self.index]]
        return error_band(row, sigma, horizon, false_alarm, n_agents=self.n_agents)

    def max(self, values, rounds: int | None = None) -> list[float]:
        """The element-wise maxima over all agents of ``values`` (this agent's): run-wide, or by flooding
        (over ``rounds`` rounds instead of D when fewer reach every agent with the maxima: see
        :func:`flood_rounds` with sources)."""
        began = time.perf_counter()
        try:
            if self.sharing == "broadcast" and self.n_agents > 1:
                return self._max_run_wide(values)
            return self._max(values, self.rounds if rounds is None else int(rounds))
        finally:
            self.seconds += time.perf_counter() - began

    def _max_run_wide(self, values) -> list[float]:
        """One round: publish on the run-wide key, take the maximum of the M rows in agent order."""
        mine = np.asarray(values, dtype=float).reshape(-1)
        tag = f"{self._tag()}.all"
        self.calls += 1
        if self.ledger.replaying:
            rec = self.ledger.read((2, mine.size), infinite=True)
            self.link.keep_shared(self.k, tag, rec[0])
            return [float(v) for v in rec[1]]
        self.link.publish_shared(self.k, tag, mine)
        others = [i for i in range(self.n_agents) if i != self.index]
        got = self._collect(tag, others)
        got[self.index] = mine
        now = got[0].copy()
        for i in range(1, self.n_agents):
            np.maximum(now, got[i], out=now)
        self.ledger.write(np.stack([mine, now]))
        return [float(v) for v in now]

    def _max(self, values, D: int) -> list[float]:
        mine = np.asarray(values, dtype=float).reshape(-1)
        n = mine.size
        tag = self._tag()
        self.calls += 1
        if D == 0:             # its own numbers are the maxima (one agent; nothing sent, nothing to record)
            return [float(v) for v in mine]
        if self.ledger.replaying:
            rec = self.ledger.read((D + 1, n), infinite=True)
            for r in range(D):
                self.link.keep_shared(self.k, f"{tag}.{r}", rec[r])
            return [float(v) for v in rec[D]]
        sent = np.zeros((D + 1, n))
        now = mine.copy()
        for r in range(D):
            sent[r] = now
            self.link.publish_shared(self.k, f"{tag}.{r}", now)
            got = self._collect(f"{tag}.{r}", self.neighbours)
            for values in got.values():
                now = np.maximum(now, values)
        sent[D] = now
        self.ledger.write(sent)
        return [float(v) for v in now]

    # -- messages ----------------------------------------------------------
    def _exchange(self, mine: np.ndarray) -> np.ndarray:
        """Send ``mine`` to the out-neighbours; the in-neighbours' ``(q, n)``, in ascending order."""
        began = time.perf_counter()
        try:
            return self._exchange_now(mine)
        finally:
            self.seconds += time.perf_counter() - began

    def _exchange_now(self, mine: np.ndarray) -> np.ndarray:
        tag = f"{self._tag()}.x"
        self.exchanges += 1
        q, n = len(self.senders), mine.size
        if q == 0:             # nothing to receive: what it sends is its own number, the same when replayed
            (self.link.keep_shared if self.ledger.replaying else self.link.publish_shared)(self.k, tag, mine)
            return np.zeros((0, n))
        if self.ledger.replaying:
            rec = self.ledger.read((q + 1, n), infinite=True)
            self.link.keep_shared(self.k, tag, rec[q])
            return rec[:q]
        self.link.publish_shared(self.k, tag, mine)
        got = self._collect(tag, [int(i) for i in self.senders])
        out = np.zeros((q + 1, n))
        for row, i in enumerate(self.senders):
            out[row] = got[int(i)]
        out[q] = mine
        self.ledger.write(out)
        return out[:q]

    def _collect(self, tag: str, agents) -> dict:
        start = time.monotonic()
        got = self.link.collect_shared(self.k, tag, agents, start + self.timeout)
        self.waits.append(time.monotonic() - start)
        absent = [i for i in agents if i not in got]
        if absent:
            raise MasilcError(f"agent {self.index + 1}: no supervision message {self.k}/{tag} from agent(s) "
                              + ", ".join(str(i + 1) for i in absent) + f" within {self.timeout:g} s")
        return got
