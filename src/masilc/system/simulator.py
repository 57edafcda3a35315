"""The built-in multi-agent LTV simulator (eqs. 2.1 and 4.1).

One implementation of the :class:`~masilc.system.plant.Plant` protocol. Agents
are grouped by state size and simulated together: the hot path loops over
time only, with every agent and every trial of a batch in one array
operation, and never builds lifted matrices.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from masilc._validation import positive_int
from masilc.system.agents import LTVAgent
from masilc.errors import MasilcError
from masilc.system.noise import NoiseModel, NoNoise

__all__ = ["MultiAgentSystem"]


class _Group:
    """Agents of one state size, agents on the last (contiguous) axis:
    A (N, n, n, m), b and c (N, n, m), x0 (n, m)."""

    def __init__(self, index: np.ndarray, agents: Sequence[LTVAgent], horizon: int):
        self.index = index
        mats = [a.matrices(horizon) for a in agents]
        self.A = np.ascontiguousarray(np.stack([m[0] for m in mats], axis=-1))
        self.b = np.ascontiguousarray(np.stack([m[1] for m in mats], axis=-1))
        self.c = np.ascontiguousarray(np.stack([m[2] for m in mats], axis=-1))
        self.x0 = np.stack([a.x0 for a in agents], axis=-1)

    def simulate(self, u: np.ndarray) -> np.ndarray:
        """u (B, m, N) -> noise-free y (B, m, N)."""
        B, m, N = u.shape
        ut = np.ascontiguousarray(u.transpose(2, 0, 1))           # (N, B, m)
        x = np.broadcast_to(self.x0, (B, *self.x0.shape)).copy()  # (B, n, m)
        y = np.empty((N, B, m))
        A, b, c = self.A, self.b, self.c
        for t in range(N):
            # x(t+1) = A(t) x(t) + b(t) u(t);  y(t+1) = c(t+1) x(t+1)
            x = np.einsum("ijm,bjm->bim", A[t], x) + b[t] * ut[t][:, None, :]
            np.einsum("im,bim->bm", c[t], x, out=y[t])
        return y.transpose(1, 2, 0)


class MultiAgentSystem:
    """M LTV SISO agents with measurement noise, eq. 4.1 (eq. 2.1 without noise).

    Parameters
    ----------
    agents : sequence of LTVAgent
        The agents; state sizes may differ.
    horizon : int
        N, the number of samples of one trial.
    noise : NoiseModel, optional
        Measurement noise ω (Assumption 4); none by default.
    rng : numpy.random.Generator or int, optional
        Source of the noise, or a seed for one.

    Examples
    --------
    >>> import numpy as np
    >>> sys = MultiAgentSystem([LTVAgent([[0.5]], [1.0], [1.0])] * 2, horizon=3)
    >>> sys.run_trials(np.ones((1, 2, 3)))[0, 0]
    array([1.  , 1.5 , 1.75])
    """

    def __init__(self, agents: Sequence[LTVAgent], horizon: int, noise: NoiseModel | None = None, rng=None):
        agents = list(agents)
        if not agents:
            raise MasilcError("agents: at least one agent is required")
        for j, a in enumerate(agents):
            if not isinstance(a, LTVAgent):
                raise MasilcError(f"agents[{j}]: expected an LTVAgent, got {type(a).__name__}")
        self._n = positive_int(horizon, "horizon N")
        self._agents = tuple(agents)
        if noise is None:
            noise = NoNoise()
        if not isinstance(noise, NoiseModel):
            raise MasilcError(f"noise: expected a NoiseModel, got {type(noise).__name__}")
        self.noise = noise
        self.rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
        sizes = np.array([a.state_size for a in agents])
        self._groups = []
        for n in np.unique(sizes):
            idx = np.flatnonzero(sizes == n)
            self._groups.append(_Group(idx, [agents[i] for i in idx], self._n))

    @property
    def n_agents(self) -> int:
        return len(self._agents)

    @property
    def horizon(self) -> int:
        return self._n

    @property
    def agents(self) -> tuple[LTVAgent, ...]:
        return self._agents

    def noise_free_outputs(self, inputs: np.ndarray) -> np.ndarray:
        """Outputs of eq. 2.1 for inputs ``(B, M, N)`` (or ``(M, N)``)."""
        u = np.asarray(inputs, dtype=float)
        single = u.ndim == 2
        if single:
            u = u[None]
        if u.ndim != 3 or u.shape[1:] != (self.n_agents, self._n):
            raise MasilcError(f"inputs: expected shape (B, {self.n_agents}, {self._n}), got {np.shape(inputs)}")
        y = np.empty_like(u)
        for g in self._groups:
            y[:, g.index] = g.simulate(u[:, g.index])
        return y[0] if single else y

    def run_trials(self, inputs: np.ndarray) -> np.ndarray:
        """Measured outputs of eq. 4.1: noise-free outputs plus ω drawn from ``rng``."""
        y = self.noise_free_outputs(inputs)
        if isinstance(self.noise, NoNoise):
            return y
        return y + self.noise.sample(self.rng, y.shape)

    # Analysis only: the learning code never calls these.
    def lifted(self) -> np.ndarray:
        """True lifted matrices ``G_j`` of eq. 3.1, ``(M, N, N)``."""
        return np.stack([a.lifted(self._n) for a in self._agents])

    def iocp(self) -> np.ndarray:
        """True IOCPs ``c_j(t+1) b_j(t)``, ``(M, N)``."""
        return np.stack([a.iocp(self._n) for a in self._agents])
