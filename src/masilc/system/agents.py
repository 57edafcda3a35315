"""Linear discrete time-varying SISO agents (eq. 2.1).

Array convention (used across masilc)
-------------------------------------
* ``A`` is stacked over time as ``(N, n, n)`` with ``A[t]`` the matrix at
  ``t = 0..N-1``; ``b`` as ``(N, n)`` for ``t = 0..N-1``.
* ``c`` is stacked as ``(N, n)`` with ``c[i]`` the row vector at time
  ``t = i + 1`` (outputs live on ``t = 1..N``).
* Signals of one agent are ``(N,)``: ``u[t]`` for ``t = 0..N-1`` and
  ``y[i] = y(i + 1)``; signals of M agents are ``(M, N)``; batches of trials
  add a leading axis ``(B, M, N)``.
* The lifted matrix ``G`` of eq. 3.1 is ``(N, N)`` lower triangular with
  ``G[i, s] = c(i+1) Φ(i+1, s+1) b(s)`` and diagonal ``c(t+1) b(t)`` (the IOCPs).
"""

from __future__ import annotations

from typing import Any, Callable, Union

import numpy as np
from numpy.typing import ArrayLike

from masilc._validation import as_float_array, check_shape, finite_real, positive_int
from masilc.errors import MasilcError
from masilc.system.statespace import discretise, statespace_matrices, statespace_stacks

__all__ = ["LTVAgent"]

#: What A, b and c may be: a constant, a time stack, or a function of t.
TimeSpec = Union[ArrayLike, Callable[[int], ArrayLike]]


class _TimeSpec:
    """One of A, b, c given as a constant, a time stack or a callable of t."""

    def __init__(self, value, name: str, kind: str, n: int | None = None):
        self.name = name
        self.kind = kind  # "matrix" (n x n), "column" (n,), "row" (n,)
        if callable(value):
            self.fn, self.const, self.stack = value, None, None
            return
        self.fn = None
        arr = as_float_array(value, name)
        if kind == "matrix":
            if arr.ndim == 2:
                self.const, self.stack = check_shape(arr, (arr.shape[0], arr.shape[0]), name), None
            elif arr.ndim == 3:
                self.const, self.stack = None, check_shape(arr, (None, arr.shape[1], arr.shape[1]), name)
            else:
                raise MasilcError(f"{name}: expected (n, n) or stacked (N, n, n), got shape {arr.shape}")
            return
        if arr.ndim == 1:
            self.const, self.stack = arr, None
        elif arr.ndim == 2:
            # (n, 1) for b or (1, n) for c is a constant vector; otherwise a stack (N, n).
            # A b of shape (N, 1), N > 1, with n = 1 is a stack.
            lead = arr.shape[1] if kind == "column" else arr.shape[0]
            if lead == 1 and not (kind == "column" and n == 1 and arr.shape[0] > 1):
                self.const, self.stack = arr.reshape(-1), None
            else:
                self.const, self.stack = None, arr
        else:
            raise MasilcError(f"{name}: expected (n,) or stacked (N, n), got shape {arr.shape}")

    @property
    def size(self) -> int | None:
        if self.const is not None:
            return self.const.shape[0]
        if self.stack is not None:
            return self.stack.shape[-1]
        return None

    def materialize(self, times: np.ndarray, n: int) -> np.ndarray:
        """Stack the values at ``times``; shape ``(len(times), n, n)`` or ``(len(times), n)``."""
        horizon = len(times)
        elem = (n, n) if self.kind == "matrix" else (n,)
        if self.const is not None:
            check_shape(self.const, elem, self.name)
            return np.broadcast_to(self.const, (horizon, *elem)).copy()
        if self.stack is not None:
            if self.stack.shape[0] != horizon:
                raise MasilcError(
                    f"{self.name}: stacked over {self.stack.shape[0]} time steps but the horizon is N = {horizon}"
                )
            return check_shape(self.stack, (horizon, *elem), self.name).copy()
        out = np.empty((horizon, *elem))
        for i, t in enumerate(times):
            val = np.asarray(as_float_array(self.fn(int(t)), f"{self.name}({t})"))
            if self.kind != "matrix":
                val = val.reshape(-1) if val.ndim == 2 and 1 in val.shape else val
            out[i] = check_shape(val, elem, f"{self.name}({t})")
        return out


class LTVAgent:
    """A linear discrete time-varying SISO agent, eq. 2.1.

    ``x(t+1) = A(t) x(t) + b(t) u(t)`` for ``t = 0..N-1`` and
    ``y(t) = c(t) x(t)`` for ``t = 1..N``, from the same initial state ``x0``
    in every trial (Assumption 3).

    Parameters
    ----------
    A : array_like or callable
        ``(n, n)`` constant, ``(N, n, n)`` stacked for ``t = 0..N-1``, or a
        callable ``A(t) -> (n, n)``.
    b : array_like or callable
        ``(n,)`` constant, ``(N, n)`` stacked for ``t = 0..N-1``, or ``b(t)``.
    c : array_like or callable
        ``(n,)`` constant, ``(N, n)`` stacked with row ``i`` at ``t = i + 1``,
        or ``c(t)`` called for ``t = 1..N``.
    x0 : array_like, optional
        ``(n,)`` initial state, zeros by default.

    Examples
    --------
    >>> import numpy as np
    >>> agent = LTVAgent(A=[[0.5]], b=[1.0], c=lambda t: [2.0 + t])
    >>> G = agent.lifted(3)
    >>> np.diag(G)          # the IOCPs c(t+1) b(t)
    array([3., 4., 5.])
    """

    def __init__(self, A: TimeSpec, b: TimeSpec, c: TimeSpec, x0: ArrayLike | None = None) -> None:
        self._A = _TimeSpec(A, "A", "matrix")
        n = self._A.size
        if n is None:
            n = as_float_array(self._A.fn(0), "A(0)", ndim=2).shape[0]
        self._b = _TimeSpec(b, "b", "column", n)
        self._c = _TimeSpec(c, "c", "row", n)
        sizes = {s.name: s.size for s in (self._A, self._b, self._c) if s.size is not None}
        sizes.setdefault("A", n)
        if len(set(sizes.values())) != 1:
            raise MasilcError(f"inconsistent state sizes: {', '.join(f'{k} gives n = {v}' for k, v in sizes.items())}")
        self._n = next(iter(sizes.values()))
        if x0 is None:
            self._x0 = np.zeros(self._n)
        else:
            self._x0 = check_shape(as_float_array(x0, "x0").reshape(-1), (self._n,), "x0")

    @classmethod
    def from_continuous(cls, A: ArrayLike, B: ArrayLike, C: ArrayLike, dt: float, x0: ArrayLike | None = None,
                        method: str = "zoh") -> "LTVAgent":
        """Discretise a continuous LTI agent ``dx/dt = A x + B u, y = C x``.

        Zero-order hold by default, as in Example 3 (eq. 5.9 -> eq. 5.10).

        Parameters
        ----------
        A, B, C : array_like
            ``(n, n)``, ``(n,)`` or ``(n, 1)``, ``(n,)`` or ``(1, n)``.
        dt : float
            Sample time ``Ts`` > 0.
        method : str
            Any method of :func:`scipy.signal.cont2discrete` ("zoh", "foh", "bilinear", ...).
        """
        A = as_float_array(A, "A", ndim=2)
        n = A.shape[0]
        check_shape(A, (n, n), "A")
        B = check_shape(as_float_array(B, "B").reshape(-1), (n,), "B")
        C = check_shape(as_float_array(C, "C").reshape(-1), (n,), "C")
        dt = finite_real(dt, "dt (sample time)", positive=True)
        Ad, Bd, Cd = discretise(A, B[:, None], C[None, :], dt, method)
        return cls(Ad, Bd.reshape(-1), Cd.reshape(-1), x0=x0)

    @classmethod
    def from_statespace(cls, sys: Any, dt: float | None = None, *, x0: ArrayLike | None = None,
                        method: str = "zoh") -> "LTVAgent":
        """An agent from a python-control or scipy model, or from per-time models (LTV).

        Parameters
        ----------
        sys : model or sequence of models
            A python-control ``StateSpace``/``TransferFunction`` (extra
            ``masilc[control]``) or a scipy ``StateSpace``/``lti``/``dlti``,
            SISO with ``D = 0``.  Discrete models (python-control ``dt > 0``
            or ``True``, scipy ``dlti``) are used as they are; continuous ones
            are discretised at ``dt`` (zero-order hold by default, as
            eq. 5.9 -> eq. 5.10).  A list of N + 1 models, one per sample
            ``t = 0..N``, gives a time-varying agent: ``A(t)``, ``b(t)`` from
            models ``0..N-1`` and ``c(t)`` from models ``1..N``.
        dt : float, optional
            Sample time; required for continuous models, checked against a
            discrete model's own.
        x0 : array_like, optional
            ``(n,)`` initial state, zeros by default.
        method : str
            Discretisation method of :func:`scipy.signal.cont2discrete`.

        Raises
        ------
        MasilcError
            A MIMO model, a nonzero D, a continuous model without ``dt``,
            or a model that is neither python-control's nor scipy's.

        Examples
        --------
        >>> from scipy import signal
        >>> agent = LTVAgent.from_statespace(signal.dlti([1.0], [1.0, -0.5], dt=0.1))
        >>> agent.iocp(3)        # c b of y(z)/u(z) = 1 / (z - 0.5)
        array([1., 1., 1.])
        """
        if isinstance(sys, (list, tuple)):
            A, b, c = statespace_stacks(sys, dt, method=method)
        else:
            A, b, c = statespace_matrices(sys, dt, method=method)
        return cls(A, b, c, x0=x0)

    @property
    def state_size(self) -> int:
        """The state dimension n."""
        return self._n

    @property
    def x0(self) -> np.ndarray:
        """The initial state ``(n,)`` (a copy)."""
        return self._x0.copy()

    def matrices(self, horizon: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``A (N, n, n)``, ``b (N, n)`` and ``c (N, n)`` stacked over the horizon."""
        N = positive_int(horizon, "horizon N")
        A = self._A.materialize(np.arange(N), self._n)
        b = self._b.materialize(np.arange(N), self._n)
        c = self._c.materialize(np.arange(1, N + 1), self._n)
        return A, b, c

    def lifted(self, horizon: int) -> np.ndarray:
        """The lifted matrix ``G`` of eq. 3.1, ``(N, N)`` lower triangular.

        Built by propagating each input column forward in time; only for
        analysis, the simulator never builds it.
        """
        A, b, c = self.matrices(horizon)
        N = A.shape[0]
        G = np.zeros((N, N))
        X = np.zeros((self._n, N))  # column s: Φ(t, s+1) b(s) for the current t
        for t in range(N):
            X[:, t] = b[t]
            G[t, : t + 1] = c[t] @ X[:, : t + 1]
            if t + 1 < N:
                X[:, : t + 1] = A[t + 1] @ X[:, : t + 1]
        return G

    def iocp(self, horizon: int) -> np.ndarray:
        """The true IOCPs ``c(t+1) b(t)``, ``t = 0..N-1`` (for checking only)."""
        _, b, c = self.matrices(horizon)
        return np.einsum("ti,ti->t", c, b)

    def __repr__(self) -> str:
        return f"LTVAgent(n={self._n})"
