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
from masilc._validation import positive_int
from masilc.running.arguments import check_callback, check_identification, check_law, check_metadata, check_plant
from masilc.running.budget import check as check_budget, estimate_run
from masilc.running.campaign import Campaign
from masilc.errors import MasilcError
from masilc.problem import ILCProblem, Safeguards
from masilc.running.history import History
from masilc.system.plant import NoiseFreePlant, Plant, run_trials
from masilc.running.supervision import as_supervision

__all__ = ["ILCProblem", "run"]


def run(plant: Plant, problem: ILCProblem, *, law=None, delta=1.0, repeats: int = 1, iterations: int = 40,
        tolerance: float | None = None, identification: IdentificationResult | None = None,
        analysis: bool = True, safeguards: Safeguards | None = None,
        callback: Callable[[int, np.ndarray], None] | None = None, metadata: dict | None = None,
        design=None, keep="all", stream=None, lifted="auto", memory: int = DEFAULT_MEMORY,
        batch_memory: int = DEFAULT_BATCH_MEMORY,
        allow_large: bool = False, network=None, retries: int = 0, supervision=None) -> History:
    """Identify the IOCPs, then learn for up to K iterations.

    Parameters
    ----------
    plant : Plant
        Seen only through trials.
    problem : ILCProblem
    law : Law, optional
        A learning law of :mod:`masilc.laws` (``init(problem, model, *, safeguards)``,
        ``step(state, k, u, y, xi) -> (u_next, state)``); :class:`ReciprocalIOCPLaw` by default.
    delta, repeats : optional
        δ and Q of the identification (Theorem 3, Remark 4).
    iterations : int
        K >= 0 learning updates.
    tolerance : float, optional
        Stop early once max_{j,t} |e_{j,k}(t)| (measured) <= tolerance.
    identification : IdentificationResult, optional
        Reuse an earlier identification instead of running one.
    analysis : bool
        Compute the convergence figures from the identified data.
    safeguards : Safeguards, optional
        Input and error limits checked around every trial.  Identification
        inputs beyond the input limit raise :class:`MasilcError` before any
        trial; a learning update beyond it, or a measured error beyond the
        error limit, stops the run.  ``history.metadata["stop_reason"]``
        says why a run ended: "completed", "tolerance", "input_limit" or
        "error_limit" (with ``stop_detail``).
    callback : callable, optional
        ``callback(k, error_max)`` after each measured iteration (for progress).
    metadata : dict, optional
        Extra JSON-able facts stored in the history.
    design : object, optional
        An identification design (:mod:`masilc.identification.design`) instead
        of the paper's N-step design with ``delta`` and ``repeats``.
    keep : "all", "last", "none" or int
        Which iterations' full signals the history keeps (summaries are
        always kept; :mod:`masilc.running.store`).
    stream : path, optional
        A new folder to stream every iteration's signals to as the run goes.
    lifted : "auto", "full", "none" or int
        How much of the identified Ĝ_j to keep when the law or the analysis
        uses it ("auto": all of it if it fits ``memory``/2, else a band).
    memory : int
        Bytes the identification's retained estimate may take (default 1 GiB).
    batch_memory : int
        Bytes for one batch of identification trials (default 256 MiB).
    allow_large : bool
        Run even if the estimated peak memory (:mod:`masilc.running.budget`)
        exceeds what this machine has; by default such a run is refused
        before anything is allocated.
    network : optional
        What each agent receives (:mod:`masilc.system.network`, e.g. a
        :class:`~masilc.system.network.FaultyNetwork`); ξ = P e by default.
    retries : int
        Further attempts at a failed trial (see :meth:`Campaign.drive`).
    supervision : Supervision, dict or bool, optional
        The supervisor that checks every learning step against its trial
        (:mod:`masilc.running.supervision`); on by default, off with False.
        It may also stop a run: "diverging", "supervision".

    Examples
    --------
    >>> import numpy as np
    >>> from masilc import LTVAgent, MultiAgentSystem, Topology
    >>> plant = MultiAgentSystem([LTVAgent([[0.3]], [1.0], [1.0])] * 2, horizon=5)
    >>> topo = Topology([[0.0, 0.0], [-0.5, 0.5]], [0.8, 0.0])   # leader -> 1 -> 2
    >>> hist = run(plant, ILCProblem(np.ones(5), topo, u0=0.0), iterations=30)
    >>> hist.identification_trials, hist.learning_trials, hist.analysis.monotone
    (6, 30, True)
    >>> bool(hist.error_max[-1].max() < 1e-6)
    True
    """
    check_plant(plant)
    if not isinstance(problem, ILCProblem):
        raise MasilcError(f"problem: expected an ILCProblem, got {type(problem).__name__}")
    check_law(law)
    check_identification(identification)
    check_callback(callback)
    check_metadata(metadata)
    M, N = problem.n_agents, problem.horizon
    Q = positive_int(repeats, "repeats Q")
    K = positive_int(iterations, "iterations K", minimum=0)
    from masilc.system.simulator import MultiAgentSystem

    state = max(a.state_size for a in plant.agents) if isinstance(plant, MultiAgentSystem) else 1
    watched = as_supervision(supervision).enabled   # the supervisor keeps Ĝ_j as the analysis does
    check_budget(estimate_run(M, N, 0 if identification is not None else Q, K, state=state,
                              analysis=bool(analysis) or watched,
                              true_outputs=isinstance(plant, NoiseFreePlant), batch_memory=batch_memory,
                              memory=memory, keep=keep, needs=getattr(law, "needs", "iocp"), lifted=lifted),
                 allow_large=allow_large)
    if (plant.n_agents, plant.horizon) != (M, N):
        raise MasilcError(
            f"plant: has M = {plant.n_agents} agents and N = {plant.horizon} samples, "
            f"but the problem has M = {M} and N = {N}"
        )
    camp = Campaign(problem, law=law, delta=delta, repeats=repeats, iterations=iterations, tolerance=tolerance,
                    safeguards=safeguards, identification=identification, analysis=analysis, metadata=metadata,
                    design=design, keep=keep, stream=stream, lifted=lifted, memory=memory, network=network,
                    supervision=supervision)
    # Identification trials go in batches of as many as fit batch_memory (any design's pending
    # trials at once when it cannot be cut); after them, iteration k = camp.iteration is measured,
    # one trial per pass.  A simulator's noise-free outputs are recorded as the run goes.
    B = batch_size(M, N, batch_memory)
    noise_free = isinstance(plant, NoiseFreePlant)
    seen = camp.iteration
    while not camp.done:
        phase = camp.phase
        U = camp.pending_inputs(B)
        camp.run_batch(plant, U, retries=retries)
        if noise_free:
            if phase == "learning":
                camp.record_noise_free(run_trials(plant, U, noise_free=True))
            elif camp.phase != "identification":   # identification complete: iteration 0 is u0
                camp.record_noise_free(run_trials(plant, problem.u0[None], noise_free=True))
        if callback is not None and camp.iteration > seen:
            seen = camp.iteration
            callback(seen, camp.last_error_max)
    return camp.history()
