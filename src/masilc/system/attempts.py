"""One attempt at a plant trial: call it, time it out, check what came back.

Real trials fail: the driver raises, the hardware hangs, a sensor returns
NaN or a short record.  :func:`attempt` turns each of these into an
:class:`AttemptFailed` that says what happened and, where it can, which
agent; :class:`TrialFailedError` is what a caller sees once the retries of
a trial are used up.  Failed attempts are described by plain dicts
(:func:`failure_record`) so they can be logged and written to a
checkpoint folder.
"""

from __future__ import annotations

import threading
import time
import traceback

import numpy as np

from masilc._validation import refuse_lossy_outputs
from masilc.errors import MasilcError

__all__ = ["AttemptFailed", "TrialFailedError", "attempt", "check_trial_outputs", "failure_record"]


class AttemptFailed(Exception):
    """One failed attempt at a trial (internal; callers see :class:`TrialFailedError`).

    Attributes
    ----------
    kind : {"raised", "timeout", "shape", "non-finite"}
    detail : str
    agent : int or None
        0-based agent whose output was bad, when known.
    outputs : ndarray or None
        What the trial returned, when it returned something.
    """

    def __init__(self, kind: str, detail: str, agent: int | None = None, outputs=None):
        super().__init__(detail)
        self.kind, self.detail, self.agent, self.outputs = kind, detail, agent, outputs


class TrialFailedError(MasilcError):
    """A trial failed on every allowed attempt.

    Attributes
    ----------
    trial : int
        0-based index of the trial (in the campaign, or in the plant's own count).
    index : int
        Its index within the batch that was being run.
    completed : ndarray, shape (index, M, N)
        Outputs of the trials of the batch measured before it (nothing measured is lost).
    failures : list of dict
        The failed attempts (:func:`failure_record`).
    """

    def __init__(self, message: str, *, trial: int, index: int, completed: np.ndarray, failures: list[dict]):
        super().__init__(message)
        self.trial, self.index, self.completed, self.failures = trial, index, completed, failures


def check_trial_outputs(y, shape: tuple[int, int]) -> np.ndarray:
    """Outputs of one trial as a float ``(M, N)`` array, or :class:`AttemptFailed` naming the agent."""
    try:  # strings, dicts, ragged lists, complex values, masked arrays and booleans are refused
        refuse_lossy_outputs(y, shape, what="returned outputs")
        arr = np.asarray(y, dtype=float)
    except MasilcError as exc:
        raise AttemptFailed("shape", str(exc)) from None
    except (TypeError, ValueError) as exc:
        raise AttemptFailed("shape", f"returned {type(y).__name__}, not numbers ({exc})") from None
    if arr.shape != tuple(shape):
        raise AttemptFailed("shape", f"returned outputs of shape {arr.shape}, expected {tuple(shape)}", outputs=None)
    bad = ~np.isfinite(arr)
    if bad.any():
        j, i = np.argwhere(bad)[0]
        n_bad = int(bad[j].sum())
        raise AttemptFailed("non-finite", f"agent {j + 1} returned {arr[j, i]} at t = {i + 1}"
                            + (f" ({n_bad} non-finite samples)" if n_bad > 1 else ""), agent=int(j), outputs=arr)
    return arr


def attempt(fn, u: np.ndarray, shape: tuple[int, int], timeout: float | None = None) -> np.ndarray:
    """Run ``fn(u)`` once and check its outputs; :class:`AttemptFailed` if it goes wrong.

    With ``timeout`` (seconds) the call runs in a worker thread; a call
    still running after ``timeout`` counts as failed and is abandoned
    (Python cannot stop a thread: make the hardware call itself
    interruptible if a hung call must not linger).  KeyboardInterrupt and
    SystemExit are never caught.
    """
    if timeout is None:
        try:
            y = fn(u)
        except (KeyboardInterrupt, SystemExit):
            raise
        except BaseException as exc:
            raise AttemptFailed("raised", describe_exception(exc)) from exc
        return check_trial_outputs(y, shape)
    box: dict = {}

    def target():
        try:
            box["y"] = fn(u)
        except BaseException as exc:  # handed to the caller's thread
            box["exc"] = exc

    worker = threading.Thread(target=target, name="masilc-trial", daemon=True)
    worker.start()
    worker.join(timeout)
    if worker.is_alive():
        raise AttemptFailed("timeout", f"did not return within {timeout:g} s")
    if "exc" in box:
        exc = box["exc"]
        if isinstance(exc, (KeyboardInterrupt, SystemExit)):
            raise exc
        raise AttemptFailed("raised", describe_exception(exc)) from exc
    return check_trial_outputs(box["y"], shape)


def describe_exception(exc: BaseException) -> str:
    """One line for a failed attempt's record: the exception's type and text, and where it was raised."""
    where = traceback.extract_tb(exc.__traceback__)[-1] if exc.__traceback__ else None
    at = f" (at {where.filename}:{where.lineno})" if where is not None else ""
    return f"raised {type(exc).__name__}: {exc}{at}"


def failure_record(trial: int, attempt_no: int, failed: AttemptFailed) -> dict:
    """A JSON-able description of one failed attempt."""
    return {"trial": int(trial), "attempt": int(attempt_no), "kind": failed.kind, "detail": failed.detail,
            "agent": None if failed.agent is None else int(failed.agent) + 1,
            "time": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
