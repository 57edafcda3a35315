"""The problem as pure data: the learning task and the limits of its trials.

:class:`ILCProblem` is what M agents must learn: the reference y_d, the
graph (topology) and the base input u0.  :class:`Safeguards` are the limits
every plant trial is checked against: no input beyond ``input_limit`` is
sent, and a run stops once the error exceeds ``error_limit``.  The paper's
conditions guarantee convergence only as k → ∞; on a plant like the UAVs of
Example 3 the error and the inputs grow by orders of magnitude first, and on
real hardware a run must stop before that happens.  Both are plain data
read by identification, the laws, tuning and the run alike.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from masilc._validation import as_float_array, finite_real, per_agent_time
from masilc.errors import MasilcError
from masilc.system.topology import Topology

__all__ = ["ILCProblem", "Safeguards"]


@dataclass(frozen=True, init=False)
class ILCProblem:
    """The learning task: M agents track y_d over N samples.

    Parameters
    ----------
    reference : array_like, shape (N,)
        y_d(t) for t = 1..N (the virtual leader).
    topology : Topology
    u0 : float or array_like
        Base input u_{j,0}: scalar, ``(N,)`` or ``(M, N)``.
    """

    reference: np.ndarray
    topology: Topology
    u0: np.ndarray

    def __init__(self, reference: ArrayLike, topology: Topology, u0: ArrayLike) -> None:
        object.__setattr__(self, "reference", reference)
        object.__setattr__(self, "topology", topology)
        object.__setattr__(self, "u0", u0)
        self.__post_init__()

    def __post_init__(self) -> None:
        if not isinstance(self.topology, Topology):
            raise MasilcError(f"topology: expected a Topology, got {type(self.topology).__name__}")
        ref = as_float_array(self.reference, "reference", ndim=1)
        if ref.shape[0] < 1:
            raise MasilcError("reference: the horizon N must be >= 1")
        object.__setattr__(self, "reference", ref)
        object.__setattr__(self, "u0", per_agent_time(self.u0, self.topology.n_agents, ref.shape[0], "u0"))

    @property
    def horizon(self) -> int:
        return self.reference.shape[0]

    @property
    def n_agents(self) -> int:
        return self.topology.n_agents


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
