"""Agents from the linear models users already have: python-control and scipy.

:func:`discretise` samples a continuous ``(A, B, C)`` (zero-order hold or any
method of scipy's ``cont2discrete``); :func:`statespace_matrices` turns one
model into the ``(A, b, c)`` of an agent of eq. 2.1 (``x(t+1) = A x(t) + b u(t)``, ``y(t) = c x(t)``):

* a python-control ``StateSpace`` or ``TransferFunction`` (extra
  ``masilc[control]``): discrete when its ``dt`` is a number > 0 or
  ``True``, continuous when ``dt == 0``;
* a scipy ``StateSpace``, ``lti`` or ``dlti`` (any of its forms: state
  space, transfer function, zeros-poles-gain): discrete when it is a
  ``dlti``, continuous otherwise.

Discrete models are used as they are; continuous ones are discretised at
the sample time ``dt`` (zero-order hold by default, as Example 3's
eq. 5.9 -> eq. 5.10).  Only SISO models without direct feedthrough fit
eq. 2.1 (the IOCP is ``c(t+1) b(t)``, not ``D``); anything else is refused
with a :class:`~masilc.errors.MasilcError` naming what is wrong.

:func:`nlsys_agent_functions` does the same for python-control's
nonlinear systems (``control.nlsys``), the functions of a
:class:`~masilc.system.nonlinear.NonlinearAgent`.

python-control is not imported here: models are recognised by their
attributes, so masilc runs without it.
"""

from __future__ import annotations

import math
from typing import Any, Sequence

import numpy as np

from masilc._validation import finite_real
from masilc.errors import MasilcError

__all__ = ["discretise", "statespace_matrices", "statespace_stacks", "nlsys_agent_functions"]


def discretise(A: np.ndarray, B: np.ndarray, C: np.ndarray, dt: float, method: str = "zoh"):
    """``(A_d, B_d, C_d)`` of :func:`scipy.signal.cont2discrete` for ``(A, B, C, 0)`` at sample time ``dt``.

    ``A`` is ``(n, n)``, ``B`` ``(n, 1)``, ``C`` ``(1, n)``.  The zero-order hold is
    computed as cont2discrete computes it, ``exp(dt [[A, B], [0, 0]])`` (eq. 5.9 ->
    eq. 5.10), with scipy.linalg alone (scipy.signal takes ~0.5 s to import); the other
    methods go through cont2discrete.
    """
    if method == "zoh":
        from scipy.linalg import expm   # start-up: scipy.linalg is not loaded to read or check a scenario

        n, m = A.shape[0], B.shape[1]
        em = np.vstack((np.hstack((A, B)), np.zeros((m, n + m))))
        ms = expm(dt * em)[:n, :]
        return ms[:, :n], ms[:, n:], C
    from scipy.signal import cont2discrete  # start-up: scipy.signal is slow to import

    try:
        Ad, Bd, Cd, _, _ = cont2discrete((A, B, C, np.zeros((1, 1))), dt, method=method)
    except ValueError as exc:
        raise MasilcError(f"method: {exc}") from None
    return Ad, Bd, Cd


def _is_scipy(sys: Any) -> bool:
    from scipy.signal import dlti, lti   # start-up: scipy.signal is slow to import

    return isinstance(sys, (lti, dlti))


def _is_control(sys: Any) -> bool:
    return type(sys).__module__.split(".")[0] == "control" and hasattr(sys, "dt")


def _describe(sys: Any) -> str:
    return f"{type(sys).__module__.split('.')[0]}.{type(sys).__name__}"


def _arrays(sys: Any, name: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float | None]:
    """(A, B, C, D, dt) with dt None for a continuous model, 0.0 for a discrete one of unknown dt."""
    if _is_scipy(sys):
        from scipy.signal import dlti   # start-up: scipy.signal is slow to import

        ss = sys if hasattr(sys, "A") else sys.to_ss()
        dt = None
        if isinstance(sys, dlti):
            dt = 0.0 if sys.dt is True or sys.dt is None else float(sys.dt)
        return (np.atleast_2d(ss.A), np.atleast_2d(ss.B), np.atleast_2d(ss.C), np.atleast_2d(ss.D), dt)
    if _is_control(sys):
        if hasattr(sys, "updfcn") and not hasattr(sys, "A"):
            raise MasilcError(f"{name}: {_describe(sys)} is a nonlinear system; make it an agent with "
                              "NonlinearAgent.from_nlsys")
        if not all(hasattr(sys, a) for a in "ABCD"):
            # optional: the control extra
            import control  # a TransferFunction: convert with python-control itself

            sys = control.ss(sys)
        raw = sys.dt
        if raw is None:
            raise MasilcError(f"{name}: {_describe(sys)} has an unspecified timebase (dt = None); "
                              "set dt = 0 (continuous) or the sample time")
        if raw is True:
            dt: float | None = 0.0
        elif float(raw) == 0.0:
            dt = None
        else:
            dt = float(raw)
        return (np.atleast_2d(np.asarray(sys.A, dtype=float)), np.atleast_2d(np.asarray(sys.B, dtype=float)),
                np.atleast_2d(np.asarray(sys.C, dtype=float)), np.atleast_2d(np.asarray(sys.D, dtype=float)), dt)
    raise MasilcError(f"{name}: expected a python-control StateSpace/TransferFunction or a scipy StateSpace, "
                      f"lti or dlti; got {type(sys).__name__}")


def statespace_matrices(sys: Any, dt: float | None = None, *, method: str = "zoh",
                        name: str = "sys") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The discrete ``A (n, n)``, ``b (n,)`` and ``c (n,)`` of one SISO model.

    Parameters
    ----------
    sys : control.StateSpace, control.TransferFunction, scipy.signal.lti or scipy.signal.dlti
        The model; see the module doc for which are discrete.
    dt : float, optional
        Sample time.  Required for a continuous model (it is discretised
        with ``method``); for a discrete model with a known sample time it
        must agree with it, and is otherwise ignored.
    method : str
        Discretisation of a continuous model, any method of
        :func:`scipy.signal.cont2discrete` ("zoh", "foh", "bilinear", ...).
    name : str
        How the model is called in error messages.

    Raises
    ------
    MasilcError
        Not SISO, a nonzero feedthrough D, a continuous model without dt,
        or a dt that contradicts the model's own.
    """
    A, B, C, D, sys_dt = _arrays(sys, name)
    n = A.shape[0]
    if A.shape != (n, n) or n == 0:
        raise MasilcError(f"{name}: A must be square with at least one state, got shape {A.shape}")
    if B.shape[1] != 1 or C.shape[0] != 1:
        raise MasilcError(f"{name}: masilc agents are SISO (eq. 2.1) but {_describe(sys)} has "
                          f"{B.shape[1]} input(s) and {C.shape[0]} output(s)")
    if np.any(D != 0):
        raise MasilcError(f"{name}: direct feedthrough D = {D.ravel()[0]:g} is not part of eq. 2.1 "
                          "(y(t) = c(t) x(t)); give a model with D = 0")
    if dt is not None:
        dt = finite_real(dt, "dt (sample time)", positive=True)
    if sys_dt is None:   # continuous
        if dt is None:
            raise MasilcError(f"{name}: {_describe(sys)} is continuous; give the sample time dt to discretise it")
        Ad, Bd, Cd = discretise(A, B, C, dt, method)
        return np.asarray(Ad, float), np.asarray(Bd, float).reshape(-1), np.asarray(Cd, float).reshape(-1)
    if dt is not None and sys_dt > 0 and not np.isclose(dt, sys_dt, rtol=1e-12, atol=0):
        raise MasilcError(f"{name}: {_describe(sys)} is discrete with dt = {sys_dt:g}, but dt = {dt:g} was given")
    return A.astype(float), B.astype(float).reshape(-1), C.astype(float).reshape(-1)


def statespace_stacks(models: Sequence[Any], dt: float | None = None, *,
                      method: str = "zoh") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Time stacks of a linear time-varying agent from N + 1 per-time models.

    ``models[t]`` is the model at sample ``t = 0..N``: ``A(t)`` and
    ``b(t)`` come from models ``0..N-1`` and ``c(t)`` from models ``1..N``
    (eq. 2.1: outputs live on ``t = 1..N``), so model 0's C and model N's
    A and B are not used.  Returns ``A (N, n, n)``, ``b (N, n)`` and
    ``c (N, n)`` with ``c[i]`` at ``t = i + 1``, the stacks
    :class:`~masilc.LTVAgent` takes.
    """
    models = list(models)
    if len(models) < 2:
        raise MasilcError(f"models: a time-varying agent needs N + 1 >= 2 per-time models (t = 0..N), "
                          f"got {len(models)}")
    mats = [statespace_matrices(m, dt, method=method, name=f"models[{t}]") for t, m in enumerate(models)]
    sizes = {m[0].shape[0] for m in mats}
    if len(sizes) != 1:
        raise MasilcError(f"models: the per-time models have different state sizes {sorted(sizes)}")
    A = np.array([m[0] for m in mats[:-1]])
    b = np.array([m[1] for m in mats[:-1]])
    c = np.array([m[2] for m in mats[1:]])
    return A, b, c


def _nlsys_call(fn, n_out: int, what: str, vectorised: bool):
    """``fn(τ, x, u, params)`` of python-control on masilc's batches ``x (n, *batch)``, ``u batch``.

    A vectorised function gets ``x`` as ``(n, P)`` and ``u`` as ``(1, P)``
    (P = the batch size) in one call, and each per-agent parameter as an
    array ``(P,)``; otherwise it is called once per trial and agent with
    ``x (n,)``, ``u (1,)`` and that agent's parameters as numbers, as
    python-control calls it.  ``per_agent`` maps names to arrays that
    broadcast to the batch (one value per agent: ``(m,)`` against ``(B, m)``).
    """
    last: list = [None]   # (shape, the per-agent arrays, their columns): a simulation passes the same arrays

    def columns_of(per_agent, shape, P):
        arrays = tuple(per_agent.values())
        entry = last[0]       # read once: another thread may replace it
        if entry is not None and entry[0] == shape and len(entry[1]) == len(arrays) \
                and all(a is b for a, b in zip(entry[1], arrays)):
            return entry[2]
        columns = {k: np.broadcast_to(v, shape).reshape(P) for k, v in per_agent.items()}
        for c in columns.values():
            c.flags.writeable = False   # shared by the calls: a function may not change them in place
        last[0] = (shape, arrays, columns)
        return columns

    def call(tau, x, u, params, per_agent):
        shape = x.shape[1:]
        P = math.prod(shape)
        X = x.reshape(x.shape[0], P)
        if isinstance(u, np.ndarray) and u.shape == shape:
            U = u.reshape(1, P).view()
            U.flags.writeable = False   # it may be a view of the caller's inputs
        else:
            U = np.broadcast_to(u, shape).reshape(1, P)
        columns = columns_of(per_agent, shape, P) if per_agent else {}
        if vectorised:
            out = np.asarray(fn(tau, X, U, {**params, **columns}), dtype=float).reshape(n_out, P)
        else:
            out = np.empty((n_out, P))
            for p in range(P):
                q = {**params, **{k: float(v[p]) for k, v in columns.items()}} if columns else params
                out[:, p] = np.asarray(fn(tau, X[:, p].copy(), U[:, p].copy(), q), dtype=float).reshape(-1)
        return out.reshape(n_out, *shape)[0] if what == "outfcn" else out.reshape(n_out, *shape)
    return call


def _vectorises(fn, n: int, n_out: int, params: dict, t0: float, per_agent: Sequence[str] = ()) -> bool:
    """True if ``fn`` applied to a batch (n, P) gives, column by column, what it gives per point.

    The per-agent parameters (names in ``params``) take three distinct values
    near their own, as arrays in the batch call and one by one in the point
    calls, so a function that is elementwise in the state but not in those
    parameters is called point by point."""
    rng = np.random.default_rng(12345)
    X = rng.uniform(-1.0, 1.0, (n, 3))
    U = rng.uniform(-1.0, 1.0, (1, 3))
    spread = np.array([0.0, 1e-3, -1e-3])
    columns = {k: params[k] * (1.0 + spread) + spread for k in per_agent}
    try:
        with np.errstate(all="ignore"):
            batch = np.asarray(fn(t0, X, U, {**params, **columns}), dtype=float)
            if batch.size != n_out * 3:
                return False
            batch = batch.reshape(n_out, 3)
            single = np.stack([np.asarray(fn(t0, X[:, p].copy(), U[:, p].copy(),
                                             {**params, **{k: float(v[p]) for k, v in columns.items()}}),
                                          dtype=float).reshape(-1)
                               for p in range(3)], axis=1)
    except Exception:   # any failure on a batch means: call it point by point
        return False
    return single.shape == batch.shape and bool(np.allclose(batch, single, rtol=1e-12, atol=1e-300, equal_nan=True))


def nlsys_agent_functions(sys: Any, dt: float | None = None, *, params=None, per_agent: Sequence[str] = ()):
    """``(F, h, n, dt, continuous)`` of a python-control ``NonlinearIOSystem`` for a
    :class:`~masilc.system.nonlinear.NonlinearAgent`.

    Parameters
    ----------
    sys : control.NonlinearIOSystem
        SISO (one input, one output) with an output that does not depend on
        the input (no direct feedthrough, as eq. 2.1).  ``updfcn(t, x, u,
        params)`` and ``outfcn(t, x, u, params)`` are called with the
        system's ``params`` updated by ``params``.
    dt : float, optional
        Sample time.  A discrete system (``sys.dt`` > 0 or True) is used as it
        is: ``x(t+1) = updfcn(t·dt, x(t), u(t))``, time in the system's units
        (``t`` itself when ``sys.dt`` is True); ``dt`` must agree with its
        own.  A continuous system (``sys.dt == 0``) needs ``dt``: its
        ``updfcn`` is the right-hand side ``dx/dτ`` integrated over each
        sample with the input held (:func:`masilc.system.nonlinear.rk4_hold`).
    per_agent : sequence of str
        Names among ``params`` whose values are given at each call instead,
        one per agent (``F`` and ``h`` then take a fourth argument, a mapping
        of these names to arrays ``(m,)``): agents of one system that differ
        only in these parameters are simulated together.  The values in
        ``params`` serve the probe calls.

    Returns
    -------
    F : callable
        ``F(τ, x, u)`` (``F(τ, x, u, values)`` with ``per_agent``) on batches
        (``x (n, *batch)``): the next state of a discrete system, the
        derivative of a continuous one.
    h : callable
        ``h(t, x)`` (``h(t, x, values)``): the output at sample ``t`` (time ``t·dt``).
    n : int
    dt : float
        The sample time (1.0 for a discrete system with ``dt = True``).
    continuous : bool

    Notes
    -----
    Functions written with elementwise numpy operations on ``x[i]`` and
    ``u[0]`` are called once per time step for all trials and agents (a
    probe on three random points checks that a batch call gives what
    point-by-point calls give); any other function is called point by
    point, which is correct but slower.
    """
    if type(sys).__module__.split(".")[0] != "control" or not hasattr(sys, "updfcn"):
        raise MasilcError(f"sys: expected a python-control NonlinearIOSystem (control.nlsys), "
                          f"got {type(sys).__name__}")
    if sys.ninputs != 1 or sys.noutputs != 1:
        raise MasilcError(f"sys: masilc agents are SISO (eq. 2.1) but {_describe(sys)} has {sys.ninputs} input(s) "
                          f"and {sys.noutputs} output(s)")
    n = int(sys.nstates)
    if n < 1:
        raise MasilcError(f"sys: {_describe(sys)} has no states; eq. 2.1 needs at least one")
    p = dict(getattr(sys, "params", {}) or {})
    if params is not None:
        p.update(dict(params))
    raw = sys.dt
    if raw is None:
        raise MasilcError(f"sys: {_describe(sys)} has an unspecified timebase (dt = None); "
                          "set dt = 0 (continuous) or the sample time")
    continuous = raw is not True and float(raw) == 0.0
    if dt is not None:
        dt = finite_real(dt, "dt (sample time)", positive=True)
    if continuous:
        if dt is None:
            raise MasilcError(f"sys: {_describe(sys)} is continuous; give the sample time dt to integrate it")
        sample = dt
    else:
        sample = 1.0 if raw is True else float(raw)
        if dt is not None and raw is not True and not np.isclose(dt, sample, rtol=1e-12, atol=0):
            raise MasilcError(f"sys: {_describe(sys)} is discrete with dt = {sample:g}, but dt = {dt:g} was given")
    outfcn = sys.outfcn
    if outfcn is None:
        def outfcn(t, x, u, params):
            return x[:1]
    # the output must not depend on the input (y(t) = h(t, x(t)), eq. 2.1)
    rng = np.random.default_rng(54321)
    xp = rng.uniform(-1.0, 1.0, n)
    try:
        with np.errstate(all="ignore"):
            y0 = np.asarray(outfcn(0.0, xp, np.zeros(1), p), dtype=float).reshape(-1)
            y1 = np.asarray(outfcn(0.0, xp, np.ones(1), p), dtype=float).reshape(-1)
    except Exception as exc:
        raise MasilcError(f"sys: calling its output function failed: {type(exc).__name__}: {exc}") from None
    if not np.array_equal(y0, y1, equal_nan=True):
        raise MasilcError(f"sys: the output of {_describe(sys)} depends on the input (direct feedthrough), "
                          "which is not part of eq. 2.1 (y(t) = h(t, x(t)))")
    per_agent = tuple(per_agent)
    for k in per_agent:
        if k not in p:
            raise MasilcError(f"params: the per-agent parameter {k!r} has no value")
    upd = _nlsys_call(sys.updfcn, n, "updfcn", _vectorises(sys.updfcn, n, n, p, 0.0, per_agent))
    out = _nlsys_call(outfcn, 1, "outfcn", _vectorises(outfcn, n, 1, p, 0.0, per_agent))
    fixed = {k: v for k, v in p.items() if k not in per_agent}
    scale = 1.0 if continuous else sample    # F's first argument: τ in seconds, or the sample index
    if per_agent:
        def F(tau, x, u, values):
            return upd(tau * scale, x, u, fixed, values)

        def h(t, x, values):
            return out(t * sample, x, np.zeros(x.shape[1:]), fixed, values)
    else:
        def F(tau, x, u):
            return upd(tau * scale, x, u, fixed, {})

        def h(t, x):
            return out(t * sample, x, np.zeros(x.shape[1:]), fixed, {})
    return F, h, n, sample, continuous
