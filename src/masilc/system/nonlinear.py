"""Nonlinear SISO agents: ``x(t+1) = f(t, x, u)``, ``y(t) = h(t, x)``.

The paper's agents are linear (eq. 2.1); real ones rarely are (its own UAVs
have drag).  The method sees a plant only through trials, so it applies to
any repetitive agent whose output at ``t + 1`` depends on the input at
``t`` through a nonzero first Markov parameter (the nonlinear counterpart of
Assumption 2, ``∂y(t+1)/∂u(t) ≠ 0``); the lifted matrix Ĝ that identification
measures is then the linearisation of the trial map ``u ↦ y`` around the
base input.

Array convention of the user's functions
----------------------------------------
``f`` and ``h`` are written once, for all trials and all agents of one kind,
with **state components first and batch axes after**:

* ``x`` has shape ``(n, B, m)``: component ``x[i]`` is an array ``(B, m)``
  over the ``B`` trials of a batch and the ``m`` agents of the kind;
* ``u`` has shape ``(B, m)``: the inputs at sample ``t``;
* ``params`` (only when the agent has parameters) maps each name to an
  array ``(m,)``, one value per agent, which broadcasts against ``(B, m)``;
* ``f(t, x, u[, params])`` returns the next state: an array ``(n, B, m)`` or
  a sequence of ``n`` arrays (or numbers) that broadcast to ``(B, m)``;
* ``h(t, x[, params])`` returns the output, broadcastable to ``(B, m)``.

``t`` is the sample index (an ``int``): ``f`` is called for ``t = 0..N-1``
and ``h`` for ``t = 1..N``, so the outputs of a trial are
``y[j, i] = y_j(i + 1) = h(i + 1, x_j(i + 1))`` as everywhere in masilc
(signals ``(M, N)`` with time last, batches ``(B, M, N)``).  A function
written for one state vector ``x`` of shape ``(n,)`` with elementwise numpy
operations (``x[0]``, ``np.sin(x[1])``, ``np.array([..., ...])``) works
unchanged on these batches.

Agents built from the same ``f`` and ``h`` (the same function objects:
define them once, not in a loop over agents, and let ``params`` carry what
differs) and parameters of the same names are one kind: the simulator
advances all their trials together, one call of ``f`` and ``h`` per time
step.  Continuous-time dynamics
``dx/dτ = F(τ, x, u)`` are integrated over each sample interval ``dt`` with
the input held (zero-order hold) by the classical fourth-order Runge-Kutta
method with a fixed number of substeps (:meth:`NonlinearAgent.from_continuous`).
"""

from __future__ import annotations

from typing import Any, Callable, Mapping

import numpy as np
from numpy.typing import ArrayLike

from masilc._validation import as_float_array, finite_real, positive_int
from masilc.errors import MasilcError
from masilc.system.statespace import nlsys_agent_functions

__all__ = ["NonlinearAgent", "Dynamics", "FunctionDynamics", "rk4_hold", "as_state"]


def _params(params: Mapping[str, float] | None) -> dict[str, float]:
    if params is None:
        return {}
    if not isinstance(params, Mapping):
        raise MasilcError(f"params: expected a mapping of names to numbers, got {type(params).__name__}")
    out = {}
    for k, v in params.items():
        if not isinstance(k, str) or not k.isidentifier():
            raise MasilcError(f"params: parameter names are identifiers, got {k!r}")
        out[k] = finite_real(v, f"params[{k!r}]")
    return out


class Dynamics:
    """What the simulator needs of one kind of nonlinear agent.

    Subclasses give :meth:`step` and :meth:`output` on batches (the module's
    array convention); :meth:`simulate` runs a whole trial batch with them.
    ``key`` identifies the kind: agents whose dynamics have equal keys are
    simulated together, their parameters stacked.

    Attributes
    ----------
    n : int
        State dimension.
    param_names : tuple of str
        Names of the per-agent parameters (empty if none).
    """

    n: int
    param_names: tuple[str, ...] = ()

    @property
    def key(self) -> Any:
        return id(self)

    def step(self, t: int, x: np.ndarray, u: np.ndarray, params: dict) -> np.ndarray:
        """``x(t+1)`` ``(n, *batch)`` from ``x(t)`` ``(n, *batch)`` and ``u(t)`` ``batch``."""
        raise NotImplementedError

    def output(self, t: int, x: np.ndarray, params: dict) -> np.ndarray:
        """``y(t)`` ``batch`` from ``x(t)`` ``(n, *batch)``."""
        raise NotImplementedError

    def simulate(self, x0: np.ndarray, params: dict, u: np.ndarray, y: np.ndarray) -> None:
        """Noise-free outputs of a batch, written into ``y``.

        Parameters
        ----------
        x0 : ndarray, shape (m, n)
            The agents' initial states.
        params : dict of str to ndarray (m,)
        u : ndarray, shape (B, m, N)
        y : ndarray, shape (B, m, N)
            ``y[k, j, i] = y_j(i + 1)`` of trial k.
        """
        B, m, N = u.shape
        x = np.empty((self.n, B, m))
        x[:] = x0.T[:, None, :]
        with np.errstate(all="ignore"):   # a diverging agent gives inf/nan, reported at the trial boundary
            for t in range(N):
                x = self.step(t, x, u[:, :, t], params)
                y[:, :, t] = self.output(t + 1, x, params)


def _frozen(values: Mapping) -> Any:
    """A hashable copy of a mapping of parameters (arrays by shape, type and bytes), or a new
    object (equal to nothing else) if a value cannot be hashed."""
    items = []
    for k, v in sorted(values.items(), key=lambda kv: str(kv[0])):
        if isinstance(v, np.ndarray):
            v = ("array", v.shape, v.dtype.str, v.tobytes())
        items.append((k, v))
    frozen = tuple(items)
    try:
        hash(frozen)
    except TypeError:
        return object()
    return frozen


def as_state(value, n: int, shape: tuple, what: str) -> np.ndarray:
    """A returned next state (an array or a sequence of n components) as a float array ``(n, *shape)``."""
    if isinstance(value, np.ndarray) and value.shape == (n, *shape) and value.dtype == np.float64:
        return value
    if isinstance(value, (list, tuple)):
        if len(value) != n:
            raise MasilcError(f"{what}: returned {len(value)} state components, expected n = {n}")
        out = np.empty((n, *shape))
        for i, comp in enumerate(value):
            try:
                out[i] = comp
            except (ValueError, TypeError):
                raise MasilcError(f"{what}: state component {i} has shape {np.shape(comp)}, which does not "
                                  f"broadcast to the batch {shape}") from None
        return out
    try:
        arr = np.asarray(value, dtype=float)
    except (ValueError, TypeError):
        raise MasilcError(f"{what}: expected an array of shape ({n}, ...) of numbers, got "
                          f"{type(value).__name__}") from None
    if arr.ndim == 0 or arr.shape[0] != n:
        raise MasilcError(f"{what}: returned shape {arr.shape}, expected ({n}, {', '.join(map(str, shape))})")
    try:
        return np.array(np.broadcast_to(arr, (n, *shape)), dtype=float)
    except ValueError:
        raise MasilcError(f"{what}: returned shape {arr.shape}, expected ({n}, "
                          f"{', '.join(map(str, shape))})") from None


def _as_output(value, shape: tuple, what: str) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (ValueError, TypeError):
        raise MasilcError(f"{what}: expected numbers, got {type(value).__name__}") from None
    if arr.shape == shape:
        return arr
    try:
        return np.broadcast_to(arr, shape)
    except ValueError:
        raise MasilcError(f"{what}: returned shape {arr.shape}, expected {shape} (one output per trial and "
                          "agent)") from None


def rk4_hold(F: Callable, tau: float, x: np.ndarray, u, h: float, substeps: int, n: int, shape: tuple,
             what: str = "f") -> np.ndarray:
    """Integrate ``dx/dτ = F(τ, x, u)`` from ``τ`` over ``h·substeps`` with ``u`` held.

    The classical fourth-order Runge-Kutta method with ``substeps`` fixed
    steps of length ``h``: ``k1 = F(τ, x)``, ``k2 = F(τ + h/2, x + h k1/2)``,
    ``k3 = F(τ + h/2, x + h k2/2)``, ``k4 = F(τ + h, x + h k3)``,
    ``x ← x + h (k1 + 2 k2 + 2 k3 + k4)/6``.  Its global error is O(h⁴).
    """
    for s in range(substeps):
        ts = tau + s * h
        k1 = as_state(F(ts, x, u), n, shape, what)
        k2 = as_state(F(ts + 0.5 * h, x + (0.5 * h) * k1, u), n, shape, what)
        k3 = as_state(F(ts + 0.5 * h, x + (0.5 * h) * k2, u), n, shape, what)
        k4 = as_state(F(ts + h, x + h * k3, u), n, shape, what)
        x = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return x


class FunctionDynamics(Dynamics):
    """Dynamics from the user's Python functions (see the module's array convention).

    Parameters
    ----------
    f, h : callable
        ``f(t, x, u[, params])`` and ``h(t, x[, params])``; with ``dt`` given,
        ``f`` is the continuous-time right-hand side ``dx/dτ`` and is called
        with the time τ in seconds.
    n : int
        State dimension.
    param_names : tuple of str
        If non-empty, ``params`` is passed to ``f`` and ``h``.
    dt : float, optional
        Sample time of a continuous-time ``f`` (integrated by :func:`rk4_hold`).
    substeps : int
        Runge-Kutta steps per sample interval.
    key : hashable, optional
        The kind's identity, when functions made anew for each agent compute
        the same thing (:meth:`NonlinearAgent.from_nlsys`); by default the
        functions themselves, with n, the parameter names, dt and substeps.
    """

    def __init__(self, f: Callable, h: Callable, n: int, param_names: tuple[str, ...] = (),
                 dt: float | None = None, substeps: int = 1, key: Any = None):
        if not callable(f):
            raise MasilcError(f"f: expected a callable, got {type(f).__name__}")
        if not callable(h):
            raise MasilcError(f"h: expected a callable, got {type(h).__name__}")
        self.f, self.h, self.n = f, h, n
        self.param_names = tuple(param_names)
        self.dt = dt
        self.substeps = substeps
        self._key = key

    @property
    def key(self) -> Any:
        if self._key is not None:
            return self._key
        return ("function", self.f, self.h, self.n, self.param_names, self.dt, self.substeps)

    def _call_f(self, t, x, u, params):
        return self.f(t, x, u, params) if self.param_names else self.f(t, x, u)

    def step(self, t, x, u, params):
        shape = x.shape[1:]
        if self.dt is None:
            return as_state(self._call_f(t, x, u, params), self.n, shape, "f")
        h = self.dt / self.substeps
        return rk4_hold(lambda tau, xs, us: self._call_f(tau, xs, us, params), t * self.dt, x, u, h,
                        self.substeps, self.n, shape)

    def output(self, t, x, params):
        y = self.h(t, x, params) if self.param_names else self.h(t, x)
        return _as_output(y, x.shape[1:], "h")


class NonlinearAgent:
    """A nonlinear discrete-time SISO agent ``x(t+1) = f(t, x, u)``, ``y(t) = h(t, x)``.

    The nonlinear counterpart of :class:`~masilc.system.agents.LTVAgent`
    (eq. 2.1): every trial starts from ``x0`` (Assumption 3), ``f`` is
    applied for ``t = 0..N-1`` and ``h`` for ``t = 1..N``.  Agents of this
    class and LTV agents mix freely in a
    :class:`~masilc.system.simulator.MultiAgentSystem`.

    Parameters
    ----------
    f : callable
        ``f(t, x, u)`` (or ``f(t, x, u, params)`` when ``params`` is given):
        the next state, vectorised over trials and agents as in the module's
        array convention (``x`` ``(n, B, m)``, ``u`` ``(B, m)``).
    h : callable
        ``h(t, x)`` (or ``h(t, x, params)``): the output ``(B, m)``.
    x0 : array_like, shape (n,)
        The initial state; it gives the state dimension n.
    params : mapping of str to float, optional
        The agent's parameters, passed to ``f`` and ``h`` as arrays ``(m,)``
        (one value per agent of the kind), so agents that differ only in
        parameters share one vectorised call.

    Raises
    ------
    MasilcError
        If ``x0`` is not a finite vector, ``f`` or ``h`` is not callable, or
        a probe call at ``(t = 0, x0, u = 0)`` fails, returns the wrong
        shape, or a non-finite value.

    Examples
    --------
    A pendulum-like agent with a bilinear input term:

    >>> import numpy as np
    >>> agent = NonlinearAgent(lambda t, x, u: [x[0] + 0.1 * x[1], x[1] - 0.1 * np.sin(x[0]) + 0.1 * u],
    ...                        lambda t, x: x[0], x0=[0.0, 0.0])
    >>> agent.state_size
    2
    >>> agent.simulate(np.ones(3)).round(4)
    array([0.  , 0.01, 0.03])
    """

    def __init__(self, f: Callable, h: Callable, x0: ArrayLike, *, params: Mapping[str, float] | None = None):
        x0 = as_float_array(x0, "x0").reshape(-1)
        if x0.size == 0:
            raise MasilcError("x0: the state needs at least one component")
        p = _params(params)
        self._init(FunctionDynamics(f, h, x0.size, tuple(p)), x0, p)

    def _init(self, dynamics: Dynamics, x0: np.ndarray, params: dict[str, float]) -> None:
        if not isinstance(dynamics, Dynamics):
            raise MasilcError(f"dynamics: expected a Dynamics, got {type(dynamics).__name__}")
        if x0.shape != (dynamics.n,):
            raise MasilcError(f"x0: expected {dynamics.n} numbers (the state dimension n), got {x0.size}")
        if set(params) != set(dynamics.param_names):
            raise MasilcError(f"params: expected {', '.join(dynamics.param_names) or 'none'}, "
                              f"got {', '.join(params) or 'none'}")
        self._dynamics = dynamics
        self._x0 = x0.copy()
        self._params = {k: float(params[k]) for k in dynamics.param_names}
        self._probe()

    @classmethod
    def from_dynamics(cls, dynamics: Dynamics, x0: ArrayLike, params: Mapping[str, float] | None = None
                      ) -> "NonlinearAgent":
        """An agent of an existing kind (e.g. formula dynamics, :mod:`masilc.system.nonlinear_formula`)."""
        agent = cls.__new__(cls)
        agent._init(dynamics, as_float_array(x0, "x0").reshape(-1), _params(params))
        return agent

    @classmethod
    def from_continuous(cls, F: Callable, h: Callable, x0: ArrayLike, dt: float, *, substeps: int = 4,
                        params: Mapping[str, float] | None = None) -> "NonlinearAgent":
        """An agent from continuous-time dynamics ``dx/dτ = F(τ, x, u)``, sampled with a zero-order hold.

        Each sample interval ``[t dt, (t + 1) dt)`` holds ``u(t)`` and is
        integrated by the classical fourth-order Runge-Kutta method with
        ``substeps`` fixed steps of ``dt / substeps`` (:func:`rk4_hold`):
        the sampled map is ``x(t+1) = Φ_dt(x(t), u(t))`` up to an error of
        order ``(dt / substeps)⁴`` per unit time.

        Parameters
        ----------
        F : callable
            ``F(τ, x, u[, params])`` with ``τ`` in seconds, vectorised as ``f``.
        h : callable
            ``h(t, x[, params])`` with ``t`` the sample index.
        x0 : array_like, shape (n,)
        dt : float
            Sample time in seconds.
        substeps : int
            Runge-Kutta steps per sample interval.
        params : mapping, optional
        """
        x0 = as_float_array(x0, "x0").reshape(-1)
        if x0.size == 0:
            raise MasilcError("x0: the state needs at least one component")
        dt = finite_real(dt, "dt (sample time)", positive=True)
        substeps = positive_int(substeps, "substeps", maximum=10_000)
        p = _params(params)
        return cls.from_dynamics(FunctionDynamics(F, h, x0.size, tuple(p), dt=dt, substeps=substeps), x0, p)

    @classmethod
    def from_nlsys(cls, sys: Any, dt: float | None = None, *, x0: ArrayLike | None = None, substeps: int = 10,
                   params: Mapping[str, Any] | None = None) -> "NonlinearAgent":
        """An agent from a python-control nonlinear system (``control.nlsys``, extra ``masilc[control]``).

        See :func:`masilc.system.statespace.nlsys_agent_functions`: a
        discrete system is used as it is (its ``updfcn`` is ``f``), a
        continuous one is integrated over ``dt`` with the input held
        (classical Runge-Kutta, ``substeps`` steps per sample).

        Agents made from the same ``sys`` object with the same ``dt`` and
        ``substeps`` are one kind, simulated together (one call of
        ``updfcn`` per Runge-Kutta stage for all their trials, when it is
        written with elementwise numpy operations): the float values among
        the system's ``params`` updated by ``params`` are per-agent
        parameters, passed to ``updfcn`` and ``outfcn`` as arrays over the
        batch, and every other value must be equal.  Make ``sys`` once, not
        in a loop over agents.

        Parameters
        ----------
        sys : control.NonlinearIOSystem
        dt : float, optional
            Sample time (needed for a continuous system).
        x0 : array_like, shape (n,), optional
            Initial state (zeros by default).
        substeps : int
            Runge-Kutta steps per sample (continuous systems).
        params : mapping, optional
            Updates of the system's ``params`` for this agent.
        """
        if params is not None and not isinstance(params, Mapping):
            raise MasilcError(f"params: expected a mapping of names to values, got {type(params).__name__}")
        merged = {**dict(getattr(sys, "params", None) or {}), **dict(params or {})}
        per_agent = _params({k: v for k, v in merged.items() if isinstance(k, str) and k.isidentifier()
                             and isinstance(v, (float, np.floating))})
        F, h, n, sample, continuous = nlsys_agent_functions(sys, dt, params=params, per_agent=tuple(per_agent))
        x0 = np.zeros(n) if x0 is None else as_float_array(x0, "x0").reshape(-1)
        fixed = {k: v for k, v in merged.items() if k not in per_agent}
        if continuous:
            substeps = positive_int(substeps, "substeps", maximum=10_000)
        else:
            substeps = 1
        key = ("nlsys", sys, _frozen(fixed), tuple(per_agent), sample, substeps, continuous)
        dyn = FunctionDynamics(F, h, n, tuple(per_agent), dt=sample if continuous else None, substeps=substeps,
                               key=key)
        return cls.from_dynamics(dyn, x0, per_agent)

    def _probe(self) -> None:
        """Call f and h once at (t = 0, x0, u = 0) and check what they return."""
        dyn, n = self._dynamics, self._dynamics.n
        x = self._x0.reshape(n, 1, 1).copy()
        p = {k: np.array([v]) for k, v in self._params.items()}
        try:
            with np.errstate(all="ignore"):
                xn = dyn.step(0, x, np.zeros((1, 1)), p)
                y = dyn.output(1, xn, p)
                y0 = dyn.output(0, x, p)
        except MasilcError as exc:
            raise MasilcError(f"nonlinear agent: at t = 0, x0, u = 0: {exc}") from None
        except Exception as exc:   # the user's function failed: say where, not a traceback
            raise MasilcError(f"nonlinear agent: calling f or h at t = 0, x0, u = 0 failed: "
                              f"{type(exc).__name__}: {exc}") from None
        if xn.shape != (n, 1, 1):
            raise MasilcError(f"nonlinear agent: f returned shape {xn.shape}, expected ({n}, 1, 1)")
        for what, v in (("f(0, x0, 0)", xn), ("h(1, f(0, x0, 0))", y), ("h(0, x0)", y0)):
            if not np.all(np.isfinite(v)):
                raise MasilcError(f"nonlinear agent: {what} is not finite ({np.ravel(v)[~np.isfinite(np.ravel(v))][0]})")

    @property
    def state_size(self) -> int:
        """The state dimension n."""
        return self._dynamics.n

    @property
    def x0(self) -> np.ndarray:
        """The initial state ``(n,)`` (a copy)."""
        return self._x0.copy()

    @property
    def params(self) -> dict[str, float]:
        """The agent's parameters (a copy)."""
        return dict(self._params)

    @property
    def dynamics(self) -> Dynamics:
        """The kind: agents with equal ``dynamics.key`` are simulated together."""
        return self._dynamics

    def simulate(self, u: ArrayLike) -> np.ndarray:
        """Noise-free outputs ``(N,)`` of one trial with input ``u`` ``(N,)`` (or ``(B, N)`` -> ``(B, N)``)."""
        u = as_float_array(u, "u", ndim=(1, 2))
        single = u.ndim == 1
        U = u[None, None, :] if single else u[:, None, :]
        y = np.empty(U.shape)
        p = {k: np.array([v]) for k, v in self._params.items()}
        self._dynamics.simulate(self._x0[None, :], p, np.ascontiguousarray(U), y)
        return y[0, 0] if single else y[:, 0]

    def __repr__(self) -> str:
        return f"NonlinearAgent(n={self.state_size})"
