"""The runner: identification, then K learning iterations (the only loop).

:class:`ILCProblem` is pure data (reference, topology, base input); a law
is a small frozen object with ``init`` and a pure ``step``; :func:`run`
drives the plant trial by trial and returns a :class:`~masilc.history.History`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from ._validation import as_float_array, check_shape, finite_real, per_agent_time, positive_int
from .analysis import analyze
from .errors import MasilcError
from .history import History
from .identification import IdentificationResult, identify, plan_identification
from .learning import ReciprocalIOCPLaw
from .plant import NoiseFreePlant, Plant, run_trials
from .safety import Safeguards
from .topology import Topology

__all__ = ["ILCProblem", "run"]


@dataclass(frozen=True)
class ILCProblem:
    """The learning task: M agents track y_d over N samples.

    Parameters
    ----------
    reference : array_like, shape (N,)
        y_d(t) for t = 1..N (the virtual leader).
    topology : Topology
    u0 : float or array_like
        Base input u_{j,0}: scalar, ``(N,)`` or ``(M, N)``.
    """

    reference: np.ndarray
    topology: Topology
    u0: np.ndarray

    def __post_init__(self):
        if not isinstance(self.topology, Topology):
            raise MasilcError(f"topology: expected a Topology, got {type(self.topology).__name__}")
        ref = as_float_array(self.reference, "reference", ndim=1)
        if ref.shape[0] < 1:
            raise MasilcError("reference: the horizon N must be >= 1")
        object.__setattr__(self, "reference", ref)
        object.__setattr__(self, "u0", per_agent_time(self.u0, self.topology.n_agents, ref.shape[0], "u0"))

    @property
    def horizon(self) -> int:
        return self.reference.shape[0]

    @property
    def n_agents(self) -> int:
        return self.topology.n_agents


def run(plant: Plant, problem: ILCProblem, *, law=None, delta=1.0, repeats: int = 1, iterations: int = 40,
        tolerance: float | None = None, identification: IdentificationResult | None = None,
        analysis: bool = True, safeguards: Safeguards | None = None,
        callback: Callable[[int, np.ndarray], None] | None = None, metadata: dict | None = None) -> History:
    """Identify the IOCPs, then learn for up to K iterations.

    Parameters
    ----------
    plant : Plant
        Seen only through trials.
    problem : ILCProblem
    law : object, optional
        A learning law with ``init(iocp, reference, topology)`` and
        ``step(state, u, y) -> (u_next, xi)``; :class:`ReciprocalIOCPLaw` by default.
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
    K = positive_int(iterations, "iterations K", minimum=0)
    if tolerance is not None:
        tolerance = finite_real(tolerance, "tolerance", nonnegative=True)
    law = ReciprocalIOCPLaw() if law is None else law
    guard = Safeguards() if safeguards is None else safeguards
    if not isinstance(guard, Safeguards):
        raise MasilcError(f"safeguards: expected a Safeguards, got {type(guard).__name__}")

    if identification is None:
        plan = plan_identification(problem.u0, delta, repeats)
        problem_inputs = guard.input_violation(plan.experiment_inputs())
        if problem_inputs:
            raise MasilcError(f"identification: u0 + delta would send {problem_inputs}; lower delta or u0")
        identification = identify(plant, problem.u0, delta, repeats)
        first = identification.base_outputs[0]
        learning_trials = 0
    else:
        check_shape(identification.iocp, (M, N), "identification.iocp")
        violation = guard.input_violation(problem.u0)
        if violation:
            raise MasilcError(f"u0: would send {violation}")
        first = run_trials(plant, problem.u0[None])[0]
        learning_trials = 1
    state = law.init(identification.iocp, problem.reference, problem.topology)
    figures = analyze(problem.topology, identification.lifted, law.learning_gains(state)) if analysis else None

    inputs, outputs, consensus = [problem.u0], [first], []
    stop, detail = "completed", ""
    for k in range(K + 1):
        u, y = inputs[-1], outputs[-1]
        emax = np.abs(problem.reference[None, :] - y).max(axis=1)
        if callback is not None:
            callback(k, emax)
        u_next, xi = law.step(state, u, y)
        consensus.append(xi)
        if k == K:
            break
        if tolerance is not None and emax.max() <= tolerance:
            stop = "tolerance"
            break
        detail = guard.error_violation(float(emax.max())) or ""
        if detail:
            stop = "error_limit"
            break
        detail = guard.input_violation(u_next) or ""
        if detail:
            stop = "input_limit"
            break
        inputs.append(u_next)
        outputs.append(run_trials(plant, u_next[None])[0])
        learning_trials += 1

    U = np.stack(inputs)
    true_outputs = run_trials(plant, U, noise_free=True) if isinstance(plant, NoiseFreePlant) else None
    meta = {"law": getattr(law, "name", type(law).__name__), "delta_max": float(np.max(identification.delta)),
            "repeats": identification.repeats, "iterations_requested": K, "tolerance": tolerance,
            "safeguards": guard.to_dict(), "stop_reason": stop, "stop_detail": detail}
    meta.update(metadata or {})
    return History(reference=problem.reference, inputs=U, outputs=np.stack(outputs), true_outputs=true_outputs,
                   consensus=np.stack(consensus), identification=identification, analysis=figures,
                   learning_trials=learning_trials, metadata=meta)
