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
  contiguous block, and each step is ``4n`` in-place ufuncs on
  ``(n, b, m')`` blocks of trials and agents (no temporaries).

``backend="auto"`` (the default) takes numba when it can be imported.

Nonlinear agents (:class:`~masilc.system.nonlinear.NonlinearAgent`) mix
with LTV ones: agents of one kind (the same dynamics) form one group whose
trials advance together, one vectorised call of ``f`` and ``h`` per time
step; agents given by formulas (scenario files) run a compiled kernel
instead when numba is installed (:mod:`masilc.system.nonlinear_formula`).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from masilc._validation import positive_int
from masilc.system import _kernel
from masilc.system.agents import LTVAgent
from masilc.errors import MasilcError
from masilc.system.nonlinear import NonlinearAgent
from masilc.system.noise import NoiseModel, NoNoise

__all__ = ["MultiAgentSystem", "BACKENDS", "set_kernel_threads"]

BACKENDS = ("auto", "numba", "numpy")
#: Elements of one (trials x agents) block of the numpy path: a (b, m') float array is
#: 128 KiB, and the ~8 of them a time step touches fit a core's L2 cache (2 MiB here).
_BLOCK = 16384
#: Fewest agents of a block (when the group has them): coefficient rows of >= 8 KiB
#: stay contiguous runs that the prefetcher follows; more trials are cut instead.
_MIN_AGENTS = 1024
#: Time steps of one input/output chunk of the numpy path.
_STEPS = 32
#: Most (trial, agent) rows of one piece of a chunk's gather or scatter.
_ROWS = 512


def set_kernel_threads(n: int | None) -> None:
    """Threads of the compiled kernel (numba backend) in this process; None: numba's default.

    A Dask worker of ``masilc sweep`` sets 1, so that workers do not oversubscribe the cores.
    """
    _kernel.set_threads(n)


def _block_shape(B: int, m: int) -> tuple[int, int]:
    """Agents and trials of one numpy block: about ``_BLOCK`` elements, as many
    agents as the batch allows but at least ``_MIN_AGENTS`` (or all m)."""
    agents = min(m, max(_MIN_AGENTS, _BLOCK // B))
    return agents, max(1, min(B, _BLOCK // agents))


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
        """u (B, m, N) -> noise-free y (B, m, N), C-contiguous.

        On both backends the fresh output array is touched page by page in
        address order before the kernel runs (:func:`_touch`).  Left to the
        kernel, its first touches (page faults, huge-page zeroing) fall in the
        middle of the work: faulted in by the numba kernel's threads they made
        a trial at M = 10⁴, N = 10³ up to three times slower, depending on the
        state of the machine's memory; left to the numpy path's strided
        writes they made a batch of 16 trials a quarter slower per agent-step
        (``benchmarks/bench_scale.py``).
        """
        y = np.empty(u.shape)
        _touch(y)
        if backend == "numba":
            return _kernel.simulate(self.coef, self.x0, np.ascontiguousarray(u), out=y)
        self.simulate_numpy(u, y)
        return y

    def simulate_numpy(self, u: np.ndarray, y: np.ndarray) -> None:
        """The reference path, into ``y (B, m, N)``: a loop over time of in-place ufuncs on ``(b, m')`` blocks.

        The (trials x agents) plane is cut into blocks of about ``_BLOCK``
        elements (:func:`_block_shape`): all B trials of ``_BLOCK // B``
        agents while that is at least ``_MIN_AGENTS``, else fewer trials of
        ``_MIN_AGENTS`` agents.  A block's state stays in cache through a
        time step, and each coefficient is read from memory once per block of
        trials rather than once per trial.  Every output is computed by the
        same operations in the same order whatever the blocks: the numbers do
        not depend on them.
        """
        if self._time_major is None:
            self._time_major = np.ascontiguousarray(self.coef.transpose(1, 2, 0))  # (N, nn+2n, m)
        B, m, N = u.shape
        ma, bt = _block_shape(B, m)
        C = self._time_major
        x0 = self.x0.T[:, None, :]                                 # (n, 1, m)
        for a0 in range(0, m, ma):
            a = slice(a0, a0 + ma)
            for k0 in range(0, B, bt):
                k = slice(k0, k0 + bt)
                self._block(C[:, :, a], x0[:, :, a], u[k, a], y[k, a])

    def _block(self, C: np.ndarray, x0: np.ndarray, u: np.ndarray, y: np.ndarray) -> None:
        """C (N, nn+2n, m'), x0 (n, 1, m'), u (b, m', N) -> y (b, m', N), in place.

        One time step, eq. 2.1, for the whole block and all n state components
        at once: ``x(t+1) = b(t) u(t) + Σ_l A[:, l](t) x_l(t)`` as ``2n + 1``
        ufuncs on ``(n, b, m')`` arrays, then ``y(t+1) = Σ_i c_i(t+1) x_i(t+1)``
        summed in the order i = 0, 1, ….  Time runs in chunks of ``_STEPS``;
        each chunk's inputs are turned time-major ``(steps, b, m')`` and its
        outputs back, in pieces of at most ``_ROWS`` (trial, agent) rows
        (at M = 10⁴ that halved the cost of these copies against one copy
        per chunk).
        """
        n, nn = self.n, self.n * self.n
        B, m, N = u.shape
        x = np.empty((n, B, m))
        x[:] = x0
        xn = np.empty_like(x)
        tmp = np.empty_like(x)
        T = min(N, _STEPS)
        ut = np.empty((T, B, m))
        yc = np.empty((T, B, m))
        piece = max(1, _ROWS // B)                                 # agents of one copy
        for t0 in range(0, N, T):
            steps = min(T, N - t0)
            for p0 in range(0, m, piece):
                p = slice(p0, p0 + piece)
                ut[:steps, :, p] = u[:, p, t0:t0 + steps].transpose(2, 0, 1)
            for s in range(steps):
                row = C[t0 + s]                                    # (nn + 2n, m')
                np.multiply(row[nn:nn + n, None], ut[s], out=xn)   # b(t) u(t)
                for l in range(n):
                    np.multiply(row[l:nn:n, None], x[l], out=tmp)  # A[:, l](t) x_l(t)
                    xn += tmp
                x, xn = xn, x
                yt = yc[s]
                np.multiply(row[nn + n], x[0], out=yt)
                for i in range(1, n):
                    np.multiply(row[nn + n + i], x[i], out=tmp[0])
                    yt += tmp[0]
            for p0 in range(0, m, piece):
                p = slice(p0, p0 + piece)
                y[:, p, t0:t0 + steps] = yc[:steps, :, p].transpose(1, 2, 0)


class _NonlinearGroup:
    """Nonlinear agents of one kind: initial states ``x0 (m, n)`` and parameters ``{name: (m,)}``."""

    def __init__(self, index: np.ndarray, agents: Sequence[NonlinearAgent]):
        self.index = index
        self.dynamics = agents[0].dynamics
        self.x0 = np.ascontiguousarray(np.stack([a.x0 for a in agents]))
        self.params = {k: np.array([a.params[k] for a in agents]) for k in self.dynamics.param_names}
        self.contiguous = bool(np.array_equal(index, np.arange(index[0], index[0] + len(index))))

    def simulate(self, u: np.ndarray, backend: str) -> np.ndarray:
        """u (B, m, N) -> noise-free y (B, m, N); ``backend`` is the system's setting ("auto", "numba", "numpy")."""
        y = np.empty(u.shape)
        _touch(y)
        u = np.ascontiguousarray(u)
        kernel = getattr(self.dynamics, "compiled", None)
        if kernel is not None and backend != "numpy" and _kernel.available():
            if kernel(self.x0, self.params, u, y, force=backend == "numba"):
                return y
        self.dynamics.simulate(self.x0, self.params, u, y)
        return y


def _touch(y: np.ndarray) -> None:
    """Write one element of every 4 KiB page of the C-contiguous ``y``, in
    address order; the values are overwritten later."""
    y.reshape(-1)[::512] = 0.0


class MultiAgentSystem:
    """M LTV SISO agents with measurement noise, eq. 4.1 (eq. 2.1 without noise).

    Parameters
    ----------
    agents : sequence of LTVAgent or NonlinearAgent
        The agents; state sizes may differ, and LTV and nonlinear agents may mix.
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
            if not isinstance(a, (LTVAgent, NonlinearAgent)):
                raise MasilcError(f"agents[{j}]: expected an LTVAgent or a NonlinearAgent, got {type(a).__name__}")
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
        linear = np.array([isinstance(a, LTVAgent) for a in agents])
        sizes = np.array([a.state_size if lin else -1 for a, lin in zip(agents, linear)])
        self._groups: list = []
        for n in np.unique(sizes[linear]):
            idx = np.flatnonzero(sizes == n)
            self._groups.append(_Group(idx, [agents[i] for i in idx], self._n))
        kinds: dict = {}
        for j in np.flatnonzero(~linear):
            kinds.setdefault(agents[j].dynamics.key, []).append(j)
        for idx in kinds.values():
            self._groups.append(_NonlinearGroup(np.array(idx), [agents[i] for i in idx]))

    @property
    def n_agents(self) -> int:
        return len(self._agents)

    def __repr__(self) -> str:
        sizes = sorted({a.state_size for a in self._agents})
        states = ", ".join(map(str, sizes))
        noise = self.noise.params()
        figures = ", ".join(f"{k} {v:g}" for k, v in noise.items() if k != "kind" and isinstance(v, float))
        noise_text = noise["kind"] + (f" ({figures})" if figures else "")
        nonlinear = sum(isinstance(a, NonlinearAgent) for a in self._agents)
        kinds = f", {nonlinear} nonlinear" if nonlinear else ""
        return (f"<MultiAgentSystem: M = {self.n_agents} agents (state size{'s' if len(sizes) > 1 else ''} "
                f"{states}{kinds}), N = {self._n}, noise {noise_text}, backend {self.backend}>")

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
    def agents(self) -> tuple[LTVAgent | NonlinearAgent, ...]:
        return self._agents

    @property
    def linear(self) -> bool:
        """True if every agent is linear (LTV): the true lifted matrices and IOCPs exist."""
        return all(isinstance(a, LTVAgent) for a in self._agents)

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
            g = self._groups[0]
            y = g.simulate(u, backend if isinstance(g, _Group) else self._backend)
        else:
            y = np.empty_like(u)
            for g in self._groups:
                sl = slice(g.index[0], g.index[-1] + 1) if g.contiguous else g.index
                y[:, sl] = g.simulate(u[:, sl], backend if isinstance(g, _Group) else self._backend)
        return y[0] if single else y

    def run_trials(self, inputs: np.ndarray) -> np.ndarray:
        """Measured outputs of eq. 4.1: noise-free outputs plus ω drawn from ``rng``."""
        y = self.noise_free_outputs(inputs)
        if isinstance(self.noise, NoNoise):
            return y
        return y + self.noise.sample(self.rng, y.shape)

    # Analysis only: the learning code never calls these.
    def _require_linear(self, what: str) -> None:
        for j, a in enumerate(self._agents):
            if not isinstance(a, LTVAgent):
                raise MasilcError(f"{what}: agent {j + 1} is nonlinear and has no true {what}; "
                                  "its lifted matrix is the linearisation that identification measures")

    def lifted(self) -> np.ndarray:
        """True lifted matrices ``G_j`` of eq. 3.1, ``(M, N, N)`` (LTV agents only)."""
        self._require_linear("lifted matrix")
        return np.stack([a.lifted(self._n) for a in self._agents])

    def iocp(self) -> np.ndarray:
        """True IOCPs ``c_j(t+1) b_j(t)``, ``(M, N)`` (LTV agents only)."""
        self._require_linear("IOCPs")
        return np.stack([a.iocp(self._n) for a in self._agents])
