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

from masilc._validation import positive_int
from masilc.errors import MasilcError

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

    Examples
    --------
    >>> import numpy as np
    >>> plant = TrialFunctionPlant(lambda u: 2.0 * u, n_agents=2, horizon=3)
    >>> plant.run_trials(np.ones((4, 2, 3))).shape
    (4, 2, 3)
    """

    def __init__(self, trial: Callable[[np.ndarray], np.ndarray], n_agents: int, horizon: int):
        if not callable(trial):
            raise MasilcError(f"trial: expected a callable, got {type(trial).__name__}")
        self._trial = trial
        self._m = positive_int(n_agents, "n_agents M")
        self._n = positive_int(horizon, "horizon N")

    @property
    def n_agents(self) -> int:
        return self._m

    @property
    def horizon(self) -> int:
        return self._n

    def run_trials(self, inputs: np.ndarray) -> np.ndarray:
        outputs = []
        for i, u in enumerate(inputs):
            y = np.asarray(self._trial(u.copy()), dtype=float)
            if y.shape != (self._m, self._n):
                raise MasilcError(f"plant outputs: trial {i}: expected shape ({self._m}, {self._n}), got {y.shape}")
            outputs.append(y)
        return np.stack(outputs)


def run_trials(plant: Plant, inputs: np.ndarray, *, noise_free: bool = False) -> np.ndarray:
    """Run trials on ``plant`` and check what comes back.

    Parameters
    ----------
    plant : Plant
    inputs : ndarray, shape (B, M, N)
    noise_free : bool
        Ask a :class:`NoiseFreePlant` for its noise-free outputs instead.

    Returns
    -------
    ndarray, shape (B, M, N)

    Raises
    ------
    MasilcError
        If the plant returns the wrong shape or a non-finite value.
    """
    inputs = np.asarray(inputs, dtype=float)
    expected = (plant.n_agents, plant.horizon)
    if inputs.ndim != 3 or inputs.shape[1:] != expected:
        raise MasilcError(f"inputs: expected shape (B, {expected[0]}, {expected[1]}), got {inputs.shape}")
    if noise_free:
        out = plant.noise_free_outputs(inputs)
    else:
        out = plant.run_trials(inputs)
    out = np.asarray(out, dtype=float)
    if out.shape != inputs.shape:
        raise MasilcError(f"plant outputs: expected shape {inputs.shape}, got {out.shape}")
    if not np.all(np.isfinite(out)):
        b, j, i = np.argwhere(~np.isfinite(out))[0]
        raise MasilcError(
            f"plant outputs: non-finite value {out[b, j, i]} in trial {b}, agent {j + 1}, t = {i + 1}"
        )
    return out
