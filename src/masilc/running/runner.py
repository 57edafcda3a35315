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

from masilc.running.campaign import Campaign
from masilc.errors import MasilcError
from masilc.running.history import History
from masilc.identification import IdentificationResult
from masilc.system.plant import NoiseFreePlant, Plant, run_trials
from masilc.running.problem import ILCProblem
from masilc.running.safety import Safeguards

__all__ = ["ILCProblem", "run"]


def run(plant: Plant, problem: ILCProblem, *, law=None, delta=1.0, repeats: int = 1, iterations: int = 40,
        tolerance: float | None = None, identification: IdentificationResult | None = None,
        analysis: bool = True, safeguards: Safeguards | None = None,
        callback: Callable[[int, np.ndarray], None] | None = None, metadata: dict | None = None,
        design=None) -> History:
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
    M, N = problem.n_agents, problem.horizon
    if (plant.n_agents, plant.horizon) != (M, N):
        raise MasilcError(
            f"plant: has M = {plant.n_agents} agents and N = {plant.horizon} samples, "
            f"but the problem has M = {M} and N = {N}"
        )
    camp = Campaign(problem, law=law, delta=delta, repeats=repeats, iterations=iterations, tolerance=tolerance,
                    safeguards=safeguards, identification=identification, analysis=analysis, metadata=metadata,
                    design=design)
    # The first batch is all Q(N+1) identification trials (or, reusing an identification, iteration 0);
    # after it, iteration k = camp.iteration is measured, one trial per pass.
    while not camp.done:
        camp.record(run_trials(plant, camp.pending_inputs()))
        if callback is not None:
            callback(camp.iteration, camp.last_error_max)
    true_outputs = run_trials(plant, camp.inputs_so_far(), noise_free=True) if isinstance(plant, NoiseFreePlant) else None
    return camp.history(true_outputs)
