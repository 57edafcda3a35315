#!/usr/bin/env python
"""Timing benchmark of masilc's hot paths (a script to run by hand, not a test).

Measures, with time.perf_counter, the median and min over ``--repeat`` runs:

1. one trial of M = 1,000 random LTV agents (n = 3, N = 1,000) through
   ``MultiAgentSystem.run_trials``                              target < 0.1 s
2. noise-free identification, M = 100, N = 200 (201 trials),
   ``masilc.identify(plant, u0=0.1)``                           target < 1 s
3. noisy identification like the paper's Example 2: M = 4, N = 80, Q = 100,
   delta = 10, noise N(0, 0.01^2) (8,100 trials)                 (no target)
4. a full ``masilc.run``: M = 1,000, N = 200, 20 iterations, sparse ring
   topology (agent j receives from j-1 with weight 0.5, agent 0 pinned with
   s = 0.5), ``analysis=False``; agents A = 0.2 I + 0.05 randn     (no target)

Cases 1 and 2 are compared with a plain per-agent Python loop
(``x = A[t] @ x + b[t]*u; y = c[t] @ x``), checked to give the same numbers.
System construction is timed separately and never counted in a case.
``--kernels`` also times an alternative simulator inner loop (trials on the
last axis, not in src) on the same shapes.

Run:  /work/venv/bin/python benchmarks/bench_core.py [--repeat 5] [--kernels]
"""

from __future__ import annotations

import argparse
import os
import platform
import resource
import statistics
import sys
import time

import numpy as np
import scipy
import scipy.sparse as sp

import masilc
from masilc import GaussianNoise, ILCProblem, LTVAgent, MultiAgentSystem, Topology

N_STATE = 3


# ---------------------------------------------------------------- helpers
def peak_rss_mb() -> float:
    """Peak resident set size of this process so far, in MiB."""
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return rss / 2**20 if sys.platform == "darwin" else rss / 1024  # bytes on macOS, KiB on Linux


def timed(fn, repeat: int):
    """Run ``fn`` ``repeat`` times; return (list of seconds, last result)."""
    times, out = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return times, out


def fmt_s(sec: float | None) -> str:
    if sec is None:
        return "-"
    if sec < 1e-3:
        return f"{sec * 1e6:.0f} us"
    if sec < 1.0:
        return f"{sec * 1e3:.1f} ms"
    return f"{sec:.2f} s"


def say(msg: str) -> None:
    print(msg, flush=True)


def random_ltv(rng: np.random.Generator, M: int, N: int, n: int = N_STATE, a0: float = 0.9):
    """Stacked random LTV data: A (M, N, n, n) = a0 I + 0.05 randn, b, c (M, N, n) randn.

    c is corrected so that every IOCP c[t]·b[t] (c[t] is c(t+1)) has
    magnitude in [0.5, 1.5] with a random sign: Assumption 2 holds by a margin,
    so identification never trips on a near-zero IOCP.
    """
    A = a0 * np.eye(n) + 0.05 * rng.standard_normal((M, N, n, n))
    b = rng.standard_normal((M, N, n))
    c = rng.standard_normal((M, N, n))
    target = rng.uniform(0.5, 1.5, (M, N)) * rng.choice([-1.0, 1.0], (M, N))
    cb = np.einsum("mti,mti->mt", c, b)
    bb = np.einsum("mti,mti->mt", b, b)
    c += ((target - cb) / bb)[..., None] * b
    return A, b, c


def build_system(A, b, c, N, **kw):
    """LTVAgents from stacked arrays and the MultiAgentSystem; returns (system, agent s, system s)."""
    t0 = time.perf_counter()
    agents = [LTVAgent(A[j], b[j], c[j]) for j in range(A.shape[0])]
    t1 = time.perf_counter()
    plant = MultiAgentSystem(agents, horizon=N, **kw)
    t2 = time.perf_counter()
    return plant, t1 - t0, t2 - t1


# ------------------------------------------------ plain Python loop baseline
def loop_trial(A, b, c, x0, u):
    """One agent, one trial: x(t+1) = A(t) x(t) + b(t) u(t), y(t+1) = c(t+1) x(t+1)."""
    x = x0.copy()
    y = np.empty(u.shape[0])
    for t in range(u.shape[0]):
        x = A[t] @ x + b[t] * u[t]
        y[t] = c[t] @ x
    return y


def loop_run_trials(A, b, c, x0, U, agents):
    """For each trial, for each agent in ``agents``, for t: the loop above. U (B, M, N) -> (B, len(agents), N)."""
    Y = np.empty((U.shape[0], len(agents), U.shape[2]))
    for k in range(U.shape[0]):
        for jj, j in enumerate(agents):
            Y[k, jj] = loop_trial(A[j], b[j], c[j], x0, U[k, j])
    return Y


def loop_identify(A, b, c, x0, u0: float, delta: float, agents):
    """The 1 + N identification trials by the loop, then the differences.

    Returns (iocp (m, N), lifted (m, N, N)) for the agents in ``agents``.
    """
    N = A.shape[1]
    m = len(agents)
    Y = np.empty((N + 1, m, N))
    for k in range(N + 1):                       # trial 0: base input; trial k: + delta at t = k-1
        for jj, j in enumerate(agents):
            u = np.full(N, u0)
            if k:
                u[k - 1] += delta
            Y[k, jj] = loop_trial(A[j], b[j], c[j], x0, u)
    lifted = np.zeros((m, N, N))
    iocp = np.empty((m, N))
    for jj in range(m):
        for s in range(N):
            lifted[jj, :, s] = (Y[s + 1, jj] - Y[0, jj]) / delta
        iocp[jj] = np.diagonal(lifted[jj])
    return iocp, lifted


# ------------------------------------- alternative inner loops (--kernels)
def stacked_agent_last(plant: MultiAgentSystem):
    """A (N, n, n, M), b, c (N, n, M), x0 (n, M): agents on the last (contiguous) axis."""
    mats = [a.matrices(plant.horizon) for a in plant.agents]
    A = np.ascontiguousarray(np.stack([m[0] for m in mats], axis=-1))
    b = np.ascontiguousarray(np.stack([m[1] for m in mats], axis=-1))
    c = np.ascontiguousarray(np.stack([m[2] for m in mats], axis=-1))
    x0 = np.stack([a.x0 for a in plant.agents], axis=-1)
    return A, b, c, x0


def sim_batch_last_matmul(A, b, c, x0, u):
    """Alternative: trials last, x (m, n, B), one batched matmul (m, n, n) @ (m, n, B) per step.

    Takes the agents-last arrays and moves the agent axis first for matmul.
    """
    Am = np.ascontiguousarray(np.moveaxis(A, -1, 1))          # (N, m, n, n)
    bm = np.ascontiguousarray(np.moveaxis(b, -1, 1))          # (N, m, n)
    cm = np.ascontiguousarray(np.moveaxis(c, -1, 1))[:, :, None, :]  # (N, m, 1, n)
    B, m, N = u.shape
    ut = np.ascontiguousarray(u.transpose(2, 1, 0))           # (N, m, B)
    x = np.broadcast_to(x0.T[:, :, None], (m, x0.shape[0], B)).copy()
    y = np.empty((N, m, B))
    for t in range(N):
        x = Am[t] @ x + bm[t][:, :, None] * ut[t][:, None, :]
        y[t] = (cm[t] @ x)[:, 0, :]
    return y.transpose(2, 1, 0)


# ------------------------------------------------------------ environment
def print_environment() -> None:
    say("=" * 100)
    say("masilc core benchmark")
    say("=" * 100)
    try:
        aff = len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        aff = "n/a"
    say(f"machine   : {platform.machine()} {platform.system()} {platform.release()}; "
        f"os.cpu_count() = {os.cpu_count()}, usable by this process = {aff}")
    say(f"versions  : Python {platform.python_version()}, numpy {np.__version__}, scipy {scipy.__version__}, "
        f"masilc {masilc.__version__}")
    try:
        cfg = np.show_config(mode="dicts")["Build Dependencies"]
        blas, lapack = cfg.get("blas", {}), cfg.get("lapack", {})
        say(f"numpy BLAS: {blas.get('name', '?')} {blas.get('version', '')}; "
            f"LAPACK: {lapack.get('name', '?')} {lapack.get('version', '')}")
    except Exception:  # older numpy without mode="dicts"
        say("numpy BLAS: (np.show_config(mode='dicts') unavailable)")
    env = {k: os.environ[k] for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS") if k in os.environ}
    say(f"thread env: {env or 'none of OMP/OPENBLAS/MKL_NUM_THREADS set'}")
    try:
        from threadpoolctl import threadpool_info
        for p in threadpool_info():
            say(f"threadpool: {p.get('user_api')} / {p.get('internal_api')} {p.get('version')}: "
                f"{p.get('num_threads')} threads ({p.get('filepath')})")
    except ImportError:
        say("threadpool: threadpoolctl not installed (skipped)")
    say("note      : the simulator's per-step einsum is single-threaded numpy; BLAS threads barely matter here")
    say("")


# ------------------------------------------------------------------ cases
def case1(args, rng, rows, kernels):
    M, N = 1000, 1000
    say(f"[1] one trial, M = {M}, n = {N_STATE}, N = {N} ...")
    A, b, c = random_ltv(rng, M, N)
    plant, t_agents, t_sys = build_system(A, b, c, N)
    u = rng.standard_normal((M, N))
    U = u[None]
    times, Y = timed(lambda: plant.run_trials(U), args.repeat)
    rows.append(dict(case="1", what=f"run_trials, 1 trial, M={M}, N={N}", times=times, target=0.1,
                     note=f"construction (not timed): LTVAgents {fmt_s(t_agents)}, MultiAgentSystem {fmt_s(t_sys)}"))

    sub = list(range(min(args.loop_agents1, M)))
    x0 = np.zeros(N_STATE)
    ltimes, Yl = timed(lambda: loop_run_trials(A, b, c, x0, U, sub), args.loop_repeat)
    scale = M / len(sub)
    diff = float(np.abs(Yl - Y[:, sub]).max())
    how = "all agents" if len(sub) == M else f"{len(sub)} agents, x{scale:.4g} extrapolated linearly"
    rows.append(dict(case="1", what=f"  Python loop baseline ({how})", times=[t * scale for t in ltimes],
                     baseline_of=rows[-1], note=f"max |y_vec - y_loop| over {len(sub)} agents = {diff:.2e}"))
    if kernels is not None:
        kernels.append(("1", f"M={M} N={N} B=1", plant, U))


def case2(args, rng, rows, kernels):
    M, N = 100, 200
    say(f"[2] noise-free identification, M = {M}, N = {N} ({N + 1} trials) ...")
    A, b, c = random_ltv(rng, M, N)
    plant, t_agents, t_sys = build_system(A, b, c, N)
    times, res = timed(lambda: masilc.identify(plant, u0=0.1), args.repeat)
    true_err = float(np.abs(res.iocp - plant.iocp()).max())
    rows.append(dict(case="2", what=f"identify, M={M}, N={N}, {res.trials} trials", times=times, target=1.0,
                     note=f"construction {fmt_s(t_agents + t_sys)}; max |iocp_hat - iocp_true| = {true_err:.2e}"))

    sub = list(range(min(args.loop_agents2, M)))
    x0 = np.zeros(N_STATE)
    ltimes, (iocp_l, lifted_l) = timed(lambda: loop_identify(A, b, c, x0, 0.1, 1.0, sub), args.loop_repeat)
    scale = M / len(sub)
    d_iocp = float(np.abs(iocp_l - res.iocp[sub]).max())
    d_lift = float(np.abs(lifted_l - res.lifted[sub]).max())
    how = "all agents" if len(sub) == M else f"{len(sub)} agents, x{scale:.4g} extrapolated linearly"
    rows.append(dict(case="2", what=f"  Python loop baseline ({how})", times=[t * scale for t in ltimes],
                     baseline_of=rows[-1],
                     note=f"max diff vs identify on {len(sub)} agents: iocp {d_iocp:.2e}, lifted {d_lift:.2e}"))
    if kernels is not None:
        U = masilc.plan_identification(0.1, n_agents=M, horizon=N).inputs()
        kernels.append(("2", f"M={M} N={N} B={N + 1}", plant, U))


def example2_agents(N: int):
    """The four agents of the paper's eqs. 5.1-5.4 (Examples 1 and 2)."""
    def A(t):
        return np.array([[1.0, 0.009, 0.0], [0.0, 1.0, 0.009], [-0.0540, -0.2711, 0.237 - 0.27 * np.exp(-2.0 * t)]])

    out = []
    for c2, c3, c3t in ((30, 84, 30), (30, 55, 30), (30, 75, 20), (25, 60, 30)):
        out.append(LTVAgent(A, [0.0, 0.0, 0.009], lambda t, c2=c2, c3=c3, c3t=c3t: [6.0, c2, c3 + c3t * np.exp(-2.0 * t)]))
    return out


def case3(args, rng, rows, kernels):
    M, N, Q, delta, std = 4, 80, 100, 10.0, 0.01
    say(f"[3] noisy identification (Example 2), M = {M}, N = {N}, Q = {Q} ({Q * (N + 1)} trials) ...")
    t0 = time.perf_counter()
    plant = MultiAgentSystem(example2_agents(N), horizon=N, noise=GaussianNoise(std), rng=2)
    t_cons = time.perf_counter() - t0
    times, res = timed(lambda: masilc.identify(plant, u0=0.1, delta=delta, repeats=Q), args.repeat)
    err = float(np.abs(res.iocp - plant.iocp()).max())
    se = np.sqrt(2) * std / delta / np.sqrt(Q)  # Theorem 3: var of one estimate 2 chi^2 / delta^2
    rows.append(dict(case="3", what=f"identify + noise, M={M}, N={N}, Q={Q}, {res.trials} trials", times=times,
                     note=f"construction {fmt_s(t_cons)}; max |iocp_hat - true| = {err:.1e} (theory s.e. {se:.1e})"))
    if kernels is not None:
        U = masilc.plan_identification(0.1, delta, Q, n_agents=M, horizon=N).inputs()
        kernels.append(("3", f"M={M} N={N} B={Q * (N + 1)}", plant, U))


def case4(args, rng, rows, kernels):
    M, N, K = 1000, 200, 20
    say(f"[4] full masilc.run, M = {M}, N = {N}, {K} iterations, sparse ring, analysis=False ...")
    # A = 0.2 I + 0.05 randn: with 0.9 I the Markov parameters c Phi b decay so slowly that the learning
    # error grows by ~1e12 over 20 iterations (transient growth; rho = ||I - P|| of this ring is ~1).
    # The timing does not depend on the values; this keeps the run's numbers meaningful.
    A, b, c = random_ltv(rng, M, N, a0=0.2)
    plant, t_agents, t_sys = build_system(A, b, c, N)
    t0 = time.perf_counter()
    j = np.arange(M)
    adj = sp.csr_array((np.full(M, 0.5), (j, (j - 1) % M)), shape=(M, M))  # row j receives from j-1
    pin = np.zeros(M)
    pin[0] = 0.5
    topo = Topology.from_adjacency(adj, pin)
    t = np.arange(1, N + 1)
    problem = ILCProblem(reference=np.sin(2 * np.pi * t / N), topology=topo, u0=0.1)
    t_topo = time.perf_counter() - t0

    ident = []

    def one_run():
        start = time.perf_counter()

        def cb(k, emax):  # k = 0 comes right after identification + law.init
            if k == 0:
                ident.append(time.perf_counter() - start)

        return masilc.run(plant, problem, callback=cb, options=masilc.RunOptions(iterations=K, analysis=False))

    times, hist = timed(one_run, args.repeat)
    e = hist.error_max
    rows.append(dict(case="4", what=f"run, M={M}, N={N}, K={K}, ring, A=0.2I+.05randn, analysis=False",
                     times=times,
                     note=f"construction {fmt_s(t_agents + t_sys + t_topo)}; of which identification "
                          f"(201 trials) median {fmt_s(statistics.median(ident))}; "
                          f"max|e| iter 0 -> {len(e) - 1}: {float(np.max(e[0])):.3g} -> {float(np.max(e[-1])):.3g}"))
    if kernels is not None:
        U = masilc.plan_identification(0.1, n_agents=M, horizon=N).inputs()
        kernels.append(("4", f"M={M} N={N} B={N + 1} (the identify of run)", plant, U))


# ------------------------------------------------------------------ report
def print_table(rows) -> None:
    say("")
    say("Results (median / min over repeats; 'first' = first, cold repeat; target judged on the median)")
    head = f"{'case':<4} {'what':<66} {'reps':>4} {'median':>9} {'min':>9} {'first':>9} {'target':>8} {'met?':>5} {'speed-up':>9}"
    say("-" * len(head))
    say(head)
    say("-" * len(head))
    for r in rows:
        med, mn, first = statistics.median(r["times"]), min(r["times"]), r["times"][0]
        target = r.get("target")
        met = "-" if target is None else ("YES" if med < target else "NO")
        tgt = "-" if target is None else f"< {fmt_s(target)}"
        speed = "-"
        if "baseline_of" in r:
            speed = f"{med / statistics.median(r['baseline_of']['times']):.0f}x"
        say(f"{r['case']:<4} {r['what']:<66} {len(r['times']):>4} {fmt_s(med):>9} {fmt_s(mn):>9} "
            f"{fmt_s(first):>9} {tgt:>8} {met:>5} {speed:>9}")
        if r.get("note"):
            say(f"{'':<5}  {r['note']}")
    say("-" * len(head))
    say("speed-up = loop-baseline median / vectorised median of the row above")


def run_kernels(kernels, repeat: int) -> None:
    say("")
    say(f"Simulator inner loop alternatives (noise-free outputs only; median / min of {repeat}; "
        "array re-layout done once, not timed)")
    head = (f"{'case':<4} {'shape':<44} {'src (agents-last einsum)':>25} "
            f"{'batch-last matmul':>21} {'max |diff|':>11}")
    say("-" * len(head))
    say(head)
    say("-" * len(head))
    for case, shape, plant, U in kernels:
        arrs = stacked_agent_last(plant)
        t_src, y_src = timed(lambda: plant.noise_free_outputs(U), repeat)
        t_bl, y_bl = timed(lambda: sim_batch_last_matmul(*arrs, U), repeat)
        diff = float(np.abs(y_bl - y_src).max())

        def cell(ts):
            return f"{fmt_s(statistics.median(ts))} / {fmt_s(min(ts))}"

        say(f"{case:<4} {shape:<44} {cell(t_src):>25} {cell(t_bl):>21} {diff:>11.1e}")
        del y_src, y_bl
    say("-" * len(head))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--repeat", type=int, default=5, help="timing repeats of each vectorised case (default 5)")
    p.add_argument("--loop-repeat", type=int, default=None,
                   help="repeats of the Python-loop baselines (default min(3, --repeat))")
    p.add_argument("--loop-agents1", type=int, default=1000,
                   help="agents the case-1 loop runs; fewer -> linear extrapolation (default 1000 = all)")
    p.add_argument("--loop-agents2", type=int, default=10,
                   help="agents the case-2 loop runs; fewer -> linear extrapolation (default 10 of 100)")
    p.add_argument("--cases", default="1,2,3,4", help="comma-separated cases to run (default 1,2,3,4)")
    p.add_argument("--kernels", action="store_true",
                   help="also time alternative simulator inner loops (not in src) on the cases' shapes")
    p.add_argument("--seed", type=int, default=0, help="seed of the random agents and inputs")
    args = p.parse_args(argv)
    if args.repeat < 1:
        p.error("--repeat must be >= 1")
    if args.loop_repeat is None:
        args.loop_repeat = min(3, args.repeat)
    if args.loop_repeat < 1 or args.loop_agents1 < 1 or args.loop_agents2 < 1:
        p.error("--loop-repeat, --loop-agents1 and --loop-agents2 must be >= 1")
    cases = {s.strip() for s in args.cases.split(",") if s.strip()}
    unknown = cases - {"1", "2", "3", "4"}
    if unknown:
        p.error(f"--cases: unknown case(s) {sorted(unknown)}")

    print_environment()
    rng = np.random.default_rng(args.seed)
    rows: list[dict] = []
    kernels: list | None = [] if args.kernels else None
    peaks = []
    for name, fn in (("1", case1), ("2", case2), ("3", case3), ("4", case4)):
        if name in cases:
            fn(args, rng, rows, kernels)
            peaks.append((name, peak_rss_mb()))
    print_table(rows)
    say("peak RSS (ru_maxrss, cumulative) after case: "
        + ", ".join(f"{n}: {mb:.0f} MiB" for n, mb in peaks))
    if kernels:
        run_kernels(kernels, min(3, args.repeat))
        say(f"peak RSS after the kernel comparison: {peak_rss_mb():.0f} MiB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
