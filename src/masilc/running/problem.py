"""The learning task as pure data: reference, topology and base input."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from masilc._validation import as_float_array, per_agent_time
from masilc.errors import MasilcError
from masilc.system.topology import Topology

__all__ = ["ILCProblem"]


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
