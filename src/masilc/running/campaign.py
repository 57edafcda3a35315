"""A run driven one trial at a time, checkpointed after every trial.

:class:`Campaign` is the state machine behind :func:`masilc.run`: it plans
the identification experiments, takes measured outputs as they come,
identifies the IOCPs, and then proposes each learning input in turn.  A
hardware loop asks :meth:`Campaign.next_input`, applies it, and hands the
measurement to :meth:`Campaign.record`; with a checkpoint folder, every
record is saved atomically and :meth:`Campaign.resume` carries on after a
crash with exactly the numbers an uninterrupted run would have given.

Examples
--------
>>> import numpy as np
>>> from masilc import ILCProblem, LTVAgent, MultiAgentSystem, RunOptions, Topology
>>> plant = MultiAgentSystem([LTVAgent([[0.3]], [1.0], [1.0])] * 2, horizon=5)
>>> problem = ILCProblem(np.ones(5), Topology([[0.0, 0.0], [-0.5, 0.5]], [0.8, 0.0]), u0=0.0)
>>> camp = Campaign(problem, options=RunOptions(iterations=10))
>>> while not camp.done:
...     u = camp.next_input()               # send u to the agents ...
...     camp.record(plant.run_trials(u[None])[0])   # ... and record what they measured
>>> camp.history().iterations, camp.trials
(10, 16)
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from masilc._threads import blas_threads
from masilc._validation import refuse_lossy_outputs, check_shape, per_agent_time, positive_int
from masilc.analysis.convergence import analyze
from masilc.errors import MasilcError
from masilc.running.history import History
from masilc.identification.design import NStepDesign, design_from_dict
from masilc.identification.model import IdentificationResult, method_of
from masilc.identification.nstep import IdentificationAccumulator
from masilc.identification.session import stalled_error
from masilc.identification.spec import IdentificationSpec
from masilc.laws.adaptive import refined_law
from masilc.laws.base import law_class, law_from_dict
from masilc.laws.reciprocal import ReciprocalIOCPLaw, consensus_error
from masilc.problem import ILCProblem, Safeguards
from masilc.running.arguments import check_law, identification_spec, run_options
from masilc.running.options import RunOptions
from masilc.running.checkpoint import CheckpointFolder
from masilc.running import failures as _failures
from masilc.running.store import SignalStore
from masilc.running.supervision import Supervisor, as_supervision
from masilc.system.topology import Topology

__all__ = ["Campaign"]



class Campaign:
    """Identification, then learning, one recorded trial at a time.

    Parameters
    ----------
    problem : ILCProblem
    law : Law, optional
        A learning law of :mod:`masilc.laws` (the protocol of
        :mod:`masilc.laws.base`); :class:`ReciprocalIOCPLaw` by default.
        The campaign computes ξ_k = P e_k (eq. 3.18) from each measured
        trial and hands it to ``law.step``.
    identification : IdentificationSpec or IdentificationResult, optional
        How to identify (:class:`~masilc.identification.spec.IdentificationSpec`;
        the paper's N-step design with δ = 1, Q = 1 by default), run trial by
        trial; or an identification to reuse (then iteration 0 costs a trial).
    options : RunOptions, optional
        Iterations K, tolerance, analysis, metadata, keep, stream, retries
        (:class:`~masilc.running.options.RunOptions`).
    safeguards : Safeguards, optional
    network : optional
        What each agent receives: an object with ``consensus(k, outputs,
        reference) -> (xi, record)`` (:mod:`masilc.system.network`); by
        default ξ = P e.  An agent the record lists as ``dropped`` keeps its
        input; the records go to the history's metadata (``network_faults``).
    supervision : Supervision, dict or bool, optional
        The supervisor of every learning step (:mod:`masilc.running.supervision`):
        on with its defaults when None or True, off with False or
        ``Supervision(enabled=False)``.  Its decisions go to the history's
        metadata (``supervision``).
    checkpoint : path, optional
        A new (or empty) folder; the campaign is saved there after every
        recorded trial (needs a registered law, rebuilt from its ``to_dict``
        on resume, and no reused identification).
    """

    def __init__(self, problem, *, law=None, identification: IdentificationSpec | IdentificationResult | None = None,
                 options: RunOptions | None = None, safeguards: Safeguards | None = None, network=None,
                 supervision=None, checkpoint=None):
        if not isinstance(problem, ILCProblem):
            raise MasilcError(f"problem: expected an ILCProblem, got {type(problem).__name__}")
        check_law(law)
        spec = identification_spec(identification)
        self.options = opts = run_options(options)
        self.problem = problem
        self.law = refined_law(law, spec)
        self.iterations = opts.iterations
        self.tolerance = opts.tolerance
        self.guard = Safeguards() if safeguards is None else safeguards
        if not isinstance(self.guard, Safeguards):
            raise MasilcError(f"safeguards: expected a Safeguards, got {type(self.guard).__name__}")
        self.analysis_enabled = opts.analysis
        self.supervision = as_supervision(supervision)
        self._supervisor: Supervisor | None = None
        self.metadata = dict(opts.metadata)
        self.checkpoint = None if checkpoint is None else Path(checkpoint)
        if hasattr(self.law, "check_updates"):
            self.law.check_updates(self.iterations)
        if self.checkpoint is not None:
            if spec is None:
                raise MasilcError("checkpoint: needs an identification run by this campaign")
            if not _rebuildable(self.law):
                raise MasilcError("checkpoint: needs the default law or a registered one that rebuilds from its "
                                  f"parameters; {getattr(self.law, 'name', type(self.law).__name__)!r} does not")
        self._saved = 0  # recorded trials already in the checkpoint folder
        self._ckpt: CheckpointFolder | None = None
        M, N = problem.n_agents, problem.horizon
        self._design = None
        self._session = None
        self._ident_count = 0
        self._unsaved: list[np.ndarray] = []   # recorded trials not yet in the checkpoint folder
        self._true_gap = False   # resumed without the noise-free outputs of the iterations replayed
        self.identification = identification if spec is None else None
        self.analysis = None
        self._state = None
        keep, stream = opts.keep, opts.stream
        self._store = SignalStore(problem.reference, M, self.iterations, keep="none" if stream is not None and keep == "all" else keep,
                                  stream=stream)
        self._last: tuple[np.ndarray, np.ndarray] | None = None   # (u_k, y_k) of the last iteration
        self._next: np.ndarray | None = None
        self.stop_reason: str | None = None
        self.stop_detail = ""
        self.learning_trials = 0
        self.last_error_max: np.ndarray | None = None
        self.failures: list[dict] = []  # failed trial attempts (running/failures.py)
        self.network = _check_network(network, problem)
        self._network_log: list[dict | None] = []
        if spec is not None:
            self._design = spec.design
            needs = getattr(self.law, "needs", "iocp")
            if self._design.method == "none" and needs != "none":
                raise MasilcError(f"law {getattr(self.law, 'name', type(self.law).__name__)!r} needs the "
                                  f"identified {needs}, but identification method 'none' identifies nothing")
            if isinstance(self._design, NStepDesign):
                # keep the lifted matrices only when the law or the analysis uses them
                # (the supervisor predicts each step's effect with them too)
                watched = self.analysis_enabled or self.supervision.enabled
                kept = "full" if needs == "lifted" else (spec.lifted if watched else "none")
                self._session = self._design.session(problem.u0, lifted=kept, memory=spec.memory)
            else:
                self._session = self._design.session(problem.u0)
            violation = self.guard.input_violation(self._session.envelope())
            if violation:
                raise MasilcError(f"identification: u0 + delta would send {violation}; lower delta or u0")
            if self.checkpoint is not None:
                self._ckpt = CheckpointFolder.create(self.checkpoint, *self._setup())
            if self._session.done:  # a design without trials (method "none")
                self.identification = self._session.result()
                self._begin_learning()
                self._next = problem.u0
        else:
            check_shape(identification.iocp, (M, N), "identification.iocp")
            violation = self.guard.input_violation(problem.u0)
            if violation:
                raise MasilcError(f"u0: would send {violation}")
            self._begin_learning()
            self._next = problem.u0

    # -- where the campaign stands -------------------------------------
    @property
    def phase(self) -> str:
        """"identification", "learning" or "done"."""
        if self.identification is None:
            return "identification"
        return "done" if self.stop_reason is not None else "learning"

    @property
    def done(self) -> bool:
        return self.phase == "done"

    @property
    def trials(self) -> int:
        """Plant trials recorded so far."""
        return self._ident_count + self.learning_trials

    def pending_inputs(self, max_trials: int | None = None) -> np.ndarray:
        """Inputs still to apply now, ``(B, M, N)``: the rest of the identification
        experiments (at most ``max_trials`` of them), the next learning trial, or
        none when done."""
        M, N = self.problem.n_agents, self.problem.horizon
        if self.phase == "identification":
            if self._session.pending_count() == 0:   # neither done nor planning: a loop without end
                raise stalled_error(self._design.method)
            if max_trials is not None and isinstance(self._session, IdentificationAccumulator):
                return self._session.pending(max_trials)
            return self._session.pending()
        if self.phase == "learning":
            return self._next[None].copy()
        return np.empty((0, M, N))

    def _pending_count(self) -> int:
        if self.phase == "identification":
            return self._session.pending_count()
        return int(self.phase == "learning")

    def next_input(self) -> np.ndarray:
        """The input ``(M, N)`` of the next trial."""
        if self.done:
            raise MasilcError(f"campaign is done ({self.stop_reason}); no further trials")
        if self.phase == "identification":
            return self._session.next_input()
        return self._next.copy()

    # -- feeding measurements ------------------------------------------
    def record(self, outputs, *, applied=None) -> None:
        """Record the measured outputs of the next trial ``(M, N)``, or of several
        pending trials at once ``(B, M, N)``; then checkpoint.

        ``applied`` (same shape) are the inputs the plant really applied when
        it reports them (a saturated actuator): the law then learns from them.
        Outputs with a non-finite value raise
        :class:`~masilc.system.attempts.TrialFailedError` naming the trial and
        the agent; the trials before it are kept, the failed attempt is
        recorded (in the checkpoint folder too) and the same trial may be
        recorded again.
        """
        saved = self.trials
        try:
            self._record(outputs, applied)
        except _failures.TrialFailedError:
            if self._ckpt is not None:  # the campaign goes on: keep what was measured, keep the folder
                self._write_trials()
            raise
        except BaseException:
            # outputs that reveal a violated assumption are kept; the campaign cannot go on
            if self._ckpt is not None and self.trials > saved:
                self._write_trials()
                self._ckpt.close()
            raise
        if self._ckpt is not None:
            self._write_trials()

    def _record(self, outputs, applied=None) -> None:
        M, N = self.problem.n_agents, self.problem.horizon
        refuse_lossy_outputs(outputs, (M, N), first_trial=self.trials, what="outputs")
        Y = np.asarray(outputs, dtype=float)
        if Y.ndim == 2:
            Y = Y[None]
        U = None if applied is None else np.asarray(applied, dtype=float).reshape(Y.shape)
        pending = self._pending_count()
        if self.done:
            raise MasilcError(f"campaign is done ({self.stop_reason}); nothing more to record")
        if Y.ndim != 3 or Y.shape[1:] != (M, N) or not 1 <= Y.shape[0] <= pending:
            raise MasilcError(f"outputs: expected shape ({M}, {N}) or (B <= {pending}, {M}, {N}), got {np.shape(outputs)}")
        good, failure, failed = _failures.check_batch(Y, self.trials, (M, N), self._attempts)
        if failure is not None:
            if good:
                self._record(Y[:good], None if U is None else U[:good])
            self._note_failure(failure, failed.outputs)
            raise _failures.trial_error(failure, self.phase, self.iteration + 1, completed=Y[:good], index=good)
        if U is not None:
            U = self._check_applied(U)
        if self.phase == "identification":
            self._ident_count += Y.shape[0]
            if self._ckpt is not None:
                self._unsaved.extend(Y)
            self._session.record(Y)
            if self._session.done:
                self.identification = self._session.result()
                self._begin_learning()
                self._push(self.problem.u0, self.identification.base_outputs[0])
            return
        for b, y in enumerate(Y):
            if self._ckpt is not None:
                self._unsaved.append(y)
            self.learning_trials += 1
            self._push(self._next if U is None else U[b], y)

    def _push(self, u: np.ndarray, y: np.ndarray) -> None:
        self._last = (u, y)
        self._advance()

    def record_noise_free(self, outputs) -> None:
        """Record the noise-free outputs ``(B, M, N)`` of the next B learning iterations
        that have none yet (a simulator knows them: :func:`masilc.run` passes them).

        They are checkpointed with the trials, so a resumed campaign keeps
        them.  A campaign resumed from a folder without them (written before
        they were kept) refuses further ones: they would be filed under the
        wrong iterations.
        """
        Y = np.asarray(outputs, dtype=float)
        Y = Y[None] if Y.ndim == 2 else Y
        M, N = self.problem.n_agents, self.problem.horizon
        if Y.ndim != 3 or Y.shape[1:] != (M, N):
            raise MasilcError(f"noise-free outputs: expected shape ({M}, {N}) or (B, {M}, {N}), got {np.shape(outputs)}")
        if self._true_gap:
            raise MasilcError("noise-free outputs: this campaign was resumed from a checkpoint that holds none for "
                              f"iterations 0..{self._store.count - 1}; later ones cannot be filed under their iterations")
        for y in Y:
            index = self._store.true_count
            self._store.append_true(y)
            if self._ckpt is not None:
                self._ckpt.write_noise_free(index, y)

    # -- failed trials and applied inputs (running/failures.py) ---------
    def _attempts(self, trial: int) -> int:
        return sum(1 for r in self.failures if r["trial"] == trial)

    def _note_failure(self, record: dict, outputs=None) -> None:
        self.failures.append(record)
        if self._ckpt is not None:
            _failures.write_failure(self._ckpt.folder, record, outputs)

    def _check_applied(self, U: np.ndarray) -> np.ndarray:
        """Applied inputs of the trials being recorded; identification inputs must be applied as planned."""
        if self.phase == "identification":
            first = self._ident_count
            planned = self.pending_inputs()[:U.shape[0]]
            if not np.array_equal(U, planned):
                b, j = np.argwhere(np.any(U != planned, axis=2))[0]
                raise MasilcError(f"identification trial {first + b}: agent {j + 1}'s input was not applied as planned "
                                  "(saturated?); identification needs u0 + delta within the actuator limits")
        elif self._ckpt is not None and not np.array_equal(U, self._next[None]):
            raise MasilcError("applied inputs differ from the commanded ones (saturation); a checkpointed "
                              "campaign replays only outputs, so it cannot learn from them: run without a checkpoint")
        return U

    def drive(self, plant, *, retries: int | None = None, callback=None) -> None:
        """Run the campaign to the end on ``plant``, one :meth:`run_batch` of pending trials at a time.

        ``callback(k, error_max)`` is called after every recorded batch.
        """
        while not self.done:
            self.run_batch(plant, self.pending_inputs(), retries=retries)
            if callback is not None:
                callback(self.iteration, self.last_error_max)

    def run_batch(self, plant, inputs, *, retries: int | None = None) -> None:
        """Run the pending trials ``inputs`` ``(B, M, N)`` (the head of :meth:`pending_inputs`) on
        ``plant`` and record them, retrying failed trials.

        Parameters
        ----------
        plant : Plant
            A plant that reports its applied inputs (``applied_inputs``) has
            the law learn from them.
        inputs : ndarray, shape (B, M, N)
        retries : int, optional
            Further attempts (default: the options' ``retries``) at a trial whose outputs are non-finite, or
            whose batch raised (a :class:`~masilc.system.plant.TrialFunctionPlant`
            also retries by itself with its own ``retries``).

        Raises
        ------
        TrialFailedError
            When a trial has failed ``retries + 1`` times.  Everything
            measured before it is recorded (and checkpointed), every failed
            attempt is in :attr:`failures` and the checkpoint folder, and the
            campaign can carry on (or :meth:`resume` it) once the cause is fixed.
        """
        from masilc.system.attempts import AttemptFailed, TrialFailedError, describe_exception, failure_record
        from masilc.system.faults import applied_inputs
        from masilc.system.plant import TrialFunctionPlant

        retries = self.options.retries if retries is None else positive_int(retries, "retries", minimum=0)
        inputs = np.asarray(inputs, dtype=float)
        target = self.trials + inputs.shape[0]
        while self.trials < target and not self.done:
            U = inputs[inputs.shape[0] - (target - self.trials):]
            first = self.trials
            own = isinstance(plant, TrialFunctionPlant)   # keeps its own failed attempts
            seen, base = (len(plant.failures), plant.trials_run) if own else (0, 0)
            try:
                Y = plant.run_trials(U)
            except TrialFailedError as exc:   # a plant that retried by itself, up to its own limit
                if len(exc.completed):
                    self.record(exc.completed, applied=applied_inputs(plant, U[:len(exc.completed)]))
                self._adopt_failures(plant, seen, base, first, own)
                if not self.failures or self.failures[-1]["trial"] != first + exc.index:
                    self._note_failure(failure_record(first + exc.index, self._attempts(first + exc.index) + 1,
                                                      AttemptFailed("raised", str(exc))))
                record = self.failures[-1]
                if self._attempts(record["trial"]) <= retries:
                    continue
                raise _failures.trial_error(record, self.phase, self.iteration + 1, completed=exc.completed,
                                            index=exc.index, hint=self._hint()) from None
            except (KeyboardInterrupt, SystemExit):
                raise
            except Exception as exc:          # any other plant: the batch failed, count it on its first trial
                self._note_failure(failure_record(first, self._attempts(first) + 1, AttemptFailed("raised", describe_exception(exc))))
                if self._attempts(first) <= retries:
                    continue
                raise _failures.trial_error(self.failures[-1], self.phase, self.iteration + 1,
                                            completed=np.empty((0, *U.shape[1:])), index=0, hint=self._hint()) from exc
            self._adopt_failures(plant, seen, base, first, own)
            if np.shape(Y) != U.shape:
                raise MasilcError(f"plant outputs: expected shape {U.shape}, got {np.shape(Y)}")
            try:
                self.record(Y, applied=applied_inputs(plant, U))
            except TrialFailedError as exc:
                if self._attempts(exc.trial) <= retries:
                    continue
                raise TrialFailedError(str(exc) + self._hint(), trial=exc.trial, index=exc.index,
                                       completed=exc.completed, failures=exc.failures) from None

    def _adopt_failures(self, plant, seen: int, base: int, first: int, own: bool) -> None:
        """Failed attempts a TrialFunctionPlant kept itself, renumbered as campaign trials."""
        if not own:
            return
        kept = plant.failed_outputs
        for rec in plant.failures[seen:]:
            self._note_failure(dict(rec, trial=first + rec["trial"] - base), kept.get((rec["trial"], rec["attempt"])))

    def _hint(self) -> str:
        if self._ckpt is not None:
            return f"; what was measured is in {self._ckpt.folder}: fix the cause, then Campaign.resume it"
        return ""

    def _begin_learning(self) -> None:
        with blas_threads():   # one BLAS cap for the law's construction and the analysis
            self._build_law()

    def _build_law(self) -> None:
        self._state = self.law.init(self.problem, self.identification, safeguards=self.guard)
        if self.supervision.enabled:
            self._supervisor = Supervisor(self.supervision, self.problem, self.identification, self.law, self._state,
                                          self.guard, design=self._design, iterations=self.iterations)
        lifted = self.identification.lifted
        operator = None   # built only for the analysis: it may be an (M, N, N) copy of the law's K_j
        if self.analysis_enabled and lifted is not None and hasattr(self.law, "analysis_operator"):
            operator = self.law.analysis_operator(self._state, 0)
        chosen = getattr(self._state, "recommendation", None)  # the law auto: what it chose and why
        self.law_choice = None if chosen is None else {"law": self._state.law.to_dict(), "reason": chosen.reason,
                                                       "notes": list(chosen.notes)}
        if self.analysis_enabled and lifted is not None and operator is not None:
            self.analysis = analyze(self.problem.topology, lifted, operator, warn=True)

    def _advance(self) -> None:
        """One step of the learning loop after iteration k was measured."""
        with blas_threads():   # the law's update and the history's norms, between two plant trials
            self._learning_step()

    def _learning_step(self) -> None:
        u, y = self._last
        emax = np.abs(self.problem.reference[None, :] - y).max(axis=1)
        self.last_error_max = emax
        k = self._store.count
        if self.network is None:
            xi, faults = consensus_error(y, self.problem.reference, self.problem.topology), None
        else:  # what each agent received (system/network.py)
            xi, faults = self.network.consensus(k, y, self.problem.reference)
            self._network_log.append(faults)
        self._store.append(u, y, xi)
        self._next = None
        if k == self.iterations:
            self.stop_reason = "completed"
        elif self.tolerance is not None and emax.max() <= self.tolerance:
            self.stop_reason = "tolerance"
        elif detail := self.guard.error_violation(float(emax.max())):
            self.stop_reason, self.stop_detail = "error_limit", detail
        else:
            if self._supervisor is None:
                u_next, self._state = self.law.step(self._state, k, u, y, xi)
            else:   # the supervisor takes the law's step, or takes the trial back (running/supervision.py)
                u_next, stop = self._supervisor.after_trial(k, u, y, xi)
                self._state = self._supervisor.user_state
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
                self._next = u_next

    def _law_choice(self) -> dict | None:
        """What law "auto" chose and why; after its validation trial, the choice it then made and the decision."""
        choice = getattr(self, "law_choice", None)
        decisions = getattr(self._state, "decisions", ())
        if choice is None or not decisions:
            return choice
        rec = self._state.recommendation
        return {"law": self._state.law.to_dict(), "reason": rec.reason, "notes": list(rec.notes),
                "decisions": list(decisions), "first": {k: choice[k] for k in ("law", "reason")},
                "model_error": None if rec.model_error is None else rec.model_error.to_dict()}

    @property
    def law_state(self):
        """The learning law's current state (None before learning starts), e.g. what law "auto" chose."""
        return self._state

    # -- results ---------------------------------------------------------
    @property
    def iteration(self) -> int:
        """Index k of the last measured learning iteration (-1 during identification)."""
        return self._store.count - 1

    def history(self, true_outputs: np.ndarray | None = None) -> History:
        """The :class:`History` so far (learning must have started).

        ``true_outputs`` ``(K+1, M, N)`` are noise-free outputs of the inputs, if
        known (or recorded as the run went with :meth:`record_noise_free`).  With
        ``stream``, the folder is completed (``history.npz``, ``stream.json``) and
        the history returned is the one :meth:`History.load` reads from it.
        """
        if self.identification is None:
            raise MasilcError("history: the identification is not complete yet")
        ident = self.identification
        delta = ident.delta
        meta = {"law": getattr(self.law, "name", type(self.law).__name__),
                "law_params": self.law.to_dict() if hasattr(self.law, "to_dict") else None,
                "law_choice": self._law_choice(),
                "identification_method": method_of(ident),
                "delta_max": None if delta is None else float(np.max(delta)), "repeats": ident.repeats,
                "iterations_requested": self.iterations, "tolerance": self.tolerance,
                "safeguards": self.guard.to_dict(), "stop_reason": self.stop_reason or "running",
                "stop_detail": self.stop_detail}
        meta["keep"] = self._store.keep
        meta["supervision"] = (self._supervisor.record() if self._supervisor is not None
                               else {"enabled": self.supervision.enabled})
        if self.failures:
            meta["failed_attempts"] = list(self.failures)
        if self.network is not None:
            meta["network"] = self.network.to_dict() if hasattr(self.network, "to_dict") else type(self.network).__name__
            meta["network_faults"] = list(self._network_log)
        meta.update(self.metadata)
        store = self._store
        if true_outputs is not None:
            for y in np.asarray(true_outputs, dtype=float)[store.true_count:]:
                store.append_true(y)
        kept = store.kept_iterations()
        all_kept = store.keep == "all"
        hist = History(reference=self.problem.reference, inputs=store.signals("inputs"),
                       outputs=store.signals("outputs"), true_outputs=store.signals("true_outputs"),
                       consensus=store.signals("consensus"), identification=self.identification,
                       analysis=self.analysis, learning_trials=self.learning_trials, metadata=meta,
                       summary=store.summary(), kept=None if all_kept else kept)
        if store.stream is not None:
            hist.save(store.stream / "history.npz")
            store.close()
            hist = History.load(store.stream)
        return hist

    def inputs_so_far(self) -> np.ndarray:
        """Learning inputs u_0..u_k applied so far, ``(k+1, M, N)`` (keep policy "all" only)."""
        if self._store.keep != "all":
            raise MasilcError(f"inputs_so_far: the campaign keeps {self._store.keep!r} of its signals, not all")
        return self._store.signals("inputs")

    # -- checkpoints -----------------------------------------------------
    # A checkpoint is a folder (running/checkpoint.py): the setup, written once,
    # and one sealed file per recorded trial, so a record costs one small file
    # however long the campaign is.

    def _setup(self) -> tuple[dict, dict]:
        p = self.problem
        design = self._design.to_dict()
        meta = {"law": self.law.to_dict(), "design": design, "repeats": design.get("repeats", 1),
                "iterations": self.iterations, "tolerance": self.tolerance, "safeguards": self.guard.to_dict(),
                "analysis": self.analysis_enabled, "metadata": self.metadata,
                "supervision": self.supervision.to_dict()}
        if self.network is not None:
            meta["network"] = _network_setup(self.network)
        delta = per_agent_time(getattr(self._design, "delta", 1.0), p.n_agents, p.horizon, "delta")
        arrays = {"reference": p.reference, "laplacian": p.topology.laplacian, "pinning": p.topology.pinning,
                  "u0": p.u0, "delta": delta}
        return meta, arrays

    def _write_trials(self) -> None:
        for y in self._unsaved:
            self._ckpt.write_trial(self._saved, y)
            self._saved += 1
        self._unsaved.clear()
        if self.done:
            self._ckpt.close()

    def close(self) -> None:
        """Release the checkpoint folder (a later :meth:`resume` may then take it over)."""
        if self._ckpt is not None:
            self._ckpt.close()

    @classmethod
    def resume(cls, folder, *, checkpoint: bool = True, problem: ILCProblem | None = None) -> "Campaign":
        """Rebuild a campaign from its checkpoint folder by replaying the recorded trials.

        With ``checkpoint`` (default) it goes on saving into the same folder.
        With ``problem``, a folder that holds another problem is refused.
        """
        ckpt = CheckpointFolder.open(folder)
        try:
            meta, arrays = ckpt.meta, ckpt.arrays
            topology = Topology(arrays["laplacian"], arrays["pinning"])
            stored = ILCProblem(arrays["reference"], topology, arrays["u0"])
            if problem is not None:
                _failures.check_same_problem(ckpt.folder, stored, problem)
            problem = stored
            law = meta["law"]
            if isinstance(law, str):  # the first format stored the name of the paper's law
                law = ReciprocalIOCPLaw() if law == "reciprocal-iocp" else law_class(law)()
            else:
                law = law_from_dict(law)
            design = design_from_dict(meta.get("design", {"method": "n-step", "repeats": meta["repeats"]}),
                                      arrays["delta"])
            options = RunOptions(iterations=meta["iterations"], tolerance=meta["tolerance"],
                                 analysis=meta["analysis"], metadata=meta["metadata"])
            camp = cls(problem, law=law, identification=IdentificationSpec(design=design), options=options,
                       safeguards=Safeguards(**meta["safeguards"]), network=_network_restore(meta.get("network")),
                       supervision=meta.get("supervision", False))   # a folder from before supervision ran without
            n = ckpt.count()
            shape = (problem.n_agents, problem.horizon)
            for i in range(n):
                camp._record(ckpt.read_trial(i, shape))
            n_true = ckpt.count_noise_free()
            for i in range(min(n_true, camp._store.count)):
                camp._store.append_true(ckpt.read_noise_free(i, shape))
            camp._true_gap = n_true == 0 and camp._store.count > 0
        except (KeyError, TypeError) as exc:  # a sealed setup that lacks a setting: another version
            ckpt.close()
            raise MasilcError(f"{ckpt.folder / 'setup.masilc'}: incomplete campaign setup ({exc})") from None
        except BaseException:
            ckpt.close()
            raise
        camp._saved = n
        camp.failures = _failures.read_failures(ckpt.folder)
        if checkpoint and not camp.done:
            camp.checkpoint, camp._ckpt = ckpt.folder, ckpt
        else:
            ckpt.close()
            camp.checkpoint = ckpt.folder if checkpoint else None
        return camp


def _rebuildable(law) -> bool:
    """Whether ``law`` comes back equal from its ``to_dict`` through the registry."""
    try:
        return law_from_dict(law.to_dict()) == law
    except (AttributeError, MasilcError, TypeError):
        return False


def _check_network(network, problem):
    """A network object (``consensus(k, outputs, reference)``) for ``problem``, or None for ξ = P e."""
    if network is None:
        return None
    if not callable(getattr(network, "consensus", None)):
        raise MasilcError(f"network: expected an object with consensus(k, outputs, reference), got {type(network).__name__}")
    M = getattr(network, "n_agents", problem.n_agents)
    if M != problem.n_agents:
        raise MasilcError(f"network: has {M} agents, the problem has {problem.n_agents}")
    return network


def _network_setup(network) -> dict:
    from masilc.system.network import network_to_dict

    try:
        return network_to_dict(network)
    except MasilcError:
        raise MasilcError("checkpoint: only a FaultyNetwork can be saved with a campaign "
                          f"(got {type(network).__name__})") from None


def _network_restore(data):
    from masilc.system.network import network_from_dict

    return None if data is None else network_from_dict(data)
