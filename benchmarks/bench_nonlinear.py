#!/usr/bin/env python
"""Speed of nonlinear agents against the LTV kernel (a script to run by hand, not a test).

One trial of M agents over N samples with n = 3 states (default M = 1000,
N = 200), timed as the median of ``--repeat`` calls after two warm-up calls:

* LTV: Example 1's agents (eqs. 5.1-5.4) in the built-in simulator, on the
  numba kernel and on the numpy path;
* formulas: the same agents with the saturating actuator 2*tanh(u/2) as a
  ``[[agents]] nonlinear`` kind (one parameter per agent), on its compiled
  numba kernel and its numpy version; the kernel's one-time compilation is
  timed apart;
* formulas without a transcendental function of the state or input per
  step: Example 1 with the bilinear term 2*x2*u (the functions of t alone are
  tabulated once per call, see :mod:`masilc.system.nonlinear_formula`);
* a loop of one scalar ``tanh`` per agent-step alone: the floor of the
  saturating case's kernel on this machine;
* Python functions: the same dynamics as a :class:`masilc.NonlinearAgent`
  with numpy functions ``f`` and ``h`` (one call per time step for all agents);
* continuous: the robot arm of ``robot_arms`` (n = 2, RK4 with 4 substeps)
  as formulas on the numba kernel (and its kernel alone, on the blocked
  layout that continuous kinds run and on the interleaved one of discrete
  kinds), and the same arm as one python-control
  ``nlsys`` (extra ``masilc[control]``) with the payload mass per agent
  (``NonlinearAgent.from_nlsys``: one numpy call of its ``updfcn`` per
  Runge-Kutta stage for all agents).

Every case runs on the same threads (``--threads``), sizes and input; the
compiled kernels' first call (compilation, or loading numba's on-disk cache;
``--fresh-cache`` compiles in an empty cache folder) is timed apart and not
in the medians.

The target of issue 15 is a nonlinear trial within 10x the LTV kernel's
time at the same sizes.  The machine is shared: the load average is
printed at the start and the end.

Run:  .venv/bin/python benchmarks/bench_nonlinear.py [--agents 1000] [--horizon 200] [--trials 1] [--repeat 7]
      [--threads 1] [--fresh-cache] [--clock cpu] [--skip numpy,python,arm,nlsys]
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time

import numpy as np

from masilc import LTVAgent, MultiAgentSystem, NonlinearAgent
from masilc.system import _kernel
from masilc.system.nonlinear_formula import FormulaDynamics


CLOCK = {"wall": time.perf_counter, "cpu": time.process_time}
clock = time.perf_counter


def timed(fn, repeat: int) -> tuple[float, float]:
    """(median, minimum) of ``repeat`` calls after two warm-up calls; on a shared machine the
    minimum is the steadier figure (other processes only ever add time)."""
    for _ in range(2):
        fn()
    out = []
    for _ in range(repeat):
        t0 = clock()
        fn()
        out.append(clock() - t0)
    return statistics.median(out), min(out)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--agents", type=int, default=1000)
    ap.add_argument("--horizon", type=int, default=200)
    ap.add_argument("--trials", type=int, default=1, help="trials per call (B)")
    ap.add_argument("--repeat", type=int, default=7)
    ap.add_argument("--threads", type=int, default=None,
                    help="threads of the compiled kernels (default: numba's; 1 is steadier on a busy machine)")
    ap.add_argument("--fresh-cache", action="store_true",
                    help="compile the formula kernels in an empty cache folder (times a real compilation)")
    ap.add_argument("--clock", choices=sorted(CLOCK), default="wall",
                    help="wall time, or the process's CPU time (with --threads 1: what the call itself costs, "
                         "whatever else the machine runs)")
    ap.add_argument("--skip", default="", metavar="CASES",
                    help="comma-separated cases not to run: numpy, python, arm, nlsys")
    args = ap.parse_args()
    global clock
    clock = CLOCK[args.clock]
    skip = set(filter(None, args.skip.split(",")))
    if args.fresh_cache:
        os.environ["MASILC_CACHE_DIR"] = tempfile.mkdtemp(prefix="masilc-bench-")
    if args.threads is not None:
        _kernel.set_threads(args.threads)
    M, N, B = args.agents, args.horizon, args.trials
    print(f"load average at start: {os.getloadavg()}")
    print(f"M = {M}, N = {N}, B = {B}, numba: {_kernel.available()}, kernel threads: {args.threads or 'default'}, "
          f"clock: {args.clock}")
    rng = np.random.default_rng(0)
    u = rng.normal(size=(B, M, N))
    ks = 84.0 + 10.0 * rng.random(M)

    def A(t):
        return [[1, 0.009, 0], [0, 1, 0.009], [-0.054, -0.2711, 0.237 - 0.27 * np.exp(-2 * t)]]
    ltv = [LTVAgent(A, [0, 0, 0.009], lambda t, k=k: [6, 30, k + 30 * np.exp(-2 * t)]) for k in ks]
    kind = FormulaDynamics("6*x1 + 30*x2 + (k + 30*exp(-2*t))*x3",
                           x=["x1 + 0.009*x2", "x2 + 0.009*x3",
                              "-0.054*x1 - 0.2711*x2 + (0.237 - 0.27*exp(-2*t))*x3 + 0.009*2*tanh(u/2)"],
                           param_names=["k"])
    formula = [NonlinearAgent.from_dynamics(kind, [0, 0, 0], {"k": k}) for k in ks]
    bil = FormulaDynamics("6*x1 + 30*x2 + (k + 30*exp(-2*t))*x3",
                          x=["x1 + 0.009*x2", "x2 + 0.009*x3",
                             "-0.054*x1 - 0.2711*x2 + (0.237 - 0.27*exp(-2*t))*x3 + 0.009*u + 2*x2*u"],
                          param_names=["k"])
    bilinear = [NonlinearAgent.from_dynamics(bil, [0, 0, 0], {"k": k}) for k in ks]

    def f(t, x, u, p):
        return [x[0] + 0.009 * x[1], x[1] + 0.009 * x[2],
                -0.054 * x[0] - 0.2711 * x[1] + (0.237 - 0.27 * np.exp(-2 * t)) * x[2] + 0.009 * 2 * np.tanh(u / 2)]

    def h(t, x, p):
        return 6 * x[0] + 30 * x[1] + (p["k"] + 30 * np.exp(-2 * t)) * x[2]
    python = [NonlinearAgent(f, h, [0, 0, 0], params={"k": k}) for k in ks]
    arm = FormulaDynamics("x1", dx=["x2", "(u - b*x2 - fc*tanh(x2/0.01) - m*9.81*l*sin(x1))/(m*l**2 + Jm)"],
                          param_names=["m", "l", "Jm", "b", "fc"], dt=0.01, substeps=4)
    arms = [NonlinearAgent.from_dynamics(arm, [0, 0], {"m": 0.8 + 0.4 * rng.random(), "l": 0.3, "Jm": 0.01,
                                                       "b": 0.05, "fc": 0.1}) for _ in range(M)]
    rows = []
    backends = ["numba", "numpy"] if _kernel.available() else ["numpy"]
    if "numpy" in skip and len(backends) > 1:
        backends = ["numba"]
    for backend in backends:
        plant = MultiAgentSystem(ltv, N, backend=backend)
        rows.append((f"LTV, {backend}", timed(lambda: plant.run_trials(u), args.repeat)))
    ref = rows[0][1]
    for backend in backends:
        plant = MultiAgentSystem(formula, N, backend=backend)
        if backend == "numba":
            t0 = time.perf_counter()
            plant.run_trials(u)
            print(f"formula kernel: first call (compilation, or loading numba's on-disk cache) "
                  f"{time.perf_counter() - t0:.2f} s")
        rows.append((f"formulas (saturating), {backend}", timed(lambda: plant.run_trials(u), args.repeat)))
    if _kernel.available():
        plant = MultiAgentSystem(bilinear, N, backend="numba")
        plant.run_trials(u)
        rows.append(("formulas (bilinear), numba", timed(lambda: plant.run_trials(u), args.repeat)))
    if "python" not in skip:
        plant = MultiAgentSystem(python, N)
        rows.append(("Python functions (saturating), numpy", timed(lambda: plant.run_trials(u), args.repeat)))
    if _kernel.available() and "arm" not in skip:
        plant = MultiAgentSystem(arms, N, backend="numba")
        t0 = time.perf_counter()
        plant.run_trials(u)
        print(f"robot arm kernel: first call {time.perf_counter() - t0:.2f} s")
        rows.append(("robot arm (n = 2, RK4 x 4), numba", timed(lambda: plant.run_trials(u), args.repeat)))
        x0 = np.zeros((M, 2))
        params = {p: np.array([a.params[p] for a in arms]) for p in arm.param_names}
        y = np.empty(u.shape)
        for layout in ("blocked", "interleaved"):   # the kernel alone, each layout
            arm.compiled(x0, params, u, y, force=True, layout=layout)
            rows.append((f"  its kernel alone, {layout}",
                         timed(lambda layout=layout: arm.compiled(x0, params, u, y, force=True, layout=layout),
                               args.repeat)))
    try:
        import control
    except ImportError:
        control = None
    if control is not None and "nlsys" not in skip:
        def arm_rhs(t, x, u, p):
            J = p["m"] * p["l"] ** 2 + p["Jm"]
            return np.array([x[1], (u[0] - p["b"] * x[1] - p["fc"] * np.tanh(x[1] / 0.01)
                                    - p["m"] * 9.81 * p["l"] * np.sin(x[0])) / J])
        arm_sys = control.nlsys(arm_rhs, lambda t, x, u, p: x[0], inputs=1, outputs=1, states=2, dt=0,
                                params={"m": 1.0, "l": 0.3, "Jm": 0.01, "b": 0.05, "fc": 0.1})
        nl = [NonlinearAgent.from_nlsys(arm_sys, 0.01, x0=[0, 0], substeps=4, params={"m": a.params["m"]})
              for a in arms]
        plant = MultiAgentSystem(nl, N)
        rows.append(("robot arm as one nlsys (RK4 x 4), numpy", timed(lambda: plant.run_trials(u), args.repeat)))
    if _kernel.available():
        import numba

        @numba.njit
        def tanh_sum(x):
            acc = 0.0
            for i in range(x.size):
                acc += np.tanh(x[i])
            return acc
        z = rng.normal(size=B * M * N)
        rows.append(("(one scalar tanh per agent-step alone)", timed(lambda: tanh_sum(z), args.repeat)))
    print(f"{'case':<42}{'median ms':>11}{'min ms':>9}{'x LTV ' + rows[0][0].split(', ')[1]:>15}")
    for name, (med, best) in rows:
        print(f"{name:<42}{med * 1e3:>11.2f}{best * 1e3:>9.2f}{best / ref[1]:>15.2f}")
    print("(the ratio is of the minima)")
    print(f"load average at end: {os.getloadavg()}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
