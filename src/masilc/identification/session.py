"""The run of an identification design whose trials are fixed in advance."""

from __future__ import annotations

import numpy as np

from masilc.errors import MasilcError

__all__ = ["FixedSession", "stalled_error"]


def stalled_error(method: str, stage: str = "") -> MasilcError:
    """The error of a session that is not done but plans no further trial.

    Every design must either plan a trial or be done after each record; a
    session in neither state would make a campaign loop without end, so it
    is reported instead, naming the design (and its stage).
    """
    where = f" (stage {stage!r})" if stage else ""
    return MasilcError(f"identification: design {method!r}{where} is not done but plans no further trial; "
                       "this is a defect of the design, please report it")


class FixedSession:
    """Session of a design whose trials are all fixed in advance.

    Parameters
    ----------
    plan : object
        ``n_trials``, ``trial_input(i)``.
    estimate : callable
        ``estimate(outputs (n_trials, M, N)) -> result``.
    envelope : ndarray, shape (M, N)
    """

    def __init__(self, plan, estimate, envelope: np.ndarray):
        self.plan = plan
        self._estimate = estimate
        self._envelope = envelope
        self._outputs: list[np.ndarray] = []
        self._result = None

    @property
    def trials(self) -> int:
        """Trials recorded so far."""
        return len(self._outputs)

    @property
    def done(self) -> bool:
        return self.trials == self.plan.n_trials

    def pending_count(self) -> int:
        return self.plan.n_trials - self.trials

    def next_input(self) -> np.ndarray:
        if self.done:
            raise MasilcError("identification is complete; no further identification trials")
        return self.plan.trial_input(self.trials)

    def pending(self) -> np.ndarray:
        return np.stack([self.plan.trial_input(i) for i in range(self.trials, self.plan.n_trials)]) \
            if not self.done else np.empty((0, *self._envelope.shape))

    def record(self, outputs) -> None:
        Y = np.asarray(outputs, dtype=float)
        if Y.ndim == 2:
            Y = Y[None]
        if Y.shape[0] > self.pending_count():
            raise MasilcError(f"outputs: {Y.shape[0]} trials recorded but {self.pending_count()} pending")
        self._outputs.extend(Y)

    def result(self):
        if not self.done:
            raise MasilcError(f"identification: {self.pending_count()} trials still to run")
        if self._result is None:
            Y = np.stack(self._outputs) if self._outputs else np.empty((0, *self._envelope.shape))
            self._result = self._estimate(Y)
        return self._result

    def envelope(self) -> np.ndarray:
        return self._envelope
