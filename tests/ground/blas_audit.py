"""Run masilc's BLAS-heavy paths in a fresh interpreter and record the BLAS threads every call saw.

Run by tests/ground/test_blas_threads.py as ``python blas_audit.py OUT.json [quick]``.  A
profile hook sees every call from masilc's own code into numpy.linalg,
scipy.linalg, scipy.sparse.linalg and scipy.optimize, and into masilc._batched
with a stacked operand (other matrix products, which the profiler does not
see, run in the same blocks as these calls); for each
it records the call site (file, enclosing function)
and the largest thread count of any BLAS library loaded at that moment, as
threadpoolctl reports it.  A library that loads later starts at 2 threads
(what OpenBLAS does on a two-core machine), whatever this machine has, so
that a call escaping the cap shows as 2.

The process must be fresh: the first ``import scipy.linalg`` loads SciPy's
own OpenBLAS, and a cap opened before that import does not cover it.
"""

from __future__ import annotations

import collections
import dataclasses
import json
import sys
import warnings

import numpy as np
from threadpoolctl import ThreadpoolController
from masilc import IdentificationSpec, RunOptions

SRC = "/masilc/"
LIBS = ("/numpy/linalg/", "/scipy/linalg/", "/scipy/sparse/linalg/", "/scipy/optimize/",
        "/scipy/_lib/_util.py")   # the last: SciPy's wrapper around most scipy.linalg functions
BATCHED = "/masilc/_batched.py"   # its matvec/rmatvec: np.matmul, one BLAS matrix-vector product per agent
START_THREADS = 2

seen: dict = collections.defaultdict(collections.Counter)
_known: dict = {"modules": -1, "libs": set(), "limiters": [], "blas": []}


def _blas_threads() -> int:
    """The largest thread count of the BLAS libraries loaded, asked of each library now.

    The controllers are listed again only when a module was imported since the last look (as
    :func:`_start_new_libraries` does): listing the loaded libraries costs milliseconds, asking a
    listed one for its threads microseconds.
    """
    return max(c.num_threads for c in _known["blas"])


def _start_new_libraries() -> None:
    """Libraries loaded since the last look start at START_THREADS (not restored: that is their default)."""
    if len(sys.modules) == _known["modules"]:
        return
    _known["modules"] = len(sys.modules)
    ctl = ThreadpoolController()
    _known["blas"] = [c for c in ctl.lib_controllers if c.user_api == "blas"]
    new = [c for c in _known["blas"] if c.filepath not in _known["libs"]]
    for c in new:
        _known["libs"].add(c.filepath)
        c.set_num_threads(START_THREADS)


def _site(frame) -> str | None:
    name = frame.f_code.co_filename.replace("\\", "/")
    if SRC not in name or "/tests/" in name:
        return None
    return name.rsplit(SRC, 1)[1] + "::" + frame.f_code.co_name


def _profile(frame, event, arg):
    if event == "call":
        _start_new_libraries()
        callee = frame.f_code.co_filename.replace("\\", "/")
        if callee.endswith(BATCHED) and np.ndim(frame.f_locals.get("A")) != 3:
            return   # a diagonal operand: an elementwise product, no BLAS
        if frame.f_code.co_name in ("__new__", "__init__", "__getattr__"):
            return   # making an object (a LinearOperator) or a module's lazy attribute (an import): no arithmetic
        if frame.f_back is not None and (any(s in callee for s in LIBS) or callee.endswith(BATCHED)):
            site = _site(frame.f_back)
            if site is not None:
                seen[site][_blas_threads()] += 1


def drive(quick: bool) -> None:
    """The paths: law builds, recommend, analysis (dense and sparse), identification, faults."""
    import masilc.analysis.convergence as convergence
    import masilc.numerics.radius as radius
    import masilc.analysis.spectral as spectral
    import masilc.system.topology as topology
    from masilc import Topology, make_law, run
    from masilc.analysis.faults import network_analysis, shift_analysis
    from masilc.identification.comb import CombDesign
    from masilc.identification.diagnostics import diagnose
    from masilc.laws import ConstrainedLaw, NormOptimalLaw
    from masilc.system.plant import TrialFunctionPlant
    from masilc.tuning import AutoLaw
    from masilc.tuning.recommendation import recommend
    from masilc.laws.adaptive import AdaptiveLaw
    from masilc.scenario import builtin_scenario_path, load_scenario
    from masilc.system.faults import free_response

    ex1 = load_scenario(builtin_scenario_path("example1"))
    problem, P = ex1.problem(), ex1.problem().topology.P
    h = run(ex1.plant(), problem, law=NormOptimalLaw(), options=RunOptions(iterations=2))
    if quick:
        return
    for kind in ("gradient", "polynomial", "pd-type", "max-norm"):
        run(ex1.plant(), problem, law=make_law(kind), options=RunOptions(iterations=2))
    run(ex1.plant(), problem, law=AutoLaw(iterations=6, limit=20.0), options=RunOptions(iterations=2))
    # the figures a recommendation computes when they are read (monotone limits, ‖T‖₂ of each family's fastest)
    recommend(problem, h.identification, iterations=6, input_limit=20.0).to_dict()
    run(ex1.plant(), problem, law=AdaptiveLaw(base=NormOptimalLaw()),
        identification=IdentificationSpec(design=CombDesign(8, delta=1.0)), options=RunOptions(iterations=2))
    # refinement with forgetting (stabilised: identification/banded.py's regular solves), rls and broyden
    for refine in ("rls", "broyden"):
        run(ex1.plant(), problem, law=AdaptiveLaw(base=NormOptimalLaw(), refine=refine, forgetting=0.9),
            options=RunOptions(iterations=2))
    # the forecast on a model whose output gain drifts (auto's choice for a drifting plant)
    from masilc.analysis.drift_forecast import drifting_forecast
    drifting_forecast(NormOptimalLaw(), problem, h.identification, 3, 0.01, 0.001, offset=5, sequences=2)
    ex2 = load_scenario(builtin_scenario_path("example2"))
    run(ex2.plant(), ex2.problem(), law=AutoLaw(iterations=4),
        identification=IdentificationSpec(delta=10.0, repeats=3), options=RunOptions(iterations=1))   # noise-aware
    # the input limit as a box-constrained QP (numerics/boxqp.py), for all agents and for one
    boxed = ConstrainedLaw(base=NormOptimalLaw(), limit=0.5)
    hb = run(ex1.plant(), problem, law=boxed, options=RunOptions(iterations=2))
    one = boxed.agent_state(boxed.init(problem, hb.identification), 0)
    for agent_state in (one,                                          # H_j and H_j⁻¹ kept: one product
                        dataclasses.replace(one, inverse=None),       # H_j alone: box_qp's own solves
                        dataclasses.replace(one, hessian=None, inverse=None)):   # lsq_linear
        boxed.agent_step(agent_state, 0, hb.inputs[0][0], hb.outputs[0][0], np.ones(ex1.horizon))
    # supervision's re-identification around the best input, its perturbations kept within the
    # envelope: a plant whose response turns over once the first identification is done
    sim, N = ex1.plant(), ex1.horizon
    base = sim.run_trials(np.full((1, len(ex1.agents), N), 0.1))[0]
    sent = []

    def turned(u):
        sent.append(1)
        y = sim.run_trials(np.asarray(u)[None])[0]
        return y if len(sent) <= N + 1 else 2 * base - y

    run(TrialFunctionPlant(turned, len(ex1.agents), N), problem, options=RunOptions(iterations=200, analysis=False))
    G, law = h.identification.lifted, NormOptimalLaw()
    K = law.operator(law.init(problem, h.identification), 0)
    shift_analysis(convergence.lifted_error_map(G, K, P), free_response(ex1.agents, ex1.horizon), std=0.01, bound=0.01)
    network_analysis(load_scenario(builtin_scenario_path("example1_packet_loss")).network())
    convergence.momentum_rate(G, K, P, 0.3)
    convergence.predict_errors(G, K, P, np.ones(G.shape[:2]), 3)
    diagnose(h.identification.iocp, np.ones_like(h.identification.iocp), 4, np.full(4, 0.01), 50, P=P, warn=False)
    # the scalable paths, at small sizes: sparse radius and norm, Lanczos on T^T T, the periodic power method
    topology.DENSE_LIMIT = 2
    convergence.DENSE_MAP_LIMIT = convergence.PERIODIC_DENSE_LIMIT = convergence.DENSE_EIG_LIMIT = 100
    M, dense_limit = 40, radius.DENSE_LIMIT
    L = np.eye(M) - np.roll(np.eye(M), -1, axis=1)          # a directed cycle: one strong component
    for weight, limit in ((0.5, 2), (1.2, dense_limit), (1.2, 2)):  # I - P nonnegative; signed: dense, ARPACK
        radius.DENSE_LIMIT = limit
        ring = Topology(L * weight, np.eye(M)[0] * 0.5)
        ring.rho_bounds(), ring.spectral_radius_bounds()
    convergence.analyze(ring, np.tile(np.tril(np.ones((10, 10))), (M, 1, 1)), np.full((M, 10, 10), 0.01), warn=False)
    convergence.analyze(problem.topology, G, K, warn=False)
    convergence.periodic_rate(G, [(K, None), (0.5 * K, None)], P)
    T = spectral.error_map_operator(G, K, P)   # T applied by a caller, outside masilc's own blocks
    T.rmatvec(T.matvec(np.ones(T.shape[0])))
    # check --predict's stand-ins: probe trials along a path, both classes fitted, chosen by a validation trial
    from masilc.analysis.probe import make_stand_in, probe_path
    probe = probe_path(ex1.plant(), problem, np.full(G.shape[:2], 0.5), knots=(0.5, 1.0, 1.5))
    u1 = np.full(G.shape[:2], 0.3)
    make_stand_in(h.identification, probe, (u1, ex1.plant().run_trials(u1[None])[0]))


def main() -> None:
    out = sys.argv[1]
    warnings.simplefilter("ignore")
    _start_new_libraries()
    sys.setprofile(_profile)
    try:
        drive(quick="quick" in sys.argv[2:])
    finally:
        sys.setprofile(None)
    json.dump({site: {str(k): v for k, v in counts.items()} for site, counts in seen.items()}, open(out, "w"),
              indent=1, sort_keys=True)


if __name__ == "__main__":
    main()
