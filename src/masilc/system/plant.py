"""The trial interface: the only way identification and learning see a plant.

A plant takes the inputs of all M agents for one trial, ``(M, N)`` with
``u[j, t]`` at ``t = 0..N-1``, and returns the measured outputs ``(M, N)``
with ``y[j, i] = y_j(i + 1)``.  Batches carry a leading trial axis
``(B, M, N)``; trials of a batch are independent runs of the repetitive
system from the same initial state (Assumption 3).

Anything with ``n_agents``, ``horizon`` and ``run_trials`` is a plant: the
built-in :class:`~masilc.system.simulator.MultiAgentSystem`, a wrapper around a
user's simulator, or hardware driven one trial at a time
(:class:`TrialFunctionPlant`).
"""

from __future__ import annotations

from typing import Callable, Protocol, runtime_checkable

import numpy as np

from masilc._validation import finite_inputs, plant_outputs, finite_real, positive_int
from masilc.errors import MasilcError
from masilc.system.attempts import AttemptFailed, TrialFailedError, attempt, failure_record

__all__ = ["Plant", "NoiseFreePlant", "TrialFunctionPlant", "run_trials"]


@runtime_checkable
class Plant(Protocol):
    """Protocol of a repetitive multi-agent plant."""

    @property
    def n_agents(self) -> int: ...

    @property
    def horizon(self) -> int: ...

    def run_trials(self, inputs: np.ndarray) -> np.ndarray:
        """Run ``B`` trials: inputs ``(B, M, N)`` -> measured outputs ``(B, M, N)``."""
        ...


@runtime_checkable
class NoiseFreePlant(Protocol):
    """A plant that can also report its noise-free outputs (simulators)."""

    def noise_free_outputs(self, inputs: np.ndarray) -> np.ndarray:
        """Outputs without measurement noise for inputs ``(B, M, N)``."""
        ...


class TrialFunctionPlant:
    """A plant from a function that runs one trial.

    Parameters
    ----------
    trial : callable
        ``trial(u) -> y`` with ``u`` and ``y`` of shape ``(M, N)``: e.g. a
        function that sends the inputs to hardware and returns what was measured.
    n_agents, horizon : int
        M and N.
    timeout : float, optional
        Seconds a trial may take; a call still running then counts as a
        failed attempt (see :func:`masilc.system.attempts.attempt`).
    retries : int
        Further attempts at a trial that raised, timed out or returned
        non-finite values or the wrong shape (0: fail at once).
    on_failure : callable, optional
        ``on_failure(record)`` after every failed attempt (a dict, see
        :func:`~masilc.system.attempts.failure_record`); the records are
        also kept in :attr:`failures` (and what a failed attempt returned,
        if anything, in :attr:`failed_outputs`, keyed by (trial, attempt)).

    Raises
    ------
    TrialFailedError
        From :meth:`run_trials` once a trial has failed ``retries + 1``
        times; it names the trial (counted from 0 over this plant's life)
        and the agent, and carries the outputs of the batch's earlier trials.

    Examples
    --------
    >>> import numpy as np
    >>> plant = TrialFunctionPlant(lambda u: 2.0 * u, n_agents=2, horizon=3)
    >>> plant.run_trials(np.ones((4, 2, 3))).shape
    (4, 2, 3)
    """

    def __init__(self, trial: Callable[[np.ndarray], np.ndarray], n_agents: int, horizon: int, *,
                 timeout: float | None = None, retries: int = 0, on_failure: Callable[[dict], None] | None = None):
        if not callable(trial):
            raise MasilcError(f"trial: expected a callable, got {type(trial).__name__}")
        self._trial = trial
        self._m = positive_int(n_agents, "n_agents M")
        self._n = positive_int(horizon, "horizon N")
        self.timeout = None if timeout is None else finite_real(timeout, "timeout", positive=True)
        self.retries = positive_int(retries, "retries", minimum=0)
        if on_failure is not None and not callable(on_failure):
            raise MasilcError(f"on_failure: expected a callable, got {type(on_failure).__name__}")
        self._on_failure = on_failure
        self.trials_run = 0
        self.failures: list[dict] = []
        self.failed_outputs: dict[tuple[int, int], np.ndarray] = {}

    @property
    def n_agents(self) -> int:
        return self._m

    @property
    def horizon(self) -> int:
        return self._n

    def run_trials(self, inputs: np.ndarray) -> np.ndarray:
        inputs = np.asarray(inputs, dtype=float)
        if inputs.ndim != 3 or inputs.shape[1:] != (self._m, self._n):
            raise MasilcError(f"inputs: expected shape (B, {self._m}, {self._n}), got {inputs.shape}")
        finite_inputs(inputs, first_trial=self.trials_run)
        outputs = []
        for b, u in enumerate(inputs):
            trial = self.trials_run
            tried = []
            for a in range(self.retries + 1):
                try:
                    y = attempt(self._trial, np.array(u, dtype=float), (self._m, self._n), self.timeout)
                    break
                except AttemptFailed as failed:
                    record = failure_record(trial, a + 1, failed)
                    tried.append(record)
                    self.failures.append(record)
                    if failed.outputs is not None:
                        self.failed_outputs[(trial, a + 1)] = failed.outputs
                    if self._on_failure is not None:
                        self._on_failure(record)
            else:
                completed = np.stack(outputs) if outputs else np.empty((0, self._m, self._n))
                raise TrialFailedError(f"trial {trial} failed on {len(tried)} attempt(s); last: {tried[-1]['detail']}",
                                       trial=trial, index=b, completed=completed, failures=tried)
            outputs.append(y)
            self.trials_run += 1
        return np.stack(outputs) if outputs else np.empty((0, self._m, self._n))


def run_trials(plant: Plant, inputs: np.ndarray, *, noise_free: bool = False, first_trial: int = 0) -> np.ndarray:
    """Run trials on ``plant`` and check what comes back.

    Parameters
    ----------
    plant : Plant
    inputs : ndarray, shape (B, M, N)
    noise_free : bool
        Ask a :class:`NoiseFreePlant` for its noise-free outputs instead.
    first_trial : int
        The run's number of the batch's first trial, for messages.

    Returns
    -------
    ndarray, shape (B, M, N)

    Raises
    ------
    MasilcError
        If an input is not finite (it is never sent), or the plant returns
        anything but real finite floats of the right shape (strings, dicts,
        ragged lists, complex values, masked arrays, booleans); the message
        names the trial and the agent.
    """
    inputs = np.asarray(inputs, dtype=float)
    expected = (plant.n_agents, plant.horizon)
    if inputs.ndim != 3 or inputs.shape[1:] != expected:
        raise MasilcError(f"inputs: expected shape (B, {expected[0]}, {expected[1]}), got {inputs.shape}")
    finite_inputs(inputs, first_trial=first_trial)
    if noise_free:
        out = plant.noise_free_outputs(inputs)
    else:
        out = plant.run_trials(inputs)
    return plant_outputs(out, inputs.shape, first_trial=first_trial)
