"""The built-in multi-agent LTV simulator (eqs. 2.1 and 4.1).

One implementation of the :class:`~masilc.system.plant.Plant` protocol. Agents
are grouped by state size and simulated together; lifted matrices are never
built.  Two backends give the same numbers (to rounding):

* ``"numba"`` (``masilc[fast]``): a compiled kernel
  (:mod:`masilc.system._kernel`) that runs each agent's trial with the
  state in registers; each agent's coefficients are stored as one record
  per time step, ``(N, n·n + 2n)`` = A(t), b(t), c(t+1), read in order.
* ``"numpy"``: the reference and fallback.  It loops over time only; the
  coefficients are time-major, ``(N, n·n + 2n, m)``, so step t reads one
  contiguous block, and each step is a few in-place ufuncs on ``(B, m)``
  arrays (every trial and agent of a batch at once, no temporaries).

``backend="auto"`` (the default) takes numba when it can be imported.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from masilc._validation import positive_int
from masilc.system import _kernel
from masilc.system.agents import LTVAgent
from masilc.errors import MasilcError
from masilc.system.noise import NoiseModel, NoNoise

__all__ = ["MultiAgentSystem", "BACKENDS"]

BACKENDS = ("auto", "numba", "numpy")
#: Elements of one (trials x agents) block of the numpy path.
_BLOCK = 8192


class _Group:
    """Agents of one state size n.

    ``coef (m, N, n·n + 2n)``: row t of agent j is A_j(t) (row-major),
    b_j(t), c_j(t+1); ``x0 (m, n)``.  The numpy path's time-major copy
    ``(N, n·n + 2n, m)`` is made on first use.
    """

    def __init__(self, index: np.ndarray, agents: Sequence[LTVAgent], horizon: int):
        self.index = index
        self.n = n = agents[0].state_size
        nn = n * n
        m, N = len(agents), horizon
        self.coef = np.empty((m, N, nn + 2 * n))
        for j, a in enumerate(agents):
            A, b, c = a.matrices(horizon)
            self.coef[j, :, :nn] = A.reshape(N, nn)
            self.coef[j, :, nn:nn + n] = b
            self.coef[j, :, nn + n:] = c
        self.x0 = np.ascontiguousarray(np.stack([a.x0 for a in agents]))  # (m, n)
        self._time_major = None
        self.contiguous = bool(np.array_equal(index, np.arange(index[0], index[0] + len(index))))

    def simulate(self, u: np.ndarray, backend: str) -> np.ndarray:
        """u (B, m, N) -> noise-free y (B, m, N)."""
        if backend == "numba":
            return _kernel.simulate(self.coef, self.x0, np.ascontiguousarray(u))
        return self.simulate_numpy(u)

    def simulate_numpy(self, u: np.ndarray) -> np.ndarray:
        """The reference path: a loop over time of in-place ufuncs on ``(b, m')`` blocks.

        The trials are cut into blocks of about ``_BLOCK`` elements (at
        least one trial) so that the working set of a time step stays in
        cache: a batch then costs per agent-step what one trial costs.
        """
        if self._time_major is None:
            self._time_major = np.ascontiguousarray(self.coef.transpose(1, 2, 0))  # (N, nn+2n, m)
        B, m, N = u.shape
        ut = np.ascontiguousarray(u.transpose(2, 0, 1))            # (N, B, m)
        y = np.empty((N, B, m))
        bc = max(1, min(B, _BLOCK // m))
        C = self._time_major
        x0 = self.x0.T[:, None, :]
        for k0 in range(0, B, bc):
            y[:, k0:k0 + bc] = self._block(C, x0, ut[:, k0:k0 + bc])
        return y.transpose(1, 2, 0)

    def _block(self, C: np.ndarray, x0: np.ndarray, ut: np.ndarray) -> np.ndarray:
        """C (N, nn+2n, m'), x0 (n, 1, m'), ut (N, b, m') -> y (N, b, m')."""
        n, nn = self.n, self.n * self.n
        N, B, m = ut.shape
        x = np.empty((n, B, m))
        x[:] = x0
        xn = np.empty_like(x)
        tmp = np.empty((B, m))
        y = np.empty((N, B, m))
        for t in range(N):
            # x(t+1) = A(t) x(t) + b(t) u(t);  y(t+1) = c(t+1) x(t+1)
            row = C[t]
            for i in range(n):
                np.multiply(row[nn + i], ut[t], out=xn[i])
                for l in range(n):
                    np.multiply(row[i * n + l], x[l], out=tmp)
                    xn[i] += tmp
            x, xn = xn, x
            yt = y[t]
            np.multiply(row[nn + n], x[0], out=yt)
            for i in range(1, n):
                np.multiply(row[nn + n + i], x[i], out=tmp)
                yt += tmp
        return y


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
    backend : {"auto", "numba", "numpy"}
        The simulation kernel (see the module doc); "auto" takes numba when
        it is installed.  Both give the same outputs to rounding (1e-12).

    Examples
    --------
    >>> import numpy as np
    >>> sys = MultiAgentSystem([LTVAgent([[0.5]], [1.0], [1.0])] * 2, horizon=3)
    >>> sys.run_trials(np.ones((1, 2, 3)))[0, 0]
    array([1.  , 1.5 , 1.75])
    """

    def __init__(self, agents: Sequence[LTVAgent], horizon: int, noise: NoiseModel | None = None, rng=None,
                 backend: str = "auto"):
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
        if not (rng is None or isinstance(rng, np.random.Generator)):
            rng = positive_int(rng, "rng (a numpy Generator, a seed >= 0 or None)", minimum=0, maximum=2**128)
        self.rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
        if backend not in BACKENDS:
            raise MasilcError(f"backend: expected one of {', '.join(BACKENDS)}, got {backend!r}")
        if backend == "numba" and not _kernel.available():
            raise MasilcError("backend: 'numba' needs numba (pip install 'masilc[fast]')")
        self._backend = backend
        sizes = np.array([a.state_size for a in agents])
        self._groups = []
        for n in np.unique(sizes):
            idx = np.flatnonzero(sizes == n)
            self._groups.append(_Group(idx, [agents[i] for i in idx], self._n))

    @property
    def n_agents(self) -> int:
        return len(self._agents)

    @property
    def backend(self) -> str:
        """The kernel in use: "numba" or "numpy"."""
        if self._backend == "auto":
            return "numba" if _kernel.available() else "numpy"
        return self._backend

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
        backend = self.backend
        if len(self._groups) == 1:
            y = self._groups[0].simulate(u, backend)
        else:
            y = np.empty_like(u)
            for g in self._groups:
                sl = slice(g.index[0], g.index[-1] + 1) if g.contiguous else g.index
                y[:, sl] = g.simulate(u[:, sl], backend)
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
