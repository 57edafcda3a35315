"""Plant-trial cost of learning: the targets of identification "auto" + law "auto" (run by hand).

    python benchmarks/bench_learning.py            # all four cases
    python benchmarks/bench_learning.py ex1 hidden # some of them

Every plant trial is counted, identification included; errors are the
true (noise-free) max_{j,t} |e| that the simulator knows.  Cases:

ex1     Example 1, noise-free: total trials until max|e| < 1e-3 (target <= 20; paper law: 133).
ex2     Example 2 (noise std 0.01): true max|e| after at most 200 plant trials in all,
        mean of 5 seeds (target <= 0.005; paper law with delta = 10, Q = 100: 0.0288 after 8,200).
ex3     Example 3 (noise std 0.02), input_limit = 20, seeds 1..5: true max|e| at k = 60 (target <= 0.33,
        physical limit 0.299), no iteration above the initial error, no input beyond the limit.
hidden  random stable LTV agents on a random directed graph (seeds 0..9, never tuned on):
        auto never blows up and never needs more trials than the paper law; where auto does not reach
        the tolerance, the least-squares optimum within |u| <= 1e4 on the true model says whether any
        law with such inputs could.
"""

from __future__ import annotations

import sys
import time
import warnings

import numpy as np

from masilc import ConvergenceWarning, ILCProblem, LTVAgent, MultiAgentSystem, RunOptions, Safeguards, Topology, run
from masilc.identification.auto import AutoDesign
from masilc.identification.design import NStepDesign
from masilc.identification.spec import IdentificationSpec
from masilc.laws.adaptive import refined_law
from masilc.laws.base import available_laws, make_law
from masilc.laws.reciprocal import ReciprocalIOCPLaw
from masilc.scenario import builtin_scenario_path, load_scenario

warnings.simplefilter("ignore", ConvergenceWarning)


def auto_law(iterations: int, tolerance: float | None):
    """The law "auto" (recommend on the identified data), wrapped for auto's online refinement."""
    if "auto" not in available_laws():
        raise SystemExit("the law 'auto' is not available in this checkout")
    kwargs = {"iterations": iterations}
    if tolerance is not None:
        kwargs["tolerance"] = tolerance
    spec = IdentificationSpec(design=AutoDesign(), refine=None)
    return refined_law(make_law("auto", **kwargs), spec)


def trials_to(hist, tol):
    e = hist.true_error_max.max(axis=1)
    first = hist.identification_trials + hist.learning_trials - hist.iterations
    hit = np.flatnonzero(e <= tol)
    return None if not hit.size else int(first + hit[0])


def chosen(hist) -> str:
    d = hist.identification.details or {}
    law = hist.metadata.get("law_params") or {}
    return f"identification: {d.get('reason', hist.identification.method)} | law: {law}"


def case_ex1():
    sc = load_scenario(builtin_scenario_path("example1"))
    tol, K = 1e-3, 200
    t0 = time.perf_counter()
    h = run(sc.plant(), sc.problem(), law=auto_law(K, tol),
            identification=IdentificationSpec(design=AutoDesign(delta=1.0)),
            options=RunOptions(iterations=K, tolerance=tol))
    total = trials_to(h, tol)
    e = h.true_error_max.max(axis=1)
    print(f"ex1: auto + auto: {h.identification_trials} identification + {h.learning_trials} learning trials; "
          f"total trials to max|e| < 1e-3: {total} (target <= 20; paper law 133)  [{time.perf_counter() - t0:.1f} s]")
    print(f"     true max|e| per learning trial: {' '.join(f'{x:.3g}' for x in e)}; peak/initial {e.max() / e[0]:.4g}")
    print("     " + chosen(h))
    choice = h.metadata.get("law_choice") or {}
    if choice:
        print("     auto chose: " + str(choice.get("reason")))
    return total


def case_ex2(seeds=(1, 2, 3, 4, 5), budget=200):
    sc = load_scenario(builtin_scenario_path("example2"))
    finals = []
    for seed in seeds:
        # auto spends 6 identification trials on this plant; the probe decides, so look first
        plant = sc.plant(seed)
        design = AutoDesign(delta=float(sc.delta[0]))
        probe = run(sc.plant(seed), sc.problem(), identification=IdentificationSpec(design=design),
                    options=RunOptions(iterations=0, analysis=False))
        K = budget - probe.identification_trials
        h = run(plant, sc.problem(), law=auto_law(K, None), identification=IdentificationSpec(design=design),
                options=RunOptions(iterations=K))
        assert h.identification_trials + h.learning_trials <= budget
        finals.append(float(h.true_error_max[-1].max()))
        print(f"ex2 seed {seed}: {h.identification_trials} + {h.learning_trials} trials, true max|e| {finals[-1]:.4g} "
              f"(measured {float(h.error_max[-1].max()):.4g}); the trial before it: true "
              f"{float(h.true_error_max[-2].max()):.4g}")
    print(f"ex2: mean true max|e| after {budget} plant trials: {np.mean(finals):.4g} (target <= 0.005; "
          f"paper law 0.0288 after 8,200)")
    print("     " + chosen(h))
    return float(np.mean(finals))


def case_ex3(seeds=(1, 2, 3, 4, 5)):
    sc = load_scenario(builtin_scenario_path("example3"))
    limit = 20.0
    K = 60
    rows = []
    for seed in seeds:
        h = run(sc.plant(seed), sc.problem(), law=auto_law(K, None), safeguards=Safeguards(input_limit=limit),
                identification=IdentificationSpec(design=AutoDesign(delta=float(sc.delta[0]))),
                options=RunOptions(iterations=K))
        e = h.true_error_max.max(axis=1)
        umax = float(np.abs(h.inputs).max())
        rows.append((e[-1], e.max() / e[0], umax))
        print(f"ex3 seed {seed}: {h.identification_trials} identification + {h.learning_trials} learning trials; true "
              f"max|e| at k = {h.iterations}: {e[-1]:.4g}; max over k of max|e|/initial {e.max() / e[0]:.6g}; "
              f"iterations above the initial error: {int(np.sum(e[1:] > e[0]))}; max|u| sent {umax:.4g} "
              f"(limit {limit:g}); stop: {h.metadata['stop_reason']}")
    r = np.array(rows)
    print(f"ex3: true max|e| at k = {K}: mean {r[:, 0].mean():.4g}, worst {r[:, 0].max():.4g} (target <= 0.33, "
          f"physical limit 0.299); worst max|e|/initial {r[:, 1].max():.6g} (target <= 1); max|u| {r[:, 2].max():.4g}")
    print("     " + chosen(h))
    return float(r[:, 0].max())


def hidden_case(seed: int):
    """Random stable LTV agents and a random directed graph with Assumption 1, from a seed."""
    rng = np.random.default_rng(1000 + seed)
    M = int(rng.integers(3, 7))
    N = int(rng.integers(20, 50))
    agents = []
    for _ in range(M):
        n = int(rng.integers(1, 4))
        A0 = rng.normal(size=(n, n))
        A0 *= rng.uniform(0.3, 0.9) / max(np.max(np.abs(np.linalg.eigvals(A0))), 1e-9)
        D = rng.normal(scale=0.05, size=(n, n))
        b = rng.normal(size=n)
        c = rng.normal(size=n)
        if abs(c @ b) < 0.3:
            b = b + np.sign(c @ b or 1.0) * 0.5 * c / (c @ c)
        w = rng.uniform(0.5, 2.0)
        agents.append(LTVAgent(lambda t, A0=A0, D=D, w=w: A0 + D * np.sin(w * t), b=b,
                               c=lambda t, c=c, w=w: c * (1 + 0.1 * np.cos(w * t))))
    # a random spanning tree from the pinned agents, plus random extra edges
    order = rng.permutation(M)
    adj = np.zeros((M, M))
    pin = np.zeros(M)
    pin[order[0]] = rng.uniform(0.3, 0.8)
    for i, j in enumerate(order[1:], start=1):
        parent = order[rng.integers(0, i)]
        adj[j, parent] = rng.uniform(0.2, 0.6)
    extra = rng.random((M, M)) < 0.2
    np.fill_diagonal(extra, False)
    adj = np.where(extra & (adj == 0), rng.uniform(0.05, 0.2, size=(M, M)), adj)
    topo = Topology.from_adjacency(adj, pin)
    t = np.arange(1, N + 1)
    ref = np.sin(2 * np.pi * t / N * rng.uniform(0.5, 2.0)) + 0.3 * rng.normal()
    return MultiAgentSystem(agents, N), ILCProblem(ref, topo, 0.0)


def physical_limit(plant, problem, bound=1e4):
    """max_j of the least-squares optimum of max|e_j| with |u| <= bound, on the true model (N-step, noise-free)."""
    from scipy.optimize import lsq_linear

    from masilc.laws.optimal import NormOptimalLaw

    ident = run(plant, problem, law=NormOptimalLaw(),
                identification=IdentificationSpec(design=NStepDesign(delta=1.0)),
                options=RunOptions(iterations=0, analysis=False)).identification
    y0 = ident.base_outputs.mean(axis=0)
    worst = 0.0
    for j in range(problem.n_agents):
        r = problem.reference - y0[j] + ident.lifted[j] @ problem.u0[j]
        x = lsq_linear(ident.lifted[j], r, bounds=(-bound, bound), method="bvls", tol=1e-14).x
        worst = max(worst, float(np.abs(r - ident.lifted[j] @ x).max()))
    return worst


def case_hidden(seeds=range(10), K=300, tol=1e-3):
    worse = blown = 0
    for seed in seeds:
        plant, problem = hidden_case(seed)
        paper = run(plant, problem, law=ReciprocalIOCPLaw(),
                    identification=IdentificationSpec(design=NStepDesign(delta=1.0)),
                    options=RunOptions(iterations=K, tolerance=tol, analysis=False))
        auto = run(plant, problem, law=auto_law(K, tol),
                   identification=IdentificationSpec(design=AutoDesign(delta=1.0)),
                   options=RunOptions(iterations=K, tolerance=tol, analysis=False))
        tp, ta = trials_to(paper, tol), trials_to(auto, tol)
        e_auto = auto.true_error_max.max(axis=1)
        e_paper = paper.true_error_max.max(axis=1)
        blew = bool(e_auto.max() > e_auto[0] * (1 + 1e-9))
        more = (ta is None and tp is not None) or (ta is not None and tp is not None and ta > tp)
        worse += more
        blown += blew
        print(f"hidden seed {seed}: M = {problem.n_agents}, N = {problem.horizon}, rho(I-P) = "
              f"{problem.topology.spectral_radius:.3f}; total trials to {tol:g}: paper {tp}, auto {ta} "
              f"({auto.identification_trials} identification); auto peak/initial {e_auto.max() / e_auto[0]:.3g}, "
              f"final {e_auto[-1]:.3g}, max|u| {np.abs(auto.inputs).max():.3g}; paper peak/initial "
              f"{e_paper.max() / e_paper[0]:.3g}, max|u| {np.abs(paper.inputs).max():.3g}"
              + ("  MORE TRIALS" if more else "") + ("  ROSE ABOVE INITIAL" if blew else ""))
        if ta is None:
            print(f"     least-squares optimum with |u| <= 1e4 on the true model: max|e| {physical_limit(plant, problem):.3g}")
    print(f"hidden: auto rose above its initial error in {blown} of {len(list(seeds))} cases and needed more "
          f"trials than the paper law in {worse}")
    return blown, worse


CASES = {"ex1": case_ex1, "ex2": case_ex2, "ex3": case_ex3, "hidden": case_hidden}

if __name__ == "__main__":
    names = sys.argv[1:] or list(CASES)
    for name in names:
        CASES[name]()
