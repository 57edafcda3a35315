"""One agent of a deployed run: identify, then learn trial by trial with its neighbours.

:class:`DeployedAgent` is what ``masilc agent`` runs.  It holds agent j's
plant, its identification session, its law state and its checkpoint
folder, and talks to its neighbours only through an
:class:`~masilc.deploy.transport.AgentLink`.  Learning iteration k
(k = 0 is the base input u0, whose output is the first identification
experiment's base trial, as in :class:`~masilc.running.campaign.Campaign`):

1. measure y_{j,k} (a plant trial of u_{j,k}; for k = 0 the base trial);
2. publish y_{j,k} under ``masilc/<run-id>/<k>/<j>``;
3. wait for the in-neighbours' y_{i,k} that the loss pattern lets through,
   until the deadline; a message that misses it is handled by the
   ``[faults]`` policy (hold the last value received on that link, or
   drop the link for this iteration), exactly as a drawn loss;
4. ξ_{j,k}: row j of the scenario's network model
   (:meth:`~masilc.system.network.FaultyNetwork.consensus` with ``rows=[j]``)
   from what arrived: eq. 3.12, Σ_i a_{j,i} (y_i − y_j) + s_j (y_d − y_j),
   summed as the centralised run sums row j (bit for bit without a loss);
   it reads y_d only when s_j > 0 (an unpinned agent holds none unless the
   supervisor's envelope needs it);
5. the stops every agent takes together (``tolerance`` and
   ``error_limit`` on max_j max_t |e_j|, computed by max-consensus without
   y_d at the unpinned agents: :meth:`DeployedAgent._error_max`), then
   u_{j,k+1}: the supervisor's decision on agent j's row
   (:class:`~masilc.running.supervision.Supervisor` with the shared numbers
   of :class:`~masilc.deploy.shared.AgentShared`), or unsupervised the
   law's per-agent update (``agent_step``, eq. 3.14 for the paper's law),
   unless k = K or a safeguard stops it (``input_limit``: a shared flag, so
   every agent stops at the same trial).

Nothing central takes part: agent j starts trial k + 1 once it has its
in-neighbours' trial k.  An agent that stops with an error publishes it (a
``fail`` message, :meth:`~masilc.deploy.transport.AgentLink.publish_failure`);
an agent that hears one stops with that reason and passes it on.

Checkpoint: after every identification trial its output, and for every
learning iteration first the measurement, then what was received (only
over a lossy network or with a deadline, where it depends on when messages
came; otherwise a restarted agent asks its in-neighbours again, who serve
every output they published), each a sealed file (:class:`~masilc.running.checkpoint.CheckpointFolder`),
forced to the disk before the agent goes on (``sync=False``: written
atomically but not forced; a killed process still loses nothing, a power
cut may).  A
restarted agent replays them: no trial is run twice, the noise stream and
the hold memory are where they were, and a measurement already published
is published again (neighbours that had it count it as a duplicate).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from masilc._io import atomic_write
from masilc._threads import blas_threads
from masilc.deploy.auto import COMMISSIONED, CommissionedAuto, ProbedNStepDesign, SessionKeeper
from masilc.deploy.commission import CommissionClient
from masilc.deploy.local import DISTRIBUTED, agent_init, agent_law_state
from masilc.deploy.noise import pooled_noise
from masilc.deploy.shared import AgentShared, Ledger
from masilc.deploy.transport import AgentLink, RunStopped
from masilc.errors import MasilcError
from masilc.identification.design import NStepDesign
from masilc.identification.model import DEFAULT_MEMORY, lifted_kept
from masilc.running.checkpoint import CheckpointError, CheckpointFolder
from masilc.running.supervision import Supervisor
from masilc.system.consensus import consensus_sum

__all__ = ["DeployedAgent", "CHECKPOINT", "RESULT_JSON", "RESULT_NPZ", "DEFAULT_SHARING"]

CHECKPOINT = "checkpoint"
RESULT_JSON = "agent.json"
RESULT_NPZ = "agent.npz"
KIND = "masilc-deployed-agent"
#: Seconds an agent restarted after its last iteration keeps answering its out-neighbours' queries.
AFTER_THE_END = 30.0
#: Seconds an agent that stopped with an error keeps serving its "fail" message to the agents that ask again.
FAIL_LINGER = 3.0
#: How a max-consensus travels unless told otherwise (:data:`masilc.deploy.shared.SHARING`).
DEFAULT_SHARING = "flood"


class DeployedAgent:
    """Agent j of a deployed run.

    Parameters
    ----------
    view : AgentView
        Its part of the scenario (:func:`masilc.deploy.local.agent_view`).
    plant : SimulatedAgentPlant or FunctionAgentPlant
    iterations : int
        K.
    run_id : str
    fingerprint : str
        Of the scenario, seed and K (a checkpoint of another run is refused).
    out : path
        Its own folder: ``checkpoint/``, then ``agent.json`` and ``agent.npz``.
    link_config : zenoh.Config
    deadline : float or None
        Seconds to wait for the in-neighbours' messages of an iteration after
        publishing one's own; a message later than that counts as lost.
        None: wait (up to ``timeout``).
    timeout : float
        Without a deadline, the longest wait before giving up with an error.
    keep_experiments : bool, optional
        As the centralised identification decides it for M agents (by default).
    sync : bool
        Force every checkpoint file to the disk before going on.
    sharing : {"broadcast", "flood"}
        How the supervisor's and the stops' max-consensus travels (:mod:`masilc.deploy.shared`);
        the same on every agent of a run.
    """

    def __init__(self, view, plant, *, iterations: int, run_id: str, fingerprint: str, out, link_config,
                 deadline: float | None = None, timeout: float = 600.0, keep_experiments: bool | None = None,
                 sync: bool = True, sharing: str = DEFAULT_SHARING):
        self.view = view
        self.plant = plant
        self.K = int(iterations)
        self.run_id = run_id
        self.fingerprint = fingerprint
        self.out = Path(out)
        self.link_config = link_config
        self.deadline = deadline
        self.timeout = float(timeout)
        self.keep_experiments = keep_experiments
        self.sync = bool(sync)
        self.sharing = sharing
        N = view.horizon
        q = len(view.senders)
        self._width = max(N, q + 2)
        self._slot = {i: n for n, i in enumerate(view.senders)}
        self.waits: list[float] = []
        self.compute: list[float] = []
        self.trial_time: list[float] = []       # the plant trial of each iteration
        self.saving: list[float] = []           # its checkpoint files
        self.iteration_time: list[float] = []   # the whole iteration, wall clock
        self.iteration_cpu: list[float] = []    # the CPU time this process spent on it (all its threads)
        self.shared_time: list[float] = []      # of the iteration, the supervisor's and the stops' shared numbers
        self.records: list[dict] = []
        self.stop_reason = "running"
        self.stop_detail = ""
        self.resumed_from = 0
        self.shared = None
        self.supervisor = None
        self.commission = None                  # law auto's commissioning requests (deploy.commission)

    # -- checkpoint --------------------------------------------------------
    def _open_checkpoint(self) -> CheckpointFolder:
        folder = self.out / CHECKPOINT
        meta = {"kind": KIND, "deploy_run": self.run_id, "agent": self.view.index, "fingerprint": self.fingerprint,
                "iterations": self.K, "senders": list(self.view.senders), "simulated": bool(self.plant.simulated),
                "sharing": self.sharing}
        if (folder / "setup.masilc").exists():
            ckpt = CheckpointFolder.open(folder)
            got = ckpt.meta
            if got.get("kind") != KIND:
                ckpt.close()
                raise CheckpointError(f"{folder}: not the checkpoint of a deployed agent")
            if got.get("deploy_run") != self.run_id:
                ckpt.close()
                raise CheckpointError(f"{folder}: holds run {got.get('deploy_run')!r}, not run {self.run_id!r} "
                                      "(give its --run-id, or a new --out)")
            for key in ("agent", "fingerprint", "iterations", "senders", "simulated", "sharing"):
                if got.get(key, "flood" if key == "sharing" else None) != meta[key]:   # (flood: before --share)
                    ckpt.close()
                    raise CheckpointError(f"{folder}: was written for another {key} "
                                          f"({got.get(key)!r}, now {meta[key]!r}); use a new --out")
            return ckpt
        arrays = {"u0": self.view.u0} if self.view.reference is None else {"reference": self.view.reference,
                                                                             "u0": self.view.u0}
        return CheckpointFolder.create(folder, meta, arrays)

    # -- the run -------------------------------------------------------------
    def run(self) -> dict:
        """Identify, learn, write ``agent.json`` and ``agent.npz``; the facts of the run."""
        view, N = self.view, self.view.horizon
        j = view.index
        ckpt = self._open_checkpoint()
        link = None
        try:
            led = Ledger(ckpt, ckpt.count(), self.sync)
            self.resumed_from = led.saved
            # the session first: a bad endpoint or configuration is found before any trial is run
            run_wide = view.rounds is not None and self.sharing == "broadcast"
            link = AgentLink(self.run_id, j, view.senders, self.link_config, N, receivers=view.receivers,
                             members=view.n_agents if run_wide else None)
            if view.rounds is not None:
                self.shared = AgentShared(link, j, view.n_agents, N, view.whole.topology, view.rounds, led,
                                          self.timeout, reference=view.reference, sharing=self.sharing)
            law, design, keeper = view.law, view.design, None
            if law.name in COMMISSIONED:   # its choice is asked of the coordinator (deploy.auto)
                keeper = SessionKeeper()
                design = ProbedNStepDesign(delta=design.delta, repeats=design.repeats, keeper=keeper)
                self.commission = CommissionClient(link.session, self.run_id, j, led, self.timeout)
                law = CommissionedAuto(view.law, self.commission, view.whole, j, keeper, DISTRIBUTED)
            # -- identification on its own plant --------------------------
            if isinstance(design, NStepDesign):
                kept = "full" if view.law.needs == "lifted" else "none"
                if kept == "none" and view.supervision.enabled:   # the supervisor predicts with Ĝ_j: kept as
                    kept = lifted_kept("auto", view.n_agents, N, DEFAULT_MEMORY)   # the run keeps it for M agents
                keep = self.keep_experiments
                if keep is None:   # as the centralised run decides it for all M agents
                    keep = 16 * design.repeats * view.n_agents * N <= DEFAULT_MEMORY // 4
                session = design.session(view.u0[None], lifted=kept, keep_experiments=keep)
            else:
                session = design.session(view.u0[None])
            ident_outputs = []
            while not session.done:
                if led.replaying:
                    y = led.read((1, N))[0]
                    self.plant.skip(1)
                else:
                    y, _ = self.plant.run(session.next_input()[0])
                    led.write(y[None])
                ident_outputs.append(y)
                session.record(y[None, None])
            ident = session.result()
            with blas_threads():
                if self.shared is not None:
                    self.shared.begin(0)
                    # the supervisor's bands: χ̂_j and the drift test pooled over the agents (deploy.noise)
                    if view.supervision.enabled and isinstance(design, NStepDesign) and ident.diagnostics is not None:
                        own = ident
                        ident = pooled_noise(own, session.probe, self.shared, j, view.n_agents)
                        if keeper is not None:
                            keeper.alias(ident, own)
                init = agent_init(view.whole, self.shared, j)
                if self.commission is None:
                    agent_state = agent_law_state(law, view.problem, view.whole, ident, view.safeguards,
                                                  self.shared, j)
                    first = init(law, view.problem, ident, view.safeguards) if view.supervision.enabled else None
                else:   # one choice, as masilc run makes one: the supervisor gets the same state
                    first = init(law, view.problem, ident, view.safeguards)
                    agent_state = law.agent_state(first, 0)
                if view.supervision.enabled:   # on agent j's row, with the numbers it shares (deploy.shared)
                    self.supervisor = Supervisor(view.supervision, view.problem, ident, law, first,
                                                 view.safeguards, design=design, iterations=self.K,
                                                 shared=self.shared, init=init)
            net = view.network
            for graph in net.graphs:   # P's sparse form (and scipy.sparse) before the first iteration's clock
                graph.P_sparse
            rows, cols = net.links
            mine = np.flatnonzero(rows == j)
            # lossless and waited for: ξ_j straight from the in-neighbours' outputs (eq. 3.12, as the network model
            # sums it), without the network model's M-agent bookkeeping
            direct = not view.lossy and self.deadline is None
            in_idx, in_w = view.whole.topology.neighbours(j)
            own_ref = view.reference if view.pinning > 0 else None
            u = view.u0.copy()
            inputs, outputs, true, xis = [], [], [], []
            base_from_ident = isinstance(design, NStepDesign)
            for k in range(self.K + 1):
                began, began_cpu = time.perf_counter(), time.process_time()
                shared_before = 0.0 if self.shared is None else self.shared.seconds
                trial_s = save_s = 0.0
                if self.shared is not None:
                    self.shared.begin(k)
                # 1. measure
                if led.replaying:
                    meas = led.read((2, N))
                    y, y_true = meas[0], (meas[1] if self.plant.simulated else None)
                    if not (k == 0 and base_from_ident):
                        self.plant.skip(1)
                else:
                    t0 = time.perf_counter()
                    if k == 0 and base_from_ident:
                        y = ident.base_outputs[0, 0]
                        y_true = self.plant.noise_free(u) if self.plant.simulated else None
                    else:
                        y, y_true = self.plant.run(u)
                    t1 = time.perf_counter()
                    led.write(np.stack([y, np.zeros(N) if y_true is None else y_true]))
                    trial_s, save_s = t1 - t0, time.perf_counter() - t1
                # 2-3. publish, then what arrived (from the checkpoint when replaying)
                if direct:
                    wanted, lost_by_pattern = [int(i) for i in in_idx], []
                else:
                    ev = net.draw(k)
                    active = net.link_weights(ev["graph"]) > 0
                    pattern_lost = ev["link_fail"] | ev["dropped"][cols] | ev["dropped"][j]
                    wanted = [int(cols[l]) for l in mine if active[l] and not pattern_lost[l]]
                    lost_by_pattern = [int(cols[l]) for l in mine if active[l] and pattern_lost[l]]
                if led.replaying and not direct:
                    rec = led.read((len(view.senders) + 1, self._width))
                    link.keep(k, y)
                    got = {i: rec[self._slot[i], :N] for i in view.senders if rec[-1, self._slot[i]] == 1.0}
                    neighbour_stopped = rec[-1, len(view.senders)] == 1.0
                    waited = 0.0
                else:
                    if led.replaying:    # direct: what arrived is asked of the neighbours again (they serve it)
                        link.keep(k, y)
                    else:
                        link.publish(k, y)
                    link.drop_at_reception(k, lost_by_pattern)
                    start = time.monotonic()
                    limit = self.timeout if self.deadline is None else self.deadline
                    got, stops = link.collect(k, wanted, start + limit)
                    waited = time.monotonic() - start
                    absent = [i for i in wanted if i not in got and i not in stops]
                    if absent and self.deadline is None:
                        raise MasilcError(f"agent {j + 1}: no message from agent(s) "
                                          + ", ".join(str(i + 1) for i in absent)
                                          + f" for iteration {k} within {self.timeout:g} s")
                    neighbour_stopped = bool(stops)
                    if not direct:   # losses and deadlines depend on when messages came: what arrived is kept
                        rec = np.zeros((len(view.senders) + 1, self._width))
                        for i, values in got.items():
                            rec[self._slot[i], :N] = values
                            rec[-1, self._slot[i]] = 1.0
                        rec[-1, len(view.senders)] = float(neighbour_stopped)
                        t1 = time.perf_counter()
                        led.write(rec)
                        save_s += time.perf_counter() - t1
                self.waits.append(waited)
                # 4. ξ_j from what arrived
                t0 = time.perf_counter()
                if direct:   # (an in-neighbour that stopped sent nothing: its term is left out, and j stops too)
                    have = [n for n, i in enumerate(in_idx) if int(i) in got]
                    Yn = np.array([got[int(in_idx[n])] for n in have]).reshape(len(have), N)
                    xi = consensus_sum(y[None], np.zeros(len(have), dtype=np.intp), np.arange(len(have)), in_w[have],
                                       Yn, np.array([view.pinning]), own_ref)[0]
                    self.records.append({"k": k, "graph": 0, "lost": [], "held": [], "leader_lost": [], "dropped": [],
                                         "late": []})
                    record = self.records[-1]
                else:
                    Y = np.zeros((view.n_agents, N))
                    Y[j] = y
                    for i, values in got.items():
                        Y[i] = values
                    missed = np.zeros(rows.size, bool)
                    for l in mine:
                        if active[l] and not pattern_lost[l] and int(cols[l]) not in got:
                            missed[l] = True
                    xi_all, record = net.consensus(k, Y, own_ref, missed=missed, rows=[j])
                    xi = xi_all[j].copy()
                    self.records.append(_own_record(record, j, k, missed, rows, cols))
                if self.supervisor is not None:   # its measure is on the nominal ξ_j (deploy.shared)
                    self.shared.received(y, got, nominal=direct)
                inputs.append(u.copy())
                outputs.append(y)
                true.append(y_true)
                xis.append(xi)
                # 5. update
                if k == self.K:
                    self.stop_reason = "completed"
                elif neighbour_stopped:
                    self.stop_reason, self.stop_detail = "neighbour_stopped", f"an in-neighbour stopped before iteration {k}"
                elif (stop := self._shared_stop(k, u, y, xi)) is not None:
                    self.stop_reason, self.stop_detail = stop
                else:
                    with blas_threads():
                        if self.supervisor is None:
                            u_next, agent_state = law.agent_step(agent_state, k, u, y, xi)
                            stop = None
                        else:   # the supervisor takes the law's step, or takes the trial back
                            u_next, stop = self.supervisor.after_trial(k, u[None], y[None], xi[None])
                    if stop is not None:
                        self.stop_reason, self.stop_detail = stop
                    else:
                        u_next = np.asarray(u_next, dtype=float).reshape(N)
                        if j in record.get("dropped", []):
                            u_next = u.copy()     # an agent that missed the trial keeps its input
                        bad = not np.all(np.isfinite(u_next))
                        detail = None if bad else view.safeguards.input_violation(_row_as(u_next, j, view.n_agents))
                        any_bad, any_over = bad, detail is not None
                        guard = view.safeguards
                        if self.shared is not None and self.supervisor is None and (
                                view.tolerance is not None or guard.error_limit is not None
                                or guard.input_limit is not None):
                            # every agent stops at the trial where any input would not be sent, as masilc run does
                            # (a supervisor's inputs are checked by its own shared flags)
                            any_bad, any_over = self.shared.max([float(bad), float(detail is not None)])
                        if any_bad:
                            self.stop_reason = "non_finite_input"
                            if bad:
                                t = int(np.argwhere(~np.isfinite(u_next))[0][0])
                                self.stop_detail = f"the update gave input {u_next[t]} at agent {j + 1}, t = {t}"
                            else:
                                self.stop_detail = "an update gave a non-finite input at another agent"
                        elif any_over:
                            self.stop_reason = "input_limit"
                            self.stop_detail = detail or ("an input of another agent exceeds input_limit "
                                                          f"{view.safeguards.input_limit:g}")
                        if self.stop_reason == "running":
                            u = u_next
                self.compute.append(time.perf_counter() - t0)
                self.trial_time.append(trial_s)
                self.saving.append(save_s)
                self.iteration_time.append(time.perf_counter() - began)
                self.iteration_cpu.append(time.process_time() - began_cpu)
                self.shared_time.append(0.0 if self.shared is None else self.shared.seconds - shared_before)
                if self.stop_reason != "running":
                    if self.stop_reason != "completed":
                        link.publish_stop(k)
                    break
            ckpt.close()
            facts = self._facts(link, ident, len(ident_outputs), len(inputs))
            if self.commission is not None:
                self.commission.finish()
                facts["commissioning"] = self.commission.counts()
            self._write_results(facts, np.array(ident_outputs).reshape(-1, N), inputs, outputs, true, xis)
            # an agent restarted after its last iteration may have missed its out-neighbours' "done"
            # for good (they left): it serves its messages for a while, not for the whole timeout
            linger = self.timeout if led.index > led.saved else min(self.timeout, AFTER_THE_END)
            late = link.finish(time.monotonic() + linger)
            if late:
                facts["unfinished_receivers"] = late
            return facts
        except MasilcError as exc:   # the others would wait for this agent until their timeout: tell them
            if link is not None:
                # it stays a while to answer those that ask again (one that was not listening yet when it spoke)
                link.publish_failure(exc.why if isinstance(exc, RunStopped) else f"agent {j + 1}: {exc}",
                                     linger=min(self.timeout, FAIL_LINGER))
            raise
        finally:
            ckpt.close()
            if self.commission is not None:
                self.commission.close()
            if link is not None:
                link.close()

    def _shared_stop(self, k: int, u: np.ndarray, y: np.ndarray, xi: np.ndarray):
        """``(reason, detail)`` when ``tolerance`` or ``error_limit`` stops every agent after this trial, else None.

        With the supervisor, max|e| is the one it shares with the trial's other numbers
        (:meth:`~masilc.running.supervision.Supervisor.measure`: no max-consensus of its own)."""
        view = self.view
        if view.tolerance is None and view.safeguards.error_limit is None:
            return None
        if self.supervisor is not None:
            with blas_threads():
                emax = self.supervisor.measure(k, u[None], y[None], xi[None]).error
        else:
            emax = self._error_max(y)
        if view.tolerance is not None and emax <= view.tolerance:
            return "tolerance", ""
        if detail := view.safeguards.error_violation(emax):
            return "error_limit", detail
        return None

    def _error_max(self, y: np.ndarray) -> float:
        """max_j max_t |y_d(t) − y_j(t)| over all agents, exactly as the centralised run computes it.

        Without the supervisor (which shares max|e| itself, every agent holding
        y_d) y_d is only at the pinned agents.
        A max-consensus of the per-sample extremes of the outputs, max_j
        y_j(t) and max_j (−y_j(t)) (2N numbers), gives each pinned agent
        max_j max_t |y_d(t) − y_j(t)| = max_t max(y_d(t) − min_j y_j(t),
        max_j y_j(t) − y_d(t)): rounding is monotonic, so this is the largest
        of the rounded |y_d − y_j|.  Every pinned agent forms the same number,
        so a second max-consensus (of the pinned agents' number; the others
        give −1) gives it to everyone once each has heard from its nearest
        pinned agent (``leader_rounds``, at most D).
        """
        view = self.view
        ext = self.shared.max(np.concatenate([y, -y]))
        N = y.shape[0]
        top, bottom = np.array(ext[:N]), -np.array(ext[N:])
        mine = -1.0          # below any max |e|; finite (a message carries finite numbers only)
        if view.reference is not None:
            ref = view.reference
            mine = float(np.max(np.maximum(ref - bottom, top - ref)))
        return self.shared.max([mine], rounds=view.leader_rounds)[0]

    def _facts(self, link, ident, ident_trials: int, iterations: int) -> dict:
        base_from_ident = isinstance(self.view.design, NStepDesign)
        learning = iterations - (1 if base_from_ident else 0)
        return {"run_id": self.run_id, "agent": self.view.index, "fingerprint": self.fingerprint,
                "stop_reason": self.stop_reason, "stop_detail": self.stop_detail,
                "iterations": iterations - 1, "identification_trials": ident_trials, "learning_trials": learning,
                "plant_trials": self.plant.trials, "resumed_from_record": self.resumed_from,
                "messages": link.counts(), "wait_seconds": self.waits, "compute_seconds": self.compute,
                "trial_seconds": self.trial_time, "checkpoint_seconds": self.saving,
                "iteration_seconds": self.iteration_time, "iteration_cpu_seconds": self.iteration_cpu,
                "shared_seconds": self.shared_time,
                "network_records": self.records, "simulated": bool(self.plant.simulated), "reference_held": self.view.reference is not None,
                "supervision": None if self.supervisor is None else self.supervisor.record(),
                "shared": None if self.shared is None else {
                    "sharing": self.shared.sharing, "rounds": self.shared.rounds,
                    "max_consensus_calls": self.shared.calls,
                    "exchanges": self.shared.exchanges, "outputs_fetched": self.shared.fetched,
                    "wait_seconds_total": float(sum(self.shared.waits))}}

    def _write_results(self, facts, ident_outputs, inputs, outputs, true, xis) -> None:
        arrays = {"identification_outputs": ident_outputs, "inputs": np.array(inputs), "outputs": np.array(outputs),
                  "consensus": np.array(xis)}
        if all(t is not None for t in true):
            arrays["true_outputs"] = np.array(true)

        def write_npz(fh):
            np.savez(fh, **arrays)

        atomic_write(self.out / RESULT_NPZ, write_npz)
        text = json.dumps(facts, indent=1, allow_nan=False)
        atomic_write(self.out / RESULT_JSON, lambda fh: fh.write(text + "\n"), binary=False)


def _row_as(u_j: np.ndarray, j: int, M: int) -> np.ndarray:
    """u_j as row j of an (M, N) array of zeros, so that a safeguard message names agent j + 1."""
    out = np.zeros((M, u_j.shape[0]))
    out[j] = u_j
    return out


def _own_record(record: dict, j: int, k: int, missed: np.ndarray, rows, cols) -> dict:
    """The part of a network record about receiver j, with the links that missed the deadline."""
    own = {"k": k, "graph": record.get("graph", 0),
           "lost": [l for l in record.get("lost", []) if l[0] == j],
           "held": [l for l in record.get("held", []) if l[0] == j],
           "leader_lost": [a for a in record.get("leader_lost", []) if a == j],
           "dropped": [a for a in record.get("dropped", []) if a == j],
           "late": [[j, int(cols[l])] for l in np.flatnonzero(missed)]}
    return own
