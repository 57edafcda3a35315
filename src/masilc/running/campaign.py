"""A run driven one trial at a time, checkpointed after every trial.

:class:`Campaign` is the state machine behind :func:`masilc.run`, a thin
composition of three parts, each in a module of its own:

- the identification driver (:mod:`masilc.running.identifying`): the
  design's experiments, planned and recorded trial by trial;
- the learning loop (:mod:`masilc.running.learning`): once the IOCPs are
  identified, one law step per measured trial (:meth:`LearningLoop.step
  <masilc.running.learning.LearningLoop.step>`, through the supervisor);
- persistence (:mod:`masilc.running.persistence`): the checkpoint folder
  written after every record, and what resuming reads back.

The campaign itself counts the trials, checks every recorded batch
(failed attempts, :mod:`masilc.running.failures`) and retries failed
trials on a plant.  A hardware loop asks :meth:`Campaign.next_input`,
applies it, and hands the measurement to :meth:`Campaign.record`; with a
checkpoint folder, every record is saved atomically and
:meth:`Campaign.resume` carries on after a crash with exactly the numbers
an uninterrupted run would have given.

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

import time
from pathlib import Path

import numpy as np

from masilc._cputime import counting, spent
from masilc._validation import check_shape, positive_int, refuse_lossy_outputs
from masilc.errors import MasilcError
from masilc.identification.model import IdentificationResult
from masilc.identification.spec import IdentificationSpec
from masilc.laws.adaptive import refined_law
from masilc.problem import ILCProblem, Safeguards
from masilc.running import failures as _failures
from masilc.running.arguments import check_law, identification_spec, run_options
from masilc.running.checkpoint import CheckpointFolder
from masilc.running.history import History
from masilc.running.identifying import IdentificationDriver
from masilc.running.learning import LearningLoop, check_network
from masilc.running.options import RunOptions
from masilc.running.persistence import Checkpoint, campaign_setup, read_setup, rebuildable
from masilc.running.supervision import as_supervision
from masilc.system.attempts import AttemptFailed, TrialFailedError, describe_exception, failure_record
from masilc.system.faults import applied_inputs
from masilc.system.plant import TrialFunctionPlant

__all__ = ["Campaign"]


class Campaign:
    """Identification, then learning, one recorded trial at a time.

    Parameters
    ----------
    problem : ILCProblem
    law : Law, optional
        A learning law of :mod:`masilc.laws` (the protocol of
        :mod:`masilc.laws.base`); :class:`ReciprocalIOCPLaw` by default,
        wrapped for the refinement ``identification`` asks for
        (:func:`~masilc.laws.adaptive.refined_law`).  The campaign computes
        ξ_k = P e_k (eq. 3.18) from each measured trial and hands it to ``law.step``.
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

    Attributes
    ----------
    driver : IdentificationDriver or None
        The identification phase (:mod:`masilc.running.identifying`); None
        when an identification was reused.
    loop : LearningLoop
        The learning phase (:mod:`masilc.running.learning`): the law's state,
        the supervisor, the analysis and the iterations kept.
    identification : IdentifiedModel or None
        The model learning uses (None while the identification runs).
    failures : list of dict
        Failed trial attempts (:mod:`masilc.running.failures`).
    """

    def __init__(self, problem, *, law=None, identification: IdentificationSpec | IdentificationResult | None = None,
                 options: RunOptions | None = None, safeguards: Safeguards | None = None, network=None,
                 supervision=None, checkpoint=None):
        if not isinstance(problem, ILCProblem):
            raise MasilcError(f"problem: expected an ILCProblem, got {type(problem).__name__}")
        self._clock = (time.process_time(), spent("design"), spent("trials"))   # for timings()
        check_law(law)
        spec = identification_spec(identification)
        self.options = run_options(options)
        self.problem = problem
        self.law = refined_law(law, spec)
        self.guard = Safeguards() if safeguards is None else safeguards
        if not isinstance(self.guard, Safeguards):
            raise MasilcError(f"safeguards: expected a Safeguards, got {type(self.guard).__name__}")
        self.supervision = as_supervision(supervision)
        self.metadata = dict(self.options.metadata)
        self.checkpoint = None if checkpoint is None else Path(checkpoint)
        if hasattr(self.law, "check_updates"):
            self.law.check_updates(self.options.iterations)
        if self.checkpoint is not None:
            if spec is None:
                raise MasilcError("checkpoint: needs an identification run by this campaign")
            if not rebuildable(self.law):
                raise MasilcError("checkpoint: needs the default law or a registered one that rebuilds from its "
                                  f"parameters; {getattr(self.law, 'name', type(self.law).__name__)!r} does not")
        self._ckpt: Checkpoint | None = None
        self._true_gap = False   # resumed without the noise-free outputs of the iterations replayed
        self.identification = identification if spec is None else None
        self.learning_trials = 0
        self.failures: list[dict] = []  # failed trial attempts (running/failures.py)
        self.loop = LearningLoop(problem, self.law, self.options, self.guard, self.supervision,
                                 check_network(network, problem))
        self.driver: IdentificationDriver | None = None
        if spec is not None:
            # the lifted matrices are kept only when the law or the analysis uses them
            # (the supervisor predicts each step's effect with them too)
            self.driver = IdentificationDriver(spec, problem, needs=getattr(self.law, "needs", "iocp"),
                                               watched=self.options.analysis or self.supervision.enabled,
                                               guard=self.guard,
                                               law_name=getattr(self.law, "name", type(self.law).__name__))
            if self.checkpoint is not None:
                self._ckpt = Checkpoint.create(self.checkpoint, campaign_setup(
                    problem, self.law, self.driver.design, self.options, self.guard, self.supervision,
                    self.loop.network))
            if self.driver.done:  # a design without trials (method "none")
                self.identification = self.driver.result()
                self.loop.begin(self.identification, self.driver.design)
        else:
            M, N = problem.n_agents, problem.horizon
            check_shape(identification.iocp, (M, N), "identification.iocp")
            violation = self.guard.input_violation(problem.u0)
            if violation:
                raise MasilcError(f"u0: would send {violation}")
            self.loop.begin(self.identification, None)

    # -- what the parts hold -------------------------------------------
    @property
    def iterations(self) -> int:
        """K, the learning updates at most."""
        return self.options.iterations

    @property
    def tolerance(self) -> float | None:
        return self.options.tolerance

    @property
    def analysis_enabled(self) -> bool:
        return self.options.analysis

    @property
    def network(self):
        """The network each agent receives through (None: ξ = P e)."""
        return self.loop.network

    @property
    def analysis(self):
        """The convergence analysis (None before learning starts, or when off)."""
        return self.loop.analysis

    @property
    def law_choice(self) -> dict | None:
        """What law "auto" chose and why (None for other laws)."""
        return self.loop.law_choice

    @property
    def stop_reason(self) -> str | None:
        return self.loop.stop_reason

    @property
    def stop_detail(self) -> str:
        return self.loop.stop_detail

    @property
    def last_error_max(self) -> np.ndarray | None:
        """max_t |e_{j,k}(t)| per agent ``(M,)`` of the last measured iteration."""
        return self.loop.last_error_max

    @property
    def law_state(self):
        """The learning law's current state (None before learning starts), e.g. what law "auto" chose."""
        return self.loop.state

    # -- where the campaign stands -------------------------------------
    @property
    def phase(self) -> str:
        """"identification", "learning" or "done"."""
        if self.identification is None:
            return "identification"
        return "done" if self.loop.stop_reason is not None else "learning"

    @property
    def done(self) -> bool:
        return self.phase == "done"

    @property
    def trials(self) -> int:
        """Plant trials recorded so far."""
        return (0 if self.driver is None else self.driver.count) + self.learning_trials

    @property
    def iteration(self) -> int:
        """Index k of the last measured learning iteration (-1 during identification)."""
        return self.loop.iteration

    def pending_inputs(self, max_trials: int | None = None) -> np.ndarray:
        """Inputs still to apply now, ``(B, M, N)``: the rest of the identification
        experiments (at most ``max_trials`` of them), the next learning trial, or
        none when done."""
        M, N = self.problem.n_agents, self.problem.horizon
        if self.phase == "identification":
            return self.driver.pending(max_trials)
        if self.phase == "learning":
            return self.loop.next[None].copy()
        return np.empty((0, M, N))

    def _pending_count(self) -> int:
        if self.phase == "identification":
            return self.driver.pending_count()
        return int(self.phase == "learning")

    def next_input(self) -> np.ndarray:
        """The input ``(M, N)`` of the next trial."""
        if self.done:
            raise MasilcError(f"campaign is done ({self.stop_reason}); no further trials")
        if self.phase == "identification":
            return self.driver.next_input()
        return self.loop.next.copy()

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
                self._ckpt.flush(done=self.done)
            raise
        except BaseException:
            # outputs that reveal a violated assumption are kept; the campaign cannot go on
            if self._ckpt is not None and self.trials > saved:
                self._ckpt.flush(done=self.done)
                self._ckpt.close()
            raise
        if self._ckpt is not None:
            self._ckpt.flush(done=self.done)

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
            self._check_applied(U)
        if self.phase == "identification":
            if self._ckpt is not None:
                for y in Y:
                    self._ckpt.add(y)
            self.driver.record(Y)
            if self.driver.done:
                self.identification = self.driver.result()
                self.loop.begin(self.identification, self.driver.design)
                self.loop.step(self.problem.u0, self.identification.base_outputs[0])
            return
        for b, y in enumerate(Y):
            if self._ckpt is not None:
                self._ckpt.add(y)
            self.learning_trials += 1
            self.loop.step(self.loop.next if U is None else U[b], y)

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
        store = self.loop.store
        if self._true_gap:
            raise MasilcError("noise-free outputs: this campaign was resumed from a checkpoint that holds none for "
                              f"iterations 0..{store.count - 1}; later ones cannot be filed under their iterations")
        for y in Y:
            index = store.true_count
            store.append_true(y)
            if self._ckpt is not None:
                self._ckpt.write_noise_free(index, y)

    # -- failed trials and applied inputs (running/failures.py) ---------
    def _attempts(self, trial: int) -> int:
        return sum(1 for r in self.failures if r["trial"] == trial)

    def _note_failure(self, record: dict, outputs=None) -> None:
        self.failures.append(record)
        if self._ckpt is not None:
            self._ckpt.write_failure(record, outputs)

    def _check_applied(self, U: np.ndarray) -> None:
        """Applied inputs of the trials being recorded; identification inputs must be applied as planned."""
        if self.phase == "identification":
            self.driver.check_applied(U)
        elif self._ckpt is not None and not np.array_equal(U, self.loop.next[None]):
            raise MasilcError("applied inputs differ from the commanded ones (saturation); a checkpointed "
                              "campaign replays only outputs, so it cannot learn from them: run without a checkpoint")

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
        retries = self.options.retries if retries is None else positive_int(retries, "retries", minimum=0)
        inputs = np.asarray(inputs, dtype=float)
        target = self.trials + inputs.shape[0]
        while self.trials < target and not self.done:
            U = inputs[inputs.shape[0] - (target - self.trials):]
            first = self.trials
            own = isinstance(plant, TrialFunctionPlant)   # keeps its own failed attempts
            seen, base = (len(plant.failures), plant.trials_run) if own else (0, 0)
            try:
                with counting("trials"):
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
            return f"; what was measured is in {self._ckpt.path}: fix the cause, then Campaign.resume it"
        return ""

    # -- results ---------------------------------------------------------
    def history(self, true_outputs: np.ndarray | None = None) -> History:
        """The :class:`History` so far (learning must have started).

        ``true_outputs`` ``(K+1, M, N)`` are noise-free outputs of the inputs, if
        known (or recorded as the run went with :meth:`record_noise_free`).  With
        ``stream``, the folder is completed (``history.npz``, ``stream.json``) and
        the history returned is the one :meth:`History.load` reads from it.
        """
        if self.identification is None:
            raise MasilcError("history: the identification is not complete yet")
        return self.loop.history(self.identification, learning_trials=self.learning_trials, failures=self.failures,
                                 metadata={**self.metadata, "timings": self.timings()}, true_outputs=true_outputs)

    def timings(self) -> dict:
        """CPU seconds of this campaign in this process (:mod:`masilc._cputime`), as ``metadata["timings"]``.

        ``design_seconds``: law ``auto``'s choice and every re-choice (the supervisor's
        re-initialisations included); ``trials_seconds``: the plant's trials (identification,
        learning and supervision), as the plant computed them; ``rest_seconds``: everything
        else (learning updates, supervision, analysis, and a simulator's noise-free outputs
        recorded beside the measured ones); ``cpu_seconds``: all of it, from the
        campaign's creation.  A resumed campaign counts what ran after its resumption.
        """
        started, design, trials = self._clock
        total = time.process_time() - started
        design, trials = spent("design") - design, spent("trials") - trials
        return {"cpu_seconds": total, "design_seconds": design, "trials_seconds": trials,
                "rest_seconds": total - design - trials}

    def inputs_so_far(self) -> np.ndarray:
        """Learning inputs u_0..u_k applied so far, ``(k+1, M, N)`` (keep policy "all" only)."""
        store = self.loop.store
        if store.keep != "all":
            raise MasilcError(f"inputs_so_far: the campaign keeps {store.keep!r} of its signals, not all")
        return store.signals("inputs")

    # -- checkpoints (running/persistence.py) ------------------------------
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
            setup = read_setup(ckpt, problem)
            camp = cls(setup.problem, law=setup.law, identification=setup.identification, options=setup.options,
                       safeguards=setup.safeguards, network=setup.network, supervision=setup.supervision)
            n = ckpt.count()
            shape = (setup.problem.n_agents, setup.problem.horizon)
            for i in range(n):
                camp._record(ckpt.read_trial(i, shape))
            store = camp.loop.store
            n_true = ckpt.count_noise_free()
            for i in range(min(n_true, store.count)):
                store.append_true(ckpt.read_noise_free(i, shape))
            camp._true_gap = n_true == 0 and store.count > 0
        except (KeyError, TypeError) as exc:  # a sealed setup that lacks a setting: another version
            ckpt.close()
            raise MasilcError(f"{ckpt.folder / 'setup.masilc'}: incomplete campaign setup ({exc})") from None
        except BaseException:
            ckpt.close()
            raise
        camp.failures = _failures.read_failures(ckpt.folder)
        if checkpoint and not camp.done:
            camp.checkpoint, camp._ckpt = ckpt.folder, Checkpoint(ckpt, saved=n)
        else:
            ckpt.close()
            camp.checkpoint = ckpt.folder if checkpoint else None
        return camp
