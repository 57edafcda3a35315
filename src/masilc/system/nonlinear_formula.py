"""Nonlinear agents written as formulas (the ``[[agents]] nonlinear`` table of scenario files).

An agent is given by ``n`` update formulas and one output formula in the
variables ``t``, ``x1..xn``, ``u``, ``dt`` (when given) and named
parameters, parsed by the safe evaluator (:class:`masilc.formula.Formula`:
no :func:`eval` of the text, a strict whitelist of numbers, names,
``+ - * / **`` and a few functions):

* discrete: ``x = ["x1 + dt*x2", ...]`` gives ``x_i(t+1)``;
* continuous: ``dx = ["x2", ...]`` gives ``dx_i/dτ`` (τ in seconds), integrated
  over each sample interval of ``dt`` seconds with the input held, by the
  classical fourth-order Runge-Kutta method with ``substeps`` fixed steps
  (``t`` is then the time in samples, ``τ/dt``, fractional inside a step);
* ``y = "x1"`` gives ``y(t)`` from the state (it may not use ``u``: eq. 2.1
  has no direct feedthrough).

Compilation
-----------
The validated formula trees are written once, by
:meth:`masilc.formula.Formula.render`, into the source of one function per
kind that runs a whole batch of trials.  The source contains nothing but
what the whitelist allowed (float literals, the generated variable names,
``+ - * /``, and calls of ``np.power`` and the whitelisted numpy functions),
and is compiled in a namespace without builtins.  Two versions are made of
the same statements:

* numpy: the loop runs over time, each statement on arrays ``(B, m)`` of all
  trials and agents of the kind;
* numba (``masilc[fast]``), interleaved: the loop runs over (trial, agent)
  pairs shared among threads, :data:`LANES` at a time, and over time inside
  with the state in scalars, the pairs' statements interleaved (each
  recursion waits on its own last step; independent ones overlap).  The
  kernel of discrete kinds;
* numba, blocked (continuous kinds): :data:`BLOCK` pairs at a time, the
  loops over them innermost and vectorised, the kernel's own tanh, sin and
  cos in vectorised loops of their own and the calls that go to libm in
  scalar ones (:meth:`FormulaDynamics._source_blocked`); the same
  operations per pair as the interleaved kernel, so the same bits.

A numba kernel is compiled on first use (a few seconds) and kept for the
process and, as a generated module file in :func:`cache_dir` that numba
caches, for later processes; it is used for batches of at least
:data:`COMPILED_MIN_WORK` agent-steps (or whenever the system's backend is
``"numba"``).

Both evaluate the same expressions in the same order; their outputs agree
to rounding (the compiled kernel computes tanh, sin and cos itself, within
3 ulp of libm's, where the numpy version calls numpy's).  Every NaN the
compiled kernels write is numpy's ``nan`` (the sign and payload of a NaN
depend on the order the compiler gives commutative operations).  Floating-point exceptions are not raised: a state that
overflows or a formula that fails (a log of a negative number) gives
inf/nan, which the trial boundary reports with the trial and the agent.
"""

from __future__ import annotations

import hashlib
import importlib.util
import keyword
import os
import re
import sys
import threading
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from masilc._validation import finite_real, positive_int
from masilc.errors import MasilcError
from masilc.formula import FUNCTIONS, Formula, FormulaError
from masilc.system import _kernel
from masilc.system.nonlinear import Dynamics, as_state, rk4_hold

__all__ = ["FormulaDynamics", "COMPILED_MIN_WORK", "LANES", "BLOCK", "LAYOUTS", "RESERVED", "MAX_STATES", "MAX_TEXT",
           "cache_dir"]

#: Fewest agent-steps (B·m·N·substeps) of a call that runs the compiled kernel on ``backend="auto"``.
COMPILED_MIN_WORK = 200_000
#: (trial, agent) pairs whose recursions one compiled loop interleaves: each waits on its own last
#: step (a sin, a division), so two independent ones keep the core busy (a robot arm's trial
#: 1.6x faster); every pair runs the same operations as alone, so the outputs are the same bits.
LANES = 2
#: Most states of an agent given by formulas, and most characters of its formulas in all (the
#: generated source grows with both; a Runge-Kutta step writes each derivative four times).
MAX_STATES = 100
MAX_TEXT = 20_000
#: Names a parameter may not take.
RESERVED = ("t", "u", "dt", "pi", "e") + FUNCTIONS

_FUNCS = {f"_f_{name}": getattr(np, name) for name in FUNCTIONS}
_FUNCS["_f_pow"] = np.power
#: Compiled numba kernels of this process, by generated source.
_COMPILED: dict[str, object] = {}


def cache_dir() -> Path:
    """Where compiled kernels are kept between processes: ``$MASILC_CACHE_DIR/nonlinear``, else
    ``$XDG_CACHE_HOME/masilc/nonlinear`` (``~/.cache/masilc/nonlinear``)."""
    root = os.environ.get("MASILC_CACHE_DIR")
    if not root:
        root = os.path.join(os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache"),
                            "masilc")
    return Path(root) / "nonlinear"


#: tanh of the compiled kernels, without a call: glibc's tanh costs several exps, llvmlite has no vector
#: version of it, and a saturating actuator or a Coulomb friction tanh(v/0.01) calls it at every step.
#: One reduction of x = -2|z| (clamped at -40, where tanh is 1 to the last bit) as in fdlibm's expm1:
#: x = k·ln 2 + r + c (rint, ln 2 in a 33-bit and a 53-bit part, |r| <= ln 2 / 2, c the rounding of r),
#: expm1(r + c) = r - E with fdlibm's rational E in r² (error below 2**-61), and 2**k from k's bits.  It
#: gives w = expm1(x) for |z| <= 0.3 (k = 0 or -1) and w = exp(x) = 2**k·(1 + expm1(r + c)) above, then
#: tanh|z| = -w/(2 + w) there (no cancellation) and (1 - w)/(1 + w) above (w < 0.55), with the sign of z:
#: within 3 ulp of libm's tanh (relative error below 4.5e-16), exactly ±1 for |z| >= 19 (w < 2**-54
#: rounds away in 1 - w and 1 + w), NaN gives the same NaN, ±0 gives ±0.  No branch: the blocked
#: kernel's vectorised loops run the same operations as the scalar code, so the same bits; the scalar
#: ``_f_tanh`` returns ±1 for |z| >= 19 at once (the value the operations give).
_TANH = """
@njit(inline="always", cache=CACHE, error_model="numpy")
def _tanh_all(z):
    a = abs(z)
    x = -2.0 * a
    x = -40.0 if x < -40.0 else x
    k = np.rint(x * 1.44269504088896338700e+00)
    hi = x - k * 6.93147180369123816490e-01
    lo = k * 1.90821492927058770002e-10
    r = hi - lo
    c = (hi - r) - lo
    hfx = 0.5 * r
    hxs = r * hfx
    r1 = 1.0 + hxs * (-3.33333333333331316428e-02 + hxs * (1.58730158725481460165e-03 + hxs * (
        -7.93650757867487942473e-05 + hxs * (4.00821782732936239552e-06 + hxs * -2.01099218183624371326e-07))))
    t = 3.0 - r1 * hfx
    e = hxs * ((r1 - t) / (6.0 - r * t))
    e = (r * (e - c) - c) - hxs
    small = a <= 0.3
    w = (r - e if k == 0.0 else 0.5 * (r - e) - 0.5) if small else (1.0 - (e - r)) * np.int64(
        ((np.float64(k + 6755399441055744.0).view(np.int64) + 1023) & 2047) << 52).view(np.float64)
    v = (-w if small else 1.0 - w) / ((2.0 if small else 1.0) + w)
    return z if z != z else np.copysign(abs(v), z)


@njit(inline="always", cache=CACHE, error_model="numpy")
def _f_tanh(z):
    if abs(z) >= 19.0:
        return 1.0 if z >= 0.0 else -1.0
    return _tanh_all(z)
"""


#: sin and cos of the compiled kernel: glibc's sin costs about two exps, and a pendulum or a robot arm
#: calls it at every Runge-Kutta stage.  Cody-Waite reduction r = x - q·π/2 (q = rint(2x/π), π/2 in
#: three parts of 33, 33 and 53 bits, so q·C1 and q·C2 are exact for |q| < 2**20), then the odd and
#: even polynomials of fdlibm's __kernel_sin and __kernel_cos on |r| <= π/4 (errors below 2**-58) and
#: the quadrant q mod 4.  Within 2 ulp of glibc's for |x| <= 1e5 (1 ulp below 20); larger, non-finite
#: and tiny arguments (sin x = x for |x| < 2**-27, which keeps -0.0) go to libm or return x.
_SINCOS = """
@njit(inline="always", cache=CACHE, error_model="numpy")
def _sincos_q(z):
    q = np.rint(z * 0.6366197723675814)
    r = ((z - q * 1.5707963267341256) - q * 6.077100506303966e-11) - q * 2.0222662487959506e-21
    w = r * r
    s = r + r * w * (-1.66666666666666324348e-01 + w * (8.33333333332248946124e-03 + w * (
        -1.98412698298579493134e-04 + w * (2.75573137070700676789e-06 + w * (
            -2.50507602534068634195e-08 + w * 1.58969099521155010221e-10)))))
    hz = 0.5 * w
    v = 1.0 - hz
    c = v + (((1.0 - v) - hz) + w * w * (4.16666666666666019037e-02 + w * (-1.38888888888741095749e-03 + w * (
        2.48015872894767294178e-05 + w * (-2.75573143513906633035e-07 + w * (
            2.08757232129817482790e-09 + w * -1.13596475577881948265e-11))))))
    return s, c, q - 4.0 * np.floor(q * 0.25)


@njit(cache=CACHE, error_model="numpy")
def _f_sin(z):
    a = abs(z)
    if not a <= 1e5:
        return np.sin(z)
    if a < 7.450580596923828e-09:
        return z
    s, c, n = _sincos_q(z)
    return s if n == 0.0 else (c if n == 1.0 else (-s if n == 2.0 else -c))


@njit(cache=CACHE, error_model="numpy")
def _f_cos(z):
    if not abs(z) <= 1e5:
        return np.cos(z)
    s, c, n = _sincos_q(z)
    return c if n == 0.0 else (-s if n == 1.0 else (-c if n == 2.0 else s))
"""
_OWN = ("_f_tanh", "_f_sin", "_f_cos")

#: The functions of the blocked kernel's vectorised loops (see :meth:`FormulaDynamics._source_blocked`):
#: where the function above takes a branch that calls libm (tanh below saturation, sin and cos beyond
#: 1e5) they return NaN instead, without a branch, and the lane is computed again by the scalar code.
#: Where they return a number it is the one of the function above, by the same operations.  NaN
#: propagates through every other operation of a formula (``+ - * /`` and the libm functions) except a
#: power (``pow(nan, 0) = pow(1, nan) = 1``), whose vector version returns NaN for a NaN operand.
_VECTOR = """
@njit(inline="always", cache=CACHE, error_model="numpy")
def _v_tanh(z):
    return _tanh_all(z)


@njit(inline="always", cache=CACHE, error_model="numpy")
def _v_sin(z):
    a = abs(z)
    s, c, n = _sincos_q(z)
    v = s if n == 0.0 else (c if n == 1.0 else (-s if n == 2.0 else -c))
    v = z if a < 7.450580596923828e-09 else v
    return v if a <= 1e5 else np.nan


@njit(inline="always", cache=CACHE, error_model="numpy")
def _v_cos(z):
    s, c, n = _sincos_q(z)
    v = c if n == 0.0 else (-s if n == 1.0 else (-c if n == 2.0 else s))
    return v if abs(z) <= 1e5 else np.nan


@njit(inline="always", cache=CACHE, error_model="numpy")
def _v_pow(a, b):
    return np.power(a, b) if (a == a and b == b) else np.nan
"""
_OWN_VECTOR = ("_v_tanh", "_v_sin", "_v_cos", "_v_pow")
#: A call the blocked kernel computes in a loop of its own, out of the loop of its formula: the kernel's
#: own functions (:data:`_OWN_LOOP`, vectorised: a loop with a long chain of operations per pair of its
#: own runs faster than one in a formula's loop) and those that go to libm (scalar loops).
_LIBM_CALL = re.compile(r"\b_f_(exp|log|tan|tanh|sin|cos)\(")
_OWN_LOOP = ("tanh", "sin", "cos")
#: (trial, agent) pairs of one block of the blocked kernel: its loops over them are the innermost.
BLOCK = 64
#: The compiled kernels' layouts (:meth:`FormulaDynamics.compiled`).
LAYOUTS = ("blocked", "interleaved")


def _module_text(source: str) -> str:
    """The generated kernel as a module of its own (numba caches a file's functions on disk)."""
    head = ["# Generated by masilc.system.nonlinear_formula from validated formulas; safe to delete.",
            "import numpy as np", "from numba import njit, prange", "_INF = np.inf", "_NAN = np.nan", "_CACHE = True"]
    head += [f"{name} = np.{fn.__name__}" for name, fn in _FUNCS.items() if name not in _OWN]
    head += [f"_v_{name[3:]} = np.{fn.__name__}" for name, fn in _FUNCS.items()
             if f"_v_{name[3:]}" not in _OWN_VECTOR]
    return ("\n".join(head) + "\n" + (_TANH + _SINCOS + _VECTOR).replace("CACHE", "True")
            + ("\n\n" if source.startswith("@") else
               "\n\n@njit(parallel=True, error_model=\"numpy\", fastmath=False, cache=True)\n") + source)


def _compile(source: str):
    """The numba kernel of ``source``: from a module file in :func:`cache_dir` (numba then loads what an
    earlier process compiled), or compiled in memory if that folder cannot be written."""
    import numba   # start-up: only batches that run the compiled kernel pay for it

    text = _module_text(source)
    digest = hashlib.sha256((text + numba.__version__ + np.__version__).encode()).hexdigest()[:32]
    try:
        folder = cache_dir()
        folder.mkdir(parents=True, exist_ok=True)
        path = folder / f"kernel_{digest}.py"
        if not path.is_file() or path.read_text(encoding="utf-8") != text:
            tmp = folder / f".kernel_{digest}.{os.getpid()}.tmp"
            tmp.write_text(text, encoding="utf-8")
            os.replace(tmp, path)
        name = f"masilc_nonlinear_kernel_{digest}"
        spec = importlib.util.spec_from_file_location(name, path)
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module   # numba's cache finds the module's globals by its name
        spec.loader.exec_module(module)
        if path.read_text(encoding="utf-8") != text:   # changed under us: do not use it
            raise OSError("kernel file changed while loaded")
        return module.simulate
    except OSError:
        ns = _namespace()
        ns.update(prange=numba.prange, njit=numba.njit, _CACHE=False)
        exec(compile((_TANH + _SINCOS + _VECTOR).replace("CACHE", "False") + source, "<masilc nonlinear formulas>",  # noqa: S102
                     "exec"), ns)
        if source.startswith("@"):    # it compiles itself
            return ns["simulate"]
        return numba.njit(parallel=True, error_model="numpy", fastmath=False)(ns["simulate"])


def _namespace() -> dict:
    vector = {f"_v_{name[3:]}": fn for name, fn in _FUNCS.items() if f"_v_{name[3:]}" not in _OWN_VECTOR}
    return {"__builtins__": {}, "range": range, "min": min, "np": np, "_INF": np.inf, "_NAN": np.nan, **_FUNCS, **vector}


class FormulaDynamics(Dynamics):
    """One kind of nonlinear agent given by formulas.

    Parameters
    ----------
    y : str
        The output formula ``h`` in ``t``, ``x1..xn``, ``dt``, parameters.
    x : sequence of str, optional
        The discrete update ``x_i(t+1)`` (give ``x`` or ``dx``).
    dx : sequence of str, optional
        The continuous derivative ``dx_i/dτ`` (needs ``dt``).
    param_names : sequence of str
        Names of the parameters (values per agent, see
        :class:`~masilc.system.nonlinear.NonlinearAgent`).
    dt : float, optional
        Sample time in seconds; a variable of the formulas when given.
    substeps : int
        Runge-Kutta steps per sample interval (``dx`` only).

    Raises
    ------
    FormulaError
        A formula refused by the safe evaluator (the message names it) or
        using a variable it may not use.
    MasilcError
        Neither or both of ``x`` and ``dx``, ``dx`` without ``dt``, or a bad
        parameter name.

    Examples
    --------
    >>> import numpy as np
    >>> from masilc.system.nonlinear import NonlinearAgent
    >>> kind = FormulaDynamics("x1", x=["0.5*x1 + 2*tanh(u/2)"])
    >>> NonlinearAgent.from_dynamics(kind, x0=[0.0]).simulate(np.ones(3)).round(4)
    array([0.9242, 1.3864, 1.6174])
    """

    def __init__(self, y: str, x: Sequence[str] | None = None, dx: Sequence[str] | None = None, *,
                 param_names: Sequence[str] = (), dt: float | None = None, substeps: int = 4):
        if (x is None) == (dx is None):
            raise MasilcError("nonlinear: give exactly one of x (discrete update) or dx (continuous derivative)")
        rows = x if x is not None else dx
        rows = [rows] if isinstance(rows, str) else list(rows)
        self.continuous = dx is not None
        if not rows:
            raise MasilcError(f"nonlinear: {'dx' if self.continuous else 'x'}: expected one formula per state, "
                              "got none")
        self.n = n = len(rows)
        if n > MAX_STATES:
            raise MasilcError(f"nonlinear: {n} states, at most {MAX_STATES} for an agent given by formulas")
        total = sum(len(r) for r in rows if isinstance(r, str)) + (len(y) if isinstance(y, str) else 0)
        if total > MAX_TEXT:
            raise MasilcError(f"nonlinear: the formulas have {total} characters in all, at most {MAX_TEXT}")
        names = tuple(param_names)
        for p in names:
            if not isinstance(p, str) or not p.isidentifier() or keyword.iskeyword(p) or p.startswith("_"):
                raise MasilcError(f"nonlinear: parameter name {p!r}: expected an identifier that does not start "
                                  "with an underscore")
            if p in RESERVED or (p.startswith("x") and p[1:].isdigit()):
                raise MasilcError(f"nonlinear: parameter name {p!r} is reserved (t, u, dt, x1, x2, ..., pi, e and "
                                  "the function names)")
        if len(set(names)) != len(names):
            raise MasilcError("nonlinear: parameter names must be distinct")
        self.param_names = names
        if self.continuous and dt is None:
            raise MasilcError("nonlinear: dx (continuous dynamics) needs the sample time dt")
        self.dt = None if dt is None else finite_real(dt, "nonlinear: dt (sample time)", positive=True)
        self.substeps = positive_int(substeps, "nonlinear: substeps", maximum=1000) if self.continuous else 1
        states = tuple(f"x{i + 1}" for i in range(n))
        common = ("t",) + states + (("dt",) if self.dt is not None else ()) + names
        self.x_text = tuple(rows)
        self.y_text = y
        self._x = [self._formula(r, common[:1 + n] + ("u",) + common[1 + n:], f"{'dx' if self.continuous else 'x'}[{i}]")
                   for i, r in enumerate(rows)]
        self._y = self._formula(y, common, "y")
        self._source_prepare, self._source_numpy, self._source_numba, self._source_blocked_numba = self._sources()
        ns = _namespace()
        exec(compile(self._source_prepare + self._source_numpy, "<masilc nonlinear formulas>", "exec"), ns)  # noqa: S102
        self._prepare, self._numpy = ns["prepare"], ns["simulate"]

    @staticmethod
    def _formula(text, variables, where):
        if not isinstance(text, str):
            raise FormulaError(f"nonlinear: {where}: expected a formula string, got {type(text).__name__}")
        try:
            return Formula(text, variables=variables)
        except FormulaError as exc:
            raise FormulaError(f"nonlinear: {where}: {exc}") from None

    @property
    def key(self):
        return ("formulas", self.x_text, self.y_text, self.continuous, self.param_names, self.dt, self.substeps)

    # -- code generation ------------------------------------------------------
    def _names(self) -> dict[str, str]:
        names = {f"x{i + 1}": f"v_x{i + 1}" for i in range(self.n)}
        names.update(t="v_t", u="v_u", dt="v_dt")
        names.update({p: f"p_{p}" for p in self.param_names})
        return names

    def _hoister(self, tables: dict, constants: dict, inputs: dict, index: str | None):
        """The ``hoist`` of :meth:`Formula.render` at a time whose sample index is ``index``
        (None inside a Runge-Kutta step, where t varies):

        * functions of t alone become rows of a table over the samples (discrete updates;
          the table has the size of an LTV agent's coefficients);
        * functions of the parameters alone become per-agent constants;
        * functions of the input that do not depend on the state (an actuator's
          ``tanh(u)``) become a sequence per trial and agent, computed in a pass of its
          own before the recursion, where the calls do not wait on each other.

        All are computed once per call outside the recursion over time."""
        params = frozenset(self.param_names) | {"dt"}
        timed = params | {"t"} if index is not None else params

        def hoist(source: str, uses: frozenset):
            if "t" in uses and uses <= {"t", "dt"} and index is not None:
                h = tables.setdefault(source, len(tables))
                return f"tab[{h}, {index}]"
            if uses <= params:
                return f"cst_{constants.setdefault(source, len(constants))}"
            if "u" in uses and uses <= timed | {"u"}:
                return f"w_{inputs.setdefault(source, len(inputs))}[IT]"
            return None
        return hoist

    def _body(self, tables: dict, constants: dict, inputs: dict) -> list[str]:
        """Statements of one time step ``it``; state in ``s_1..s_n``, output expression last."""
        names = self._names()
        n = self.n

        def rows(index: str | None) -> list[str]:
            hoist = self._hoister(tables, constants, inputs, index)
            return [f.render(names, hoist=hoist) for f in self._x]
        lines = []

        def bind(t_expr: str, states: list[str]):
            lines.append(f"v_t = {t_expr}")
            for i in range(n):
                lines.append(f"v_x{i + 1} = {states[i]}")

        if not self.continuous:
            xs = rows("it")
            bind("it * 1.0", [f"s_{i + 1}" for i in range(n)])
            for i in range(n):
                lines.append(f"n_{i + 1} = {xs[i]}")
            for i in range(n):
                lines.append(f"s_{i + 1} = n_{i + 1}")
            y_index = "it + 1"
        else:
            lines.append(f"for q in range({self.substeps}):")
            body = []
            stages, update = self._rk4()
            xs = rows(None)        # functions of t inside a sample are evaluated where they are needed
            for k, t_expr, states in stages:
                body.append(f"v_t = {t_expr}")
                for i in range(n):
                    body.append(f"v_x{i + 1} = {states[i]}")
                for i in range(n):
                    body.append(f"{k}_{i + 1} = {xs[i]}")
            body += update
            lines += ["    " + b for b in body]
            y_index = "it + 1"
        bind("it + 1.0", [f"s_{i + 1}" for i in range(self.n)])
        lines.append(f"OUT = {self._y.render(names, hoist=self._hoister(tables, constants, inputs, y_index))}")
        return lines

    def _rk4(self) -> tuple[list, list[str]]:
        """The classical Runge-Kutta step of :func:`rk4_hold` as statements: its four stages
        ``(name, time, states)`` (stage ``k`` writes ``k_1..k_n`` from the states ``v_x1..v_xn`` at
        sample time ``t``) and the update of ``s_1..s_n``."""
        n, S = self.n, self.substeps
        hh = repr(self.dt / S)
        half = repr(0.5 * (self.dt / S))
        sixth = repr((self.dt / S) / 6.0)
        stages = [("a", f"it + q / {float(S)!r}", [f"s_{i + 1}" for i in range(n)]),
                  ("b", f"it + (q + 0.5) / {float(S)!r}", [f"s_{i + 1} + {half} * a_{i + 1}" for i in range(n)]),
                  ("c", f"it + (q + 0.5) / {float(S)!r}", [f"s_{i + 1} + {half} * b_{i + 1}" for i in range(n)]),
                  ("d", f"it + (q + 1.0) / {float(S)!r}", [f"s_{i + 1} + {hh} * c_{i + 1}" for i in range(n)])]
        update = [f"s_{j} = s_{j} + {sixth} * (a_{j} + 2.0 * b_{j} + 2.0 * c_{j} + d_{j})" for j in range(1, n + 1)]
        return stages, update

    def _source_blocked(self, tables: dict, constants: dict, inputs: dict) -> str:
        """The numba kernel of a continuous kind with the (trial, agent) pairs innermost.

        The pairs are taken :data:`BLOCK` at a time (blocks shared among
        threads, each run by a function compiled without numba's parallel
        passes); within a block the loops run over time, substeps and
        Runge-Kutta stages, and innermost over the block's pairs, so each
        stage is a few loops whose iterations do not depend on each other:
        LLVM vectorises them (four pairs per AVX2 instruction) and the core
        overlaps their iterations, where a pair alone waits on each
        operation of its recursion.  The pairs' variables are rows of one
        array ``W`` (``W[r·BLOCK + l]``: constant distances, no aliasing
        checks).

        * The calls of tanh, sin and cos (the kernel's own, see
          :data:`_TANH` and :data:`_SINCOS`) and those that go to libm (exp,
          log, tan: llvmlite has no vector versions) are taken out of the
          loops of the formulas: one loop computes their arguments, a loop
          per call the values (vectorised for the kernel's own functions,
          scalar for libm's), the next loop goes on with their values;
          nested calls take one such round per level.  A long chain of
          dependent operations per pair (a polynomial) in a loop of its own
          overlaps across pairs where, inside a formula's loop, it would
          fill the core's queues.  tanh packs the pairs below saturation
          (|z| < 19) and gives the others ±1, its value there.
        * The vectorised loops use the functions of :data:`_VECTOR`: a pair
          whose stage comes out NaN (a sin or cos beyond 1e5, or a NaN of
          its own) is computed again by the scalar statements of the
          interleaved kernel.

        Every pair so gets the operations of the interleaved kernel in its
        order (the same functions, no fused multiply-add), and the same
        bits.
        """
        n, L = self.n, BLOCK
        names = self._names()
        stages, update = self._rk4()
        params = list(self.param_names)
        off: dict[str, int] = {}

        def row(name: str) -> int:
            return off.setdefault(name, len(off) * L)
        for r in [f"s_{i + 1}" for i in range(n)] + [f"{k}_{i + 1}" for k in "abcd" for i in range(n)]:
            row(r)
        for r in [f"p_{p}" for p in params] + [f"cst_{c}" for c in constants.values()]:
            row(r)
        for r in [f"w_{h}" for h in inputs.values()] + ["v_u"]:
            row(r)

        def render(formula, index: str | None) -> str:
            text = formula.render(names, hoist=self._hoister(tables, constants, inputs, index))
            text = re.sub(r"\[IT\]", "", text)
            return re.sub(r"tab\[(\d+), it \+ 1\]", r"tb_\1", text)

        def loads(statements: list[str], produced: set[str]) -> list[str]:
            text = "\n".join(statements)
            return [f"{r} = W[{o} + l]" for r, o in list(off.items())
                    if r not in produced and re.search(rf"\b{re.escape(r)}\b", text)]

        def take_calls(exprs: list[str]) -> tuple[list[str], list[list[tuple[str, str, str]]]]:
            """The expressions with their libm calls replaced by names ``g_K``, and the calls by level
            (a call's argument uses only calls of lower levels)."""
            levels: list[list[tuple[str, str, str]]] = []
            level_of: dict[str, int] = {}
            deferred: dict[tuple[str, str], str] = {}    # (function, argument) -> the name of its value
            out = []
            for text in exprs:
                while True:
                    found = None
                    for mt in _LIBM_CALL.finditer(text):
                        depth, i = 1, mt.end()
                        while depth:
                            depth += {"(": 1, ")": -1}.get(text[i], 0)
                            i += 1
                        arg = text[mt.end():i - 1]
                        if not _LIBM_CALL.search(arg):      # innermost
                            found = (mt.start(), i, mt.group(1), arg)
                            break
                    if found is None:
                        break
                    start, end, fn, arg = found
                    key = (fn, arg)
                    if key not in deferred:
                        g = deferred[key] = f"g_{len(deferred)}"
                        row(g)
                        row(f"z_{g[2:]}")
                        lev = 1 + max([level_of[h] for h in re.findall(r"\bg_\d+\b", arg)] or [0])
                        level_of[g] = lev
                        while len(levels) < lev:
                            levels.append([])
                        levels[lev - 1].append((g, fn, arg))
                    text = text[:start] + deferred[key] + text[end:]
                out.append(text)
            return out, levels

        def lane_loops(prelude: list[str], results: dict[str, str], store: dict[str, str]) -> list[str]:
            """The loops of statements ``prelude`` then ``results[name] = expression`` over the block:
            rounds for the libm calls, the vectorised loop, then the scalar pass of its NaN lanes."""
            exprs, levels = take_calls(list(results.values()))
            vector = lambda st: st.replace("_f_", "_v_")   # noqa: E731
            out = []
            for calls in levels:
                args = [f"z_{g[2:]} = {arg}" for g, _, arg in calls]
                body = [vector(st) for st in prelude + args]
                out += ["for l in range(nl):"]
                out += ["    " + b for b in loads(body, {f"z_{g[2:]}" for g, _, _ in calls})]
                out += ["    " + b for b in body] + [f"    W[{off['z_' + g[2:]]} + l] = z_{g[2:]}" for g, _, _ in calls]
                for g, fn, _ in calls:
                    z = f"W[{off['z_' + g[2:]]} + l]"
                    if fn == "tanh":    # +-1 where saturated; the others packed, computed, put back
                        out += ["for l in range(nl):", f"    W[{off[g]} + l] = 1.0 if {z} >= 0.0 else -1.0",
                                "c = 0", "for l in range(nl):", "    IDX[c] = l", f"    TZ[c] = {z}",
                                f"    c += not abs({z}) >= 19.0",
                                "for i in range(c):", "    TZ[i] = _v_tanh(TZ[i])",
                                "for i in range(c):", f"    W[{off[g]} + IDX[i]] = TZ[i]"]
                    else:
                        out += ["for l in range(nl):", f"    W[{off[g]} + l] = {'_v_' if fn in _OWN_LOOP else '_f_'}{fn}({z})"]
            body = [vector(st) for st in prelude] + [f"{r} = {vector(e)}" for r, e in zip(results, exprs)]
            out += ["nbad = 0", "for l in range(nl):"] + ["    " + b for b in loads(body, set(results))]
            out += ["    " + b for b in body] + [f"    {dest} = {r}" for r, dest in store.items()]
            out.append("    nbad += " + " | ".join(f"({r} != {r})" for r in results))
            scalar = prelude + [f"{r} = {e}" for r, e in results.items()]
            out += ["if nbad != 0:", "    for l in range(nl):",
                    "        if " + " or ".join(f"{dest} != {dest}" for dest in store.values()) + ":"]
            out += ["            " + b for b in loads(scalar, set(results)) + scalar]
            out += ["            " + f"{dest} = {r}" for r, dest in store.items()]
            return out

        xs = [render(f, None) for f in self._x]
        # stage a from the state; stages b, c, d by one set of loops from the stage before (rows kin)
        # into theirs (rows kout) with its coefficient hc: the same operations as the literals
        # of the interleaved kernel, a third of the code to compile
        (_, t_a, states_a), *later = stages
        step = [f"v_t = {t_a}"]
        results = {f"a_{i + 1}": xs[i] for i in range(n)}
        step += lane_loops([f"v_x{i + 1} = {states_a[i]}" for i in range(n)], results,
                           {r: f"W[{off[r]} + l]" for r in results})
        step.append("for st in range(3):")
        for num, (k, t_expr, states) in enumerate(later):
            coefficient = states[0].split(" + ", 1)[1].split(" * ", 1)[0]
            prev = "abc"[num]
            step += [f"    {'if' if num == 0 else 'elif' if num == 1 else 'else'}"
                     + (f" st == {num}:" if num < 2 else ":"),
                     f"        v_t = {t_expr}", f"        hc = {coefficient}",
                     f"        kin = {off[prev + '_1']}", f"        kout = {off[k + '_1']}"]
        results = {f"k_{i + 1}": xs[i] for i in range(n)}
        prelude = [f"kp_{i + 1} = W[kin + {i * L} + l]" for i in range(n)]
        prelude += [f"v_x{i + 1} = s_{i + 1} + hc * kp_{i + 1}" for i in range(n)]
        step += ["    " + b for b in lane_loops(prelude, results,
                                                {r: f"W[kout + {i * L} + l]" for i, r in enumerate(results)})]
        step += ["for l in range(nl):"] + ["    " + b for b in loads(update, set())]
        step += [f"    W[{off[f's_{j}']} + l] = " + update[j - 1].split(" = ", 1)[1] for j in range(1, n + 1)]
        y_expr = render(self._y, "it + 1")
        outs = ["v_t = it + 1.0"] + [f"tb_{h} = tab[{h}, it + 1]"
                                     for h in sorted({int(g) for g in re.findall(r"\btb_(\d+)\b", y_expr)})]
        outs += lane_loops([f"v_x{i + 1} = s_{i + 1}" for i in range(n)], {"o_y": y_expr}, {"o_y": "YT[l]"})
        outs += ["for l in range(cnt):", "    o_y = YT[l]", "    y[KK[l], JJ[l], it] = o_y if o_y == o_y else _NAN"]
        block = ["lo = blk * " + str(L), f"cnt = min({L}, B * m - lo)", "nl = min(" + str(L) + ", (cnt + 3) // 4 * 4)",
                 "W = np.empty(WSIZE)", f"YT = np.empty({L})",
                 f"JJ = np.empty({L}, np.intp)", f"KK = np.empty({L}, np.intp)",
                 f"IDX = np.empty({L}, np.intp)", f"TZ = np.empty({L})",
                 "for l in range(nl):", "    pair = min(lo + l, B * m - 1)", "    j = pair // B",
                 "    JJ[l] = j", "    KK[l] = pair - j * B"]
        block += [f"    W[{off[f's_{i + 1}']} + l] = x0[j, {i}]" for i in range(n)]
        block += [f"    W[{off[f'p_{p}']} + l] = pv[{i}][j]" for i, p in enumerate(params)]
        block += [f"    W[{off[f'cst_{c}']} + l] = cst[{c}, j]" for c in constants.values()]
        block += ["for it in range(N):", "    for l in range(nl):", f"        W[{off['v_u']} + l] = u[KK[l], JJ[l], it]"]
        if inputs:   # the functions of the input alone, as the interleaved kernel's pass computes them
            pre = [f"w_{h} = {src_.replace('[IT]', '')}" for src_, h in inputs.items()]
            block += ["        v_t = it * 1.0"]
            block += ["        " + b for b in loads(pre, {f"w_{h}" for h in inputs.values()}) + pre]
            block += [f"        W[{off[f'w_{h}']} + l] = w_{h}" for h in inputs.values()]
        block += [f"    for q in range({self.substeps}):"] + ["        " + b for b in step]
        block += ["    " + b for b in outs]
        block = [b.replace("WSIZE", str(len(off) * L)) for b in block]
        src = ["@njit(nogil=True, error_model=\"numpy\", fastmath=False, cache=_CACHE)",
               "def simulate(x0, pv, tab, cst, u, y, b0, b1):",
               "    B = u.shape[0]", "    m = u.shape[1]", "    N = u.shape[2]",
               f"    v_dt = {self.dt!r}", "    for blk in range(b0, b1):"]
        src += ["        " + b for b in block]
        return "\n".join(src) + "\n"

    def _sources(self) -> tuple[str, str, str, str | None]:
        """Python source of the table and constant preparation, the numpy simulation, the interleaved
        numba kernel and (continuous kinds) the blocked one."""
        tables: dict[str, int] = {}
        constants: dict[str, int] = {}
        inputs: dict[str, int] = {}
        body = self._body(tables, constants, inputs)
        blocked = self._source_blocked(tables, constants, inputs) if self.continuous else None
        dt = repr(self.dt) if self.dt is not None else "0.0"
        params = [f"p_{p} = pv[{i}]" for i, p in enumerate(self.param_names)]
        # the functions of t alone at t = 0..N, and of the parameters alone
        prep = ["def prepare(pv, m, N):", f"    v_dt = {dt}", "    v_t = np.arange(N + 1) * 1.0",
                f"    tab = np.empty(({len(tables)}, N + 1))", f"    cst = np.empty(({len(constants)}, m))"]
        prep += ["    " + p for p in params]
        prep += [f"    tab[{h}] = {src}" for src, h in tables.items()]
        prep += [f"    cst[{c}] = {src}" for src, c in constants.items()]
        prep += ["    return tab, cst"]
        # numpy: time outermost, arrays (B, m)
        npy = ["def simulate(x0, pv, tab, cst, u, y):",
               "    B = u.shape[0]", "    m = u.shape[1]", "    N = u.shape[2]",
               f"    v_dt = {dt}"]
        npy += [f"    s_{i + 1} = np.broadcast_to(x0[:, {i}], (B, m))" for i in range(self.n)]
        npy += ["    " + p for p in params]
        npy += [f"    cst_{c} = cst[{c}]" for c in constants.values()]
        if inputs:   # over the whole batch (B, m, N) at once: parameters as (m, 1), t as (N,)
            npy += ["    v_u = u", "    v_t = np.arange(N) * 1.0"]
            npy += [f"    p_{p} = pv[{i}][:, None]" for i, p in enumerate(self.param_names)]
            npy += [f"    cst_{c} = cst[{c}][:, None]" for c in constants.values()]
            npy += [f"    w_{h} = np.broadcast_to({src}, (B, m, N))" for src, h in inputs.items()]
            npy += ["    " + p for p in params]
            npy += [f"    cst_{c} = cst[{c}]" for c in constants.values()]
        npy += ["    for it in range(N):", "        v_u = u[:, :, it]"]
        npy += ["        " + b.replace("OUT = ", "y[:, :, it] = ").replace("[IT]", "[:, :, it]") for b in body]
        # numba: groups of LANES (trial, agent) pairs outermost, their recursions interleaved, scalars
        local = ["v_t", "v_u", "o_y", r"v_x\d+", r"s_\d+", r"n_\d+", r"[abcd]_\d+", r"cst_\d+", r"w_\d+", "j", "k", "pair"]
        local += [re.escape(f"p_{p}") for p in self.param_names]
        pattern = re.compile(r"\b(" + "|".join(local) + r")\b")

        def lane(lines: list[str], a: int) -> list[str]:
            return [pattern.sub(lambda mt: f"{mt.group(1)}_L{a}", line) for line in lines]
        start = [f"pair = min(group * {LANES} + LANE, B * m - 1)", "j = pair // B", "k = pair - j * B"]
        start += [f"s_{i + 1} = x0[j, {i}]" for i in range(self.n)]
        start += [f"p_{p} = pv[{i}][j]" for i, p in enumerate(self.param_names)]
        start += [f"cst_{c} = cst[{c}, j]" for c in constants.values()]
        if inputs:
            start += [f"w_{h} = np.empty(N)" for h in inputs.values()]
        pre = ["v_u = u[k, j, it]", "v_t = it * 1.0"] + [f"w_{h}[it] = {src}" for src, h in inputs.items()]
        step = ["v_u = u[k, j, it]"] + [b.replace("OUT = ", "o_y = ").replace("[IT]", "[it]") for b in body]
        step.append("y[k, j, it] = o_y if o_y == o_y else _NAN")   # one NaN, whichever a formula's operations made
        nb = ["def simulate(x0, pv, tab, cst, u, y):",
              "    B = u.shape[0]", "    m = u.shape[1]", "    N = u.shape[2]",
              f"    v_dt = {dt}",
              f"    for group in prange((B * m + {LANES - 1}) // {LANES}):"]
        nb += ["        " + line for a in range(LANES) for line in lane([t.replace("LANE", str(a)) for t in start], a)]
        if inputs:
            nb += ["        for it in range(N):"]
            nb += ["            " + line for a in range(LANES) for line in lane(pre, a)]
        nb += ["        for it in range(N):"]
        for lines in zip(*(lane(step, a) for a in range(LANES))):   # statement by statement, lane after lane
            if lines[0].startswith("for q in range("):
                nb.append("            " + lines[0])
            else:
                nb += ["            " + line for line in lines]
        return "\n".join(prep) + "\n", "\n".join(npy) + "\n", "\n".join(nb) + "\n", blocked

    # -- simulation -------------------------------------------------------------
    def _pv(self, params: Mapping[str, np.ndarray], m: int) -> tuple:
        return tuple(np.ascontiguousarray(np.broadcast_to(np.asarray(params[p], dtype=float), (m,)))
                     for p in self.param_names)

    def simulate(self, x0, params, u, y):
        with np.errstate(all="ignore"):
            pv = self._pv(params, u.shape[1])
            self._numpy(x0, pv, *self._prepare(pv, u.shape[1], u.shape[2]), u, y)

    def _env(self, t: float, x: np.ndarray, params) -> dict:
        env = {"t": t, **{f"x{i + 1}": x[i] for i in range(self.n)}, **dict(params)}
        if self.dt is not None:
            env["dt"] = self.dt
        return env

    def _rhs(self, t: float, x: np.ndarray, u, params) -> list:
        env = self._env(t, x, params)
        env["u"] = u
        return [f.evaluate(env) for f in self._x]

    def step(self, t, x, u, params):
        """One sample on batches, by the formula trees (the probe's path; trials run :meth:`simulate`)."""
        shape = x.shape[1:]
        if not self.continuous:
            return as_state(self._rhs(float(t), x, u, params), self.n, shape, "x")
        h = self.dt / self.substeps
        return rk4_hold(lambda tau, xs, us: self._rhs(tau / self.dt, xs, us, params), t * self.dt, x, u, h,
                        self.substeps, self.n, shape, "dx")

    def output(self, t, x, params):
        return np.broadcast_to(self._y.evaluate(self._env(float(t), x, params)), x.shape[1:])

    def compiled(self, x0, params, u, y, *, force: bool = False, layout: str | None = None) -> bool:
        """Run the numba kernel into ``y`` if the batch is large enough (or ``force``); False if not run.

        ``layout`` picks the kernel: "blocked" (continuous kinds, their default: the pairs innermost,
        vectorised, see :meth:`_source_blocked`) or "interleaved" (:data:`LANES` pairs at a time, the
        state in scalars; discrete kinds always).  Both give the same bits."""
        if layout is not None and layout not in LAYOUTS:
            raise MasilcError(f"nonlinear: layout: expected one of {', '.join(LAYOUTS)}, got {layout!r}")
        B, m, N = u.shape
        if not force and B * m * N * self.substeps < COMPILED_MIN_WORK:
            return False
        source = self._source_numba
        if self._source_blocked_numba is not None and layout != "interleaved":
            source = self._source_blocked_numba
        fn = _COMPILED.get(source)
        if fn is None:
            fn = _COMPILED[source] = _compile(source)
        import numba   # optional: the fast extra

        threads = max(1, _kernel.usable_threads())
        pv = self._pv(params, m)
        with np.errstate(all="ignore"):
            tab, cst = self._prepare(pv, m, N)
        if source is self._source_numba:
            numba.set_num_threads(threads)
            fn(x0, pv, tab, cst, u, y)
            return True
        blocks = (B * m + BLOCK - 1) // BLOCK     # the blocked kernel: a range of blocks per thread
        if threads == 1 or blocks == 1 or B * m * N * self.substeps < _kernel.PARALLEL_MIN_WORK:
            fn(x0, pv, tab, cst, u, y, 0, blocks)
            return True
        cuts = np.linspace(0, blocks, min(threads, blocks) + 1).round().astype(int)
        others = [threading.Thread(target=fn, args=(x0, pv, tab, cst, u, y, int(a), int(b)))
                  for a, b in zip(cuts[1:-1], cuts[2:])]
        for th in others:
            th.start()
        try:
            fn(x0, pv, tab, cst, u, y, int(cuts[0]), int(cuts[1]))
        finally:
            for th in others:
                th.join()
        return True
