"""Agent j's simulated plant with the ``[faults]`` plant faults the centralised run gives it.

The centralised :class:`~masilc.system.faults.FaultyPlant` draws the faults
of plant trial i for all M agents from one generator,
``default_rng(SeedSequence(seed, spawn_key=(1, i)))``: the initial-state
shifts Δ (one draw of all agents' states, in agent order) and then the
disturbance d ``(M, N)``.  A deployed agent makes the same draws for the
trial it runs and keeps its own part (Σ_j n_j + M·N random numbers per
trial, the others thrown away), so its outputs are those of the
centralised run, bit for bit:

    y_j = (G_j(u_j + d_j) + ω_j) + d_j + O_j Δ_j

with d_j added to the input (``where = "input"``) or to the output, the
measurement noise ω_j its own (:class:`~masilc.deploy.local.SimulatedAgentPlant`)
and O_j its free response (eq. 3.15), computed from agent j alone.
Saturation is not here: the law learns from the applied (clipped) inputs,
which an agent's checkpoint does not replay (:func:`masilc.deploy.local.agent_view`
refuses it).
"""

from __future__ import annotations

import numpy as np

from masilc.deploy.local import SimulatedAgentPlant
from masilc.errors import MasilcError
from masilc.system.agents import LTVAgent
from masilc.system.faults import free_response

__all__ = ["FaultedAgentPlant", "simulated_agent_plant"]


class FaultedAgentPlant:
    """:class:`~masilc.deploy.local.SimulatedAgentPlant` ``inner`` with agent j's plant faults (module doc).

    Parameters
    ----------
    inner : SimulatedAgentPlant
        Agent j's simulator and noise.
    agents : sequence of LTVAgent
        All M agents of the run (their state sizes place agent j's shift in the draw).
    index : int
        j, 0-based.
    initial_shift : InitialShift or None
    disturbance : Disturbance or None
    seed : int
        The ``[faults]`` seed (the centralised FaultyPlant's).
    """

    simulated = True

    def __init__(self, inner, agents, index: int, *, initial_shift=None, disturbance=None, seed: int):
        self.inner = inner
        self.index, self.n_agents, self.horizon = int(index), inner.n_agents, inner.horizon
        self.initial_shift, self.disturbance, self.seed = initial_shift, disturbance, int(seed)
        self._O = None
        if initial_shift is not None:
            if not all(isinstance(a, LTVAgent) for a in agents):
                raise MasilcError("initial_shift: shifts are added through the free response of LTV agents "
                                  "(eq. 3.15); the plant has nonlinear agents")
            sizes = [a.state_size for a in agents]
            self._total = sum(sizes)
            self._first, self._size = sum(sizes[:self.index]), sizes[self.index]
            self._O = free_response([agents[self.index]], self.horizon)[0]
        self.trials = 0
        self._runs: dict[bytes, int] = {}   # input -> the first trial that ran it

    def faults(self, i: int):
        """Agent j's shift Δ_j ``(n_j,)`` and disturbance d_j ``(N,)`` of plant trial i (None where not set)."""
        rng = np.random.default_rng(np.random.SeedSequence(self.seed, spawn_key=(1, int(i))))
        shift = d = None
        if self.initial_shift is not None:
            shift = self.initial_shift.sample(rng, self._total)[self._first:self._first + self._size]
        if self.disturbance is not None:
            d = self.disturbance.sample(rng, (self.n_agents, self.horizon))[self.index]
        return shift, d

    def _faulted(self, u, i: int, run):
        """``run`` on the trial's input with the faults of trial i added, in the centralised order."""
        shift, d = self.faults(i)
        plant_in = np.array(u, dtype=float)
        if d is not None and self.disturbance.where == "input":
            plant_in += d
        outs = run(plant_in)
        out = []
        for y in outs:
            if y is None:
                out.append(None)
                continue
            if d is not None and self.disturbance.where == "output":
                y = y + d
            if shift is not None:
                y = y + self._O @ shift
            out.append(y)
        return out

    def noise_free(self, u: np.ndarray) -> np.ndarray:
        """y_j of u_j ``(N,)`` without noise, with the faults of the first trial that ran u_j (as the
        centralised plant matches a trial's true outputs to the trials it ran)."""
        u = np.asarray(u, dtype=float)
        i = self._runs.get(u.tobytes(), 0)
        return self._faulted(u, i, lambda x: [self.inner.noise_free(x)])[0]

    def skip(self, trials: int) -> None:
        """Advance as ``trials`` trials would (resuming after trials already recorded)."""
        self.inner.skip(trials)
        self.trials += int(trials)

    def run(self, u: np.ndarray):
        """One trial: measured y_j ``(N,)`` and the noise-free one, both with the trial's faults."""
        u = np.asarray(u, dtype=float)
        i = self.trials
        self._runs.setdefault(u.tobytes(), i)
        y, true = self._faulted(u, i, lambda x: list(self.inner.run(x)))
        self.trials += 1
        return y, true


def simulated_agent_plant(exp, index: int):
    """Agent ``index``'s simulated plant of the run ``exp`` (:class:`~masilc.experiment.Experiment`): its
    simulator and noise, with the ``[faults]`` plant faults when the scenario has any."""
    sc = exp.scenario
    M, j = sc.n_agents, int(index)
    plant = SimulatedAgentPlant(sc.agents[j], j, M, sc.horizon, sc.noise, exp.seed)
    faults = sc.faults
    if faults is None or not faults.plant:
        return plant
    return FaultedAgentPlant(plant, sc.agents, j, initial_shift=faults.plant.get("initial_shift"),
                             disturbance=faults.plant.get("disturbance"), seed=faults.seed)
