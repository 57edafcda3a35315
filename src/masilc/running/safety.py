"""Safeguards for plant trials: never send an input beyond a limit, stop a diverging run.

The paper's conditions guarantee convergence only as k → ∞; on a plant like
the UAVs of Example 3 the error and the inputs grow by orders of magnitude
first.  On real hardware a run must stop before that happens.  A
:class:`Safeguards` object is checked by :func:`masilc.run` before every
trial is sent and after every trial is measured.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from masilc._validation import finite_real

__all__ = ["Safeguards"]


@dataclass(frozen=True)
class Safeguards:
    """Limits checked around every plant trial.

    Parameters
    ----------
    input_limit : float, optional
        No trial is sent with |u_j(t)| > input_limit.  Identification inputs
        (u0 + δ) beyond it are refused before any trial; a learning update
        beyond it stops the run instead of being sent.
    error_limit : float, optional
        Stop learning once the measured max_{j,t} |e_{j,k}(t)| exceeds it.

    Examples
    --------
    >>> import numpy as np
    >>> guard = Safeguards(input_limit=1.0)
    >>> guard.input_violation(np.array([[0.5, -2.0]]))
    'input 2 at agent 1, t = 1 exceeds input_limit 1'
    """

    input_limit: float | None = None
    error_limit: float | None = None

    def __post_init__(self):
        if self.input_limit is not None:
            object.__setattr__(self, "input_limit", finite_real(self.input_limit, "input_limit", positive=True))
        if self.error_limit is not None:
            object.__setattr__(self, "error_limit", finite_real(self.error_limit, "error_limit", positive=True))

    def input_violation(self, inputs: np.ndarray) -> str | None:
        """Why ``inputs`` (``(M, N)`` or ``(B, M, N)``) may not be sent, or None."""
        if self.input_limit is None:
            return None
        u = np.abs(np.asarray(inputs, dtype=float))
        if u.max(initial=0.0) <= self.input_limit:
            return None
        idx = np.unravel_index(np.argmax(u), u.shape)
        j, t = idx[-2], idx[-1]
        return f"input {u[idx]:.4g} at agent {j + 1}, t = {t} exceeds input_limit {self.input_limit:g}"

    def error_violation(self, error_max: float) -> str | None:
        """Why learning must stop after a trial with this max |e|, or None."""
        if self.error_limit is None or not error_max > self.error_limit:
            return None
        return f"max |e| = {error_max:.4g} exceeds error_limit {self.error_limit:g}"

    def to_dict(self) -> dict:
        return {"input_limit": self.input_limit, "error_limit": self.error_limit}
