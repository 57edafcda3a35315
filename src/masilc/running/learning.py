"""The learning phase of a campaign: one law step per measured trial.

:class:`LearningLoop` holds what learning is made of once the model is
identified: the law and its state, the supervisor
(:mod:`masilc.running.supervision`), the convergence analysis, the
network each agent receives through, the safeguards and the store of the
iterations (:mod:`masilc.running.store`).  :meth:`LearningLoop.step` is
the one per-trial step: from the measured trial (u_k, y_k) it computes
ξ_k = P e_k (eq. 3.18, or what the network delivers), files the
iteration, decides whether the run stops (completed, tolerance, error
limit), and otherwise takes the law's update u_{k+1} (eq. 3.14 for the
paper's law), through the supervisor when one watches, and checks it
(finite, within the input limit) before it is proposed.
"""

from __future__ import annotations

import numpy as np

from masilc._threads import blas_threads
from masilc.analysis.convergence import analyze
from masilc.errors import MasilcError
from masilc.identification.model import method_of
from masilc.laws.reciprocal import consensus_error
from masilc.problem import ILCProblem, Safeguards
from masilc.running.history import History
from masilc.running.options import RunOptions
from masilc.running.store import SignalStore
from masilc.running.supervision import Supervision, Supervisor

__all__ = ["LearningLoop", "check_network"]


def check_network(network, problem: ILCProblem):
    """A network object (``consensus(k, outputs, reference)``) for ``problem``, or None for ξ = P e."""
    if network is None:
        return None
    if not callable(getattr(network, "consensus", None)):
        raise MasilcError(f"network: expected an object with consensus(k, outputs, reference), got {type(network).__name__}")
    M = getattr(network, "n_agents", problem.n_agents)
    if M != problem.n_agents:
        raise MasilcError(f"network: has {M} agents, the problem has {problem.n_agents}")
    return network


class LearningLoop:
    """Learning iterations k = 0..K of ``law`` on ``problem``.

    Parameters
    ----------
    problem : ILCProblem
    law : Law
    options : RunOptions
        K (``iterations``), ``tolerance``, ``analysis``, ``keep`` and ``stream``.
    guard : Safeguards
    supervision : Supervision
    network : object or None
        Checked by :func:`check_network`; None: ξ = P e exactly.
    """

    def __init__(self, problem: ILCProblem, law, options: RunOptions, guard: Safeguards,
                 supervision: Supervision, network):
        self.problem = problem
        self.law = law
        self.iterations = options.iterations
        self.tolerance = options.tolerance
        self.analysis_enabled = options.analysis
        self.guard = guard
        self.supervision = supervision
        self.network = network
        self.network_log: list[dict | None] = []
        keep, stream = options.keep, options.stream
        self.store = SignalStore(problem.reference, problem.n_agents, self.iterations,
                                 keep="none" if stream is not None and keep == "all" else keep, stream=stream)
        self.supervisor: Supervisor | None = None
        self.state = None
        self.analysis = None
        self.law_choice = None
        #: The input proposed for the next trial (None while there is none).
        self.next: np.ndarray | None = None
        self.last_error_max: np.ndarray | None = None
        self.stop_reason: str | None = None
        self.stop_detail = ""

    @property
    def iteration(self) -> int:
        """Index k of the last measured iteration (-1 before iteration 0)."""
        return self.store.count - 1

    def begin(self, model, design) -> None:
        """Start learning from the identified ``model``: the law's state, the supervisor and the analysis.

        The next trial is iteration 0, with the base input u0.
        """
        with blas_threads():   # one BLAS cap for the law's construction and the analysis
            self._begin(model, design)
        self.next = self.problem.u0

    def _begin(self, model, design) -> None:
        self.state = self.law.init(self.problem, model, safeguards=self.guard)
        if self.supervision.enabled:
            self.supervisor = Supervisor(self.supervision, self.problem, model, self.law, self.state,
                                         self.guard, design=design, iterations=self.iterations)
        lifted = model.lifted
        operator = None   # built only for the analysis: it may be an (M, N, N) copy of the law's K_j
        if self.analysis_enabled and lifted is not None and hasattr(self.law, "analysis_operator"):
            operator = self.law.analysis_operator(self.state, 0)
        chosen = getattr(self.state, "recommendation", None)  # the law auto: what it chose and why
        self.law_choice = None if chosen is None else {"law": self.state.law.to_dict(), "reason": chosen.reason,
                                                       "notes": list(chosen.notes)}
        if self.analysis_enabled and lifted is not None and operator is not None:
            self.analysis = analyze(self.problem.topology, lifted, operator, warn=True)

    def step(self, u: np.ndarray, y: np.ndarray) -> None:
        """One step of the loop after iteration k was measured: inputs ``u`` and outputs ``y``, ``(M, N)``.

        Sets :attr:`next` (the input of iteration k+1), or :attr:`stop_reason`
        and :attr:`stop_detail`.
        """
        with blas_threads():   # the law's update and the history's norms, between two plant trials
            self._step(u, y)

    def _step(self, u: np.ndarray, y: np.ndarray) -> None:
        emax = np.abs(self.problem.reference[None, :] - y).max(axis=1)
        self.last_error_max = emax
        k = self.store.count
        if self.network is None:
            xi, faults = consensus_error(y, self.problem.reference, self.problem.topology), None
        else:  # what each agent received (system/network.py)
            xi, faults = self.network.consensus(k, y, self.problem.reference)
            self.network_log.append(faults)
        self.store.append(u, y, xi)
        self.next = None
        if k == self.iterations:
            self.stop_reason = "completed"
        elif self.tolerance is not None and emax.max() <= self.tolerance:
            self.stop_reason = "tolerance"
        elif detail := self.guard.error_violation(float(emax.max())):
            self.stop_reason, self.stop_detail = "error_limit", detail
        else:
            if self.supervisor is None:
                u_next, self.state = self.law.step(self.state, k, u, y, xi)
            else:   # the supervisor takes the law's step, or takes the trial back (running/supervision/)
                u_next, stop = self.supervisor.after_trial(k, u, y, xi)
                self.state = self.supervisor.user_state
                if stop is not None:
                    self.stop_reason, self.stop_detail = stop
                    return
            if faults and faults.get("dropped"):  # an agent that missed the trial keeps its input
                u_next = np.array(u_next, dtype=float)
                u_next[faults["dropped"]] = u[faults["dropped"]]
            if not np.all(np.isfinite(u_next)):   # never sent, with or without input_limit
                j, t = np.argwhere(~np.isfinite(np.asarray(u_next, dtype=float)))[0]
                self.stop_reason = "non_finite_input"
                self.stop_detail = f"the update gave input {u_next[j, t]} at agent {j + 1}, t = {t}"
            elif detail := self.guard.input_violation(u_next):
                self.stop_reason, self.stop_detail = "input_limit", detail
            else:
                self.next = u_next

    def choice(self) -> dict | None:
        """What law "auto" chose and why; after its validation trial, the choice it then made and the decision."""
        choice = self.law_choice
        decisions = getattr(self.state, "decisions", ())
        if choice is None or not decisions:
            return choice
        rec = self.state.recommendation
        return {"law": self.state.law.to_dict(), "reason": rec.reason, "notes": list(rec.notes),
                "decisions": list(decisions), "first": {k: choice[k] for k in ("law", "reason")},
                "model_error": None if rec.model_error is None else rec.model_error.to_dict()}

    def history(self, model, *, learning_trials: int, failures: list[dict], metadata: dict,
                true_outputs: np.ndarray | None = None) -> History:
        """The :class:`History` of the iterations so far (see :meth:`Campaign.history`)."""
        delta = model.delta
        meta = {"law": getattr(self.law, "name", type(self.law).__name__),
                "law_params": self.law.to_dict() if hasattr(self.law, "to_dict") else None,
                "law_choice": self.choice(),
                "identification_method": method_of(model),
                "delta_max": None if delta is None else float(np.max(delta)), "repeats": model.repeats,
                "iterations_requested": self.iterations, "tolerance": self.tolerance,
                "safeguards": self.guard.to_dict(), "stop_reason": self.stop_reason or "running",
                "stop_detail": self.stop_detail}
        meta["keep"] = self.store.keep
        meta["supervision"] = (self.supervisor.record() if self.supervisor is not None
                               else {"enabled": self.supervision.enabled})
        if failures:
            meta["failed_attempts"] = list(failures)
        if self.network is not None:
            meta["network"] = self.network.to_dict() if hasattr(self.network, "to_dict") else type(self.network).__name__
            meta["network_faults"] = list(self.network_log)
        meta.update(metadata)
        store = self.store
        if true_outputs is not None:
            for y in np.asarray(true_outputs, dtype=float)[store.true_count:]:
                store.append_true(y)
        kept = store.kept_iterations()
        all_kept = store.keep == "all"
        hist = History(reference=self.problem.reference, inputs=store.signals("inputs"),
                       outputs=store.signals("outputs"), true_outputs=store.signals("true_outputs"),
                       consensus=store.signals("consensus"), identification=model,
                       analysis=self.analysis, learning_trials=learning_trials, metadata=meta,
                       summary=store.summary(), kept=None if all_kept else kept)
        if store.stream is not None:
            hist.save(store.stream / "history.npz")
            store.close()
            hist = History.load(store.stream)
        return hist
