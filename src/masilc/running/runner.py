"""The runner: identification, then K learning iterations.

:class:`ILCProblem` is pure data (reference, topology, base input); a law
is a small frozen object with ``init`` and a pure ``step``; the decisions
of a run live in :class:`~masilc.running.campaign.Campaign`, and :func:`run` is the
thin loop that feeds it trials from a plant (the identification as one
batch) and returns a :class:`~masilc.running.history.History`.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from masilc.identification.model import DEFAULT_BATCH_MEMORY, DEFAULT_MEMORY, IdentificationResult, batch_size
from masilc.identification.spec import IdentificationSpec
from masilc.running.arguments import (check_callback, check_law, check_plant, identification_spec,
                                      run_options)
from masilc.running.options import RunOptions
from masilc.running.budget import check as check_budget, estimate_run
from masilc.running.campaign import Campaign
from masilc.errors import MasilcError
from masilc.problem import ILCProblem, Safeguards
from masilc.running.history import History
from masilc.system.plant import NoiseFreePlant, Plant, run_trials
from masilc.running.supervision import as_supervision
from masilc.system.simulator import MultiAgentSystem

__all__ = ["ILCProblem", "IdentificationSpec", "RunOptions", "run"]


def run(plant: Plant, problem: ILCProblem, *, law=None,
        identification: IdentificationSpec | IdentificationResult | None = None,
        options: RunOptions | None = None, safeguards: Safeguards | None = None, network=None,
        supervision=None, callback: Callable[[int, np.ndarray], None] | None = None) -> History:
    """Identify the IOCPs, then learn for up to K iterations.

    Parameters
    ----------
    plant : Plant
        Seen only through trials.
    problem : ILCProblem
    law : Law, optional
        A learning law of :mod:`masilc.laws` (``init(problem, model, *, safeguards)``,
        ``step(state, k, u, y, xi) -> (u_next, state)``); :class:`ReciprocalIOCPLaw` by default.
    identification : IdentificationSpec or IdentificationResult, optional
        How to identify (:class:`~masilc.identification.spec.IdentificationSpec`:
        the design, δ and Q of the paper's N-step design (Theorem 3, Remark 4)
        by default, the refinement, how much of Ĝ_j to keep and the memory
        of the estimate and of one batch of trials), or an earlier
        identification to reuse instead of running one.
    options : RunOptions, optional
        Iterations K, tolerance, analysis, metadata, keep, stream,
        allow_large, retries (:class:`~masilc.running.options.RunOptions`;
        its defaults when None).
    safeguards : Safeguards, optional
        Input and error limits checked around every trial.  Identification
        inputs beyond the input limit raise :class:`MasilcError` before any
        trial; a learning update beyond it, or a measured error beyond the
        error limit, stops the run.  ``history.metadata["stop_reason"]``
        says why a run ended: "completed", "tolerance", "input_limit" or
        "error_limit" (with ``stop_detail``).
    network : optional
        What each agent receives (:mod:`masilc.system.network`, e.g. a
        :class:`~masilc.system.network.FaultyNetwork`); ξ = P e by default.
    supervision : Supervision, dict or bool, optional
        The supervisor that checks every learning step against its trial
        (:mod:`masilc.running.supervision`); on by default, off with False.
        It may also stop a run: "diverging", "supervision".
    callback : callable, optional
        ``callback(k, error_max)`` after each measured iteration (for progress).

    Examples
    --------
    >>> import numpy as np
    >>> from masilc import LTVAgent, MultiAgentSystem, Topology
    >>> plant = MultiAgentSystem([LTVAgent([[0.3]], [1.0], [1.0])] * 2, horizon=5)
    >>> topo = Topology([[0.0, 0.0], [-0.5, 0.5]], [0.8, 0.0])   # leader -> 1 -> 2
    >>> hist = run(plant, ILCProblem(np.ones(5), topo, u0=0.0), options=RunOptions(iterations=30))
    >>> hist.identification_trials, hist.learning_trials, hist.analysis.monotone
    (6, 30, True)
    >>> bool(hist.error_max[-1].max() < 1e-6)
    True
    """
    check_plant(plant)
    if not isinstance(problem, ILCProblem):
        raise MasilcError(f"problem: expected an ILCProblem, got {type(problem).__name__}")
    check_callback(callback)
    opts = run_options(options)
    spec = identification_spec(identification)
    M, N = problem.n_agents, problem.horizon
    state = max(a.state_size for a in plant.agents) if isinstance(plant, MultiAgentSystem) else 1
    watched = as_supervision(supervision).enabled   # the supervisor keeps Ĝ_j as the analysis does
    check_law(law)
    Q = 0 if spec is None else spec.repeats
    check_budget(estimate_run(M, N, Q, opts.iterations, state=state, analysis=opts.analysis or watched,
                              true_outputs=isinstance(plant, NoiseFreePlant),
                              batch_memory=DEFAULT_BATCH_MEMORY if spec is None else spec.batch_memory,
                              memory=DEFAULT_MEMORY if spec is None else spec.memory, keep=opts.keep,
                              needs=getattr(law, "needs", "iocp"), lifted="auto" if spec is None else spec.lifted),
                 allow_large=opts.allow_large)
    if (plant.n_agents, plant.horizon) != (M, N):
        raise MasilcError(
            f"plant: has M = {plant.n_agents} agents and N = {plant.horizon} samples, "
            f"but the problem has M = {M} and N = {N}"
        )
    camp = Campaign(problem, law=law, identification=identification, options=opts, safeguards=safeguards,
                    network=network, supervision=supervision)
    # Identification trials go in batches of as many as fit batch_memory (any design's pending
    # trials at once when it cannot be cut); after them, iteration k = camp.iteration is measured,
    # one trial per pass.  A simulator's noise-free outputs are recorded as the run goes.
    B = batch_size(M, N, DEFAULT_BATCH_MEMORY if spec is None else spec.batch_memory)
    noise_free = isinstance(plant, NoiseFreePlant)
    seen = camp.iteration
    while not camp.done:
        phase = camp.phase
        U = camp.pending_inputs(B)
        camp.run_batch(plant, U, retries=opts.retries)
        if noise_free:
            if phase == "learning":
                camp.record_noise_free(run_trials(plant, U, noise_free=True))
            elif camp.phase != "identification":   # identification complete: iteration 0 is u0
                camp.record_noise_free(run_trials(plant, problem.u0[None], noise_free=True))
        if callback is not None and camp.iteration > seen:
            seen = camp.iteration
            callback(seen, camp.last_error_max)
    return camp.history()
