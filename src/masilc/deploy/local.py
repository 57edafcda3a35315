"""What one deployed agent holds: its part of a scenario, and the checks that it can run alone.

:func:`agent_view` cuts agent j's part out of a scenario's run
(:class:`~masilc.experiment.Experiment`, the assembly every command uses):

* its plant: for a simulated scenario the simulator of agent j alone
  (:class:`SimulatedAgentPlant`); for hardware a user function
  ``u_j (N,) -> y_j (N,)`` (:class:`FunctionAgentPlant`, ``--plant MODULE:FUNCTION``);
* its identification design (run on its own plant) and its law, initialised
  on a one-agent problem from its own identified ĝ_j or Ĝ_j only;
* the graph, to know its in-neighbours and their weights a_{j,i}, and its
  pinning s_j; the faults' network model (its loss pattern) if any.

y_d enters a consensus error through the leader term s_j (y_d − y_j) of
eq. 3.12 alone, so only a pinned agent (s_j > 0) needs it; its ξ_j, and an
unpinned agent's Σ_i a_{j,i} (y_i − y_j), are summed as the centralised run
sums row j (:mod:`masilc.system.consensus`), bit for bit.  Without the
supervisor, the view of an agent with s_j = 0 has no reference
(``reference`` is None) and its one-agent problem a zero placeholder that
no law reads.  With it, every agent holds y_d: the supervisor's safety
envelope is on each agent's own tracking error e_j = y_d − y_j
(:mod:`masilc.running.supervision`).

A law runs distributed when its initialisation for agent j needs nothing
but agent j's own identified data (:data:`DISTRIBUTED`); the others are
refused with the reason (:data:`NOT_DISTRIBUTED`).
"""

from __future__ import annotations

import dataclasses
import importlib
from dataclasses import dataclass

import numpy as np

from masilc._validation import refuse_lossy_outputs
from masilc.deploy.auto import COMMISSIONED, check_commissioned
from masilc.deploy.shared import flood_rounds
from masilc.errors import MasilcError
from masilc.identification.design import NoDesign, NStepDesign
from masilc.laws.base import Law
from masilc.laws.gated import GatedState, wake_thresholds
from masilc.laws.polynomial import PolynomialState
from masilc.problem import ILCProblem
from masilc.running.supervision import Supervision
from masilc.system.network import FaultyNetwork
from masilc.system.noise import NoNoise
from masilc.system.simulator import MultiAgentSystem
from masilc.system.topology import Topology

__all__ = ["AgentView", "agent_view", "agent_init", "agent_law_state", "check_distributed", "DISTRIBUTED", "NOT_DISTRIBUTED",
           "SimulatedAgentPlant", "FunctionAgentPlant", "load_entry_point"]

#: Laws whose per-agent state is built from agent j's own identified data alone (and, for
#: ``polynomial``, from P, which every agent has: see :func:`agent_law_state`).
DISTRIBUTED = ("paper", "p-type", "pd-type", "gradient", "norm-optimal", "constrained", "momentum", "averaged",
               "polynomial", "adaptive", "gated")
#: Laws that cannot run distributed yet, and why (law ``auto`` runs with its choice commissioned by a
#: coordinator: :mod:`masilc.deploy.auto`).
NOT_DISTRIBUTED: dict[str, str] = {}


def check_distributed(law, *, top: bool = True) -> None:
    """Refuse (MasilcError) a law that cannot run on one agent alone, with the reason."""
    name = getattr(law, "name", type(law).__name__)
    if name == "polynomial" and not top:
        raise MasilcError("law 'polynomial' cannot run distributed inside another law: its schedule from P "
                          "is set up for it alone")
    if name == "gated" and not top:
        raise MasilcError("law 'gated' cannot run distributed inside another law: its thresholds from the "
                          "noise pooled over every agent are commissioned for it alone")
    if name in COMMISSIONED:
        if not top:
            raise MasilcError(f"law {name!r} cannot run distributed inside another law: its choice is commissioned "
                              "for it alone")
        return
    if name in NOT_DISTRIBUTED:
        raise MasilcError(f"law {name!r} cannot run distributed: {NOT_DISTRIBUTED[name]}")
    if name not in DISTRIBUTED:
        raise MasilcError(f"law {name!r} cannot run distributed: it is not one of masilc's distributed laws "
                          f"({', '.join(DISTRIBUTED)})")
    for f in dataclasses.fields(law):
        inner = getattr(law, f.name)
        if isinstance(inner, Law):
            check_distributed(inner, top=False)


def agent_init(problem: ILCProblem, shared=None, index: int = 0):
    """``init(law, alone, model, safeguards) -> state``: a law's state on agent j's one-agent problem
    ``alone`` from its own identification ``model``, where the run's ``problem`` gives what needs the graph.

    The commissioning of the design-time choices that need more than agent
    j's own data:

    * ``polynomial``: its step sizes 1/λ_i(P) come from P = L + S alone,
      which every agent reads from the scenario, so each agent computes the
      same schedule from ``problem`` (the whole run's) and no message is
      needed; its base law is built from agent j's own Ĝ_j;
    * ``gated``: its wake-up thresholds χ²_{N,1−α} χ̂² Σ_i P_ji² use χ̂ pooled
      over every agent (:func:`pooled_noise`): each agent sends the N numbers
      of its own IOCP variances (var_j δ²/2, not Ĝ_j) once, by max-consensus
      (``shared``, agent ``index``), and computes the same χ̂.

    (The supervisor builds its laws with it too: after a re-identification,
    and for a hand-over.)
    """
    def init(law, alone, model, safeguards=None):
        if law.name == "polynomial":
            return PolynomialState(base=law.base.init(alone, model, safeguards=safeguards),
                                   schedule=law.schedule_for(problem), previous=None)
        if law.name == "gated":
            chi = law.noise_std
            if chi is None:
                chi = pooled_noise(model, shared, index) or 0.0
            threshold = wake_thresholds(problem.topology.P, problem.horizon, chi, law.level)[[index]]
            return GatedState(base=law.base.init(alone, model, safeguards=safeguards), threshold=threshold)
        return law.init(alone, model, safeguards=safeguards)

    return init


def pooled_noise(model, shared, index: int) -> float | None:
    """χ̂ pooled over every agent as :func:`~masilc.identification.diagnostics.estimated_noise` pools it from
    the M-agent identification, from agent ``index``'s own one-agent ``model`` and what ``shared`` gathers.

    The rows of the others come by one max-consensus of an (M, N) array in
    which each agent fills its own row and leaves −1 elsewhere (the numbers
    are variances, >= 0): every agent then holds the whole array, and its
    mean is the centralised one bit for bit.
    """
    var, delta = model.variance, model.delta
    if var is not None and delta is not None:
        row = (np.asarray(var) * np.asarray(delta) ** 2 / 2.0).reshape(-1)
        whole = _gathered(row, shared, index)
        return float(np.sqrt(np.mean(whole)))
    per_agent = (model.diagnostics or {}).get("noise_std")
    if per_agent is not None:
        chi = _gathered(np.asarray(per_agent, dtype=float).reshape(-1), shared, index).reshape(-1)
        if chi.size and np.all(np.isfinite(chi)):
            return float(np.sqrt(np.mean(chi ** 2)))
    return None


def _gathered(row: np.ndarray, shared, index: int) -> np.ndarray:
    """Every agent's ``row`` (n >= 0 numbers), stacked in agent order ``(M, n)``."""
    M, n = shared.n_agents, row.size
    mine = np.full((M, n), -1.0)
    mine[index] = row
    return np.array(shared.max(mine.reshape(-1))).reshape(M, n)


def agent_law_state(law, alone: ILCProblem, problem: ILCProblem, model, safeguards=None, shared=None,
                    index: int = 0):
    """Agent j's per-agent law state (``law.agent_state``), from its own identification ``model``
    (one agent) on the one-agent problem ``alone`` (:func:`agent_init`)."""
    return law.agent_state(agent_init(problem, shared, index)(law, alone, model, safeguards), 0)


# --------------------------------------------------------------------------- plants

class SimulatedAgentPlant:
    """Agent j's simulator alone, with the measurement noise the centralised simulator gives it.

    The centralised :class:`~masilc.system.simulator.MultiAgentSystem` draws
    the noise of a batch of B trials as one ``(B, M, N)`` array from one
    generator; for Gaussian and uniform noise a draw of B trials equals B
    draws of one, so drawing ``(1, M, N)`` per trial and keeping row j gives
    agent j exactly its noise of the centralised run (the other rows are
    thrown away: M·N random numbers per trial).

    Parameters
    ----------
    agent : LTVAgent
    index, n_agents, horizon : int
        j (0-based), M, N.
    noise : NoiseModel
    seed : int or None
    """

    simulated = True

    def __init__(self, agent, index: int, n_agents: int, horizon: int, noise, seed):
        self._system = MultiAgentSystem([agent], horizon)
        self.index, self.n_agents, self.horizon = int(index), int(n_agents), int(horizon)
        self.noise = noise
        self._rng = np.random.default_rng(seed)
        self.trials = 0

    def noise_free(self, u: np.ndarray) -> np.ndarray:
        """y_j of u_j ``(N,)`` without noise."""
        return self._system.noise_free_outputs(np.asarray(u, dtype=float)[None, None, :])[0, 0]

    def _noise(self) -> np.ndarray | None:
        if isinstance(self.noise, NoNoise):
            return None
        return self.noise.sample(self._rng, (1, self.n_agents, self.horizon))[0, self.index]

    def skip(self, trials: int) -> None:
        """Advance the noise as ``trials`` trials would (resuming after trials already recorded)."""
        for _ in range(int(trials)):
            self._noise()
        self.trials += int(trials)

    def run(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """One trial: measured y_j ``(N,)`` and the noise-free one."""
        y = self.noise_free(u)
        w = self._noise()
        self.trials += 1
        return (y if w is None else y + w), y


class FunctionAgentPlant:
    """Agent j's plant as a user function ``f(u_j (N,)) -> y_j (N,)`` (hardware, one trial per call)."""

    simulated = False

    def __init__(self, function, index: int, horizon: int, name: str = "plant"):
        if not callable(function):
            raise MasilcError(f"--plant: {name} is not callable")
        self._f, self.index, self.horizon, self.name = function, int(index), int(horizon), name
        self.trials = 0

    def skip(self, trials: int) -> None:
        self.trials += int(trials)

    def run(self, u: np.ndarray) -> tuple[np.ndarray, None]:
        try:
            y = self._f(np.array(u, dtype=float))
        except Exception as exc:
            raise MasilcError(f"--plant {self.name}: trial {self.trials} raised {type(exc).__name__}: {exc}") from None
        refuse_lossy_outputs(y, (self.horizon,), first_trial=self.trials, what=f"--plant {self.name} outputs")
        y = np.asarray(y, dtype=float)
        if y.shape != (self.horizon,) or not np.all(np.isfinite(y)):
            raise MasilcError(f"--plant {self.name}: trial {self.trials}: expected {self.horizon} finite outputs, "
                              f"got shape {y.shape}")
        self.trials += 1
        return y, None


def load_entry_point(text: str):
    """The function named by ``MODULE:FUNCTION`` (imported now), or a clear error."""
    if not isinstance(text, str) or text.count(":") != 1 or not all(text.split(":")):
        raise MasilcError(f"--plant: expected MODULE:FUNCTION, got {text!r}")
    module, name = text.split(":")
    try:
        mod = importlib.import_module(module)
    except Exception as exc:   # ImportError, or the module's own error while importing
        raise MasilcError(f"--plant: cannot import {module!r} ({type(exc).__name__}: {exc})") from None
    function = getattr(mod, name, None)
    if not callable(function):
        raise MasilcError(f"--plant: {module!r} has no function {name!r}")
    return function


# --------------------------------------------------------------------------- the view

@dataclass(frozen=True)
class AgentView:
    """Agent j's part of a scenario.

    Attributes
    ----------
    index : int
        j, 0-based.
    n_agents, horizon : int
    reference : ndarray, shape (N,), or None
        y_d for a pinned agent, and for every agent of a supervised run (the
        supervisor's envelope is on each agent's own tracking error); None
        otherwise.  ξ_j reads it only when s_j > 0.
    u0 : ndarray, shape (N,)
    pinning : float
        s_j.
    senders : tuple of int
        In-neighbours over every graph the agent may use.
    receivers : tuple of int
        Out-neighbours (the agents that use its outputs).
    problem : ILCProblem
        The one-agent problem its law is initialised on.
    whole : ILCProblem
        The run's problem (its P for a schedule computed from the graph).
    law : Law
    design : NStepDesign or NoDesign
    safeguards : Safeguards
    network : FaultyNetwork
        The scenario's network faults (their loss pattern), or a lossless
        one; it computes ξ_j from what agent j received.
    supervision : Supervision
        The run's supervisor (over a lossy network too: its shared numbers are
        delivered whatever the loss pattern, :mod:`masilc.deploy.shared`).
    tolerance : float or None
        The run's stop on max_j max_t |e_j| (every agent stops together).
    lossy : bool
        The scenario has network faults (``network`` draws its loss pattern).
    rounds : int or None
        D, the flooding rounds of a max-consensus (:func:`~masilc.deploy.shared.flood_rounds`),
        when the agents share numbers (supervision, tolerance, error or input limit); else None.
    leader_rounds : int or None
        With ``rounds``: the rounds after which every agent has heard from a
        pinned agent (the largest distance to the nearest one), for a number
        every pinned agent forms alike.
    """

    index: int
    n_agents: int
    horizon: int
    reference: np.ndarray | None
    u0: np.ndarray
    pinning: float
    senders: tuple
    receivers: tuple
    problem: ILCProblem
    whole: ILCProblem
    law: object
    design: object
    safeguards: object
    network: FaultyNetwork
    supervision: Supervision = Supervision.off()
    tolerance: float | None = None
    lossy: bool = False
    rounds: int | None = None
    leader_rounds: int | None = None


def agent_view(exp, index) -> AgentView:
    """Agent ``index``'s (0-based) view of the run ``exp`` (:func:`masilc.experiment.experiment`),
    after checking that it can run distributed."""
    scenario = exp.scenario
    M, N = scenario.n_agents, scenario.horizon
    if isinstance(index, bool) or not isinstance(index, (int, np.integer)) or not 0 <= index < M:
        raise MasilcError(f"--agent: {scenario.name} has agents 1..{M}, got {index + 1 if isinstance(index, int) else index}")
    j = int(index)
    law = exp.law
    check_distributed(law)
    design = exp.design if exp.design is not None else NStepDesign(delta=scenario.delta, repeats=scenario.repeats)
    if law.name in COMMISSIONED:
        check_commissioned(law, design)
    if not isinstance(design, (NStepDesign, NoDesign)):
        method = getattr(design, "method", "?")
        why = ("its choice of design reads the first trials of every agent" if method == "auto" else
               "its per-agent session has not been shown to give each agent its row of the centralised model")
        raise MasilcError(f"identification method {method!r} cannot run distributed yet: {why} (use n-step or none)")
    faults = scenario.faults
    if faults is not None and "saturation" in faults.plant:
        raise MasilcError("[faults] saturation cannot run deployed: the law learns from the inputs the actuators "
                          "applied (clipped), which an agent's checkpoint does not replay")
    if faults is not None and faults.plant and faults.seed is None:
        raise MasilcError("[faults] needs a seed in a deployed run: every agent draws the same plant faults "
                          "from it")
    net = exp.network()
    if net is not None and faults.seed is None:
        raise MasilcError("[faults] needs a seed in a deployed run: every agent draws the same loss pattern "
                          "from it")
    if net is not None and net.max_delay:
        raise MasilcError("[faults] delay cannot be deployed: a deployed network's delays are the real ones")
    lossy = net is not None
    if net is None:
        net = FaultyNetwork(scenario.topology, packet_loss=0.0, policy="hold", seed=0)
    rows, cols = net.links
    # over a lossy network too: the supervisor's measure is the nominal ξ of the whole trial, for which an agent
    # asks the senders of the outputs it lost again (deploy.shared: the control plane is not the loss pattern's)
    supervision = exp.supervision
    guard = exp.safeguards
    rounds = None
    if (supervision.enabled or scenario.tolerance is not None or guard.error_limit is not None
            or (law.name == "gated" and law.noise_std is None)):
        rounds = flood_rounds(M, (rows, cols))      # refuses a graph whose parts never meet
    elif guard.input_limit is not None:
        try:
            rounds = flood_rounds(M, (rows, cols))   # every agent stops at the same trial ...
        except MasilcError:
            rounds = None                            # ... or, parts that never meet, downstream one trial later
    leader_rounds = None
    if rounds is not None:
        leader_rounds = flood_rounds(M, (rows, cols), sources=np.flatnonzero(scenario.topology.pinning))
    senders = tuple(sorted(set(int(i) for i in cols[rows == j])))
    receivers = tuple(sorted(set(int(r) for r in rows[cols == j])))
    u0 = np.asarray(exp.problem.u0[j], dtype=float)
    s = float(scenario.topology.pinning[j])
    # y_d: a pinned agent's leader term; the supervisor's envelope is on every agent's own e_j = y_d − y_j, so
    # with supervision on every agent receives it (once, N numbers); otherwise an unpinned agent never does
    held = s > 0 or supervision.enabled
    reference = np.asarray(scenario.reference, dtype=float).copy() if held else None
    # a law's init reads the horizon, not y_d: an agent without y_d gets a zero placeholder
    local = ILCProblem(reference if reference is not None else np.zeros(N), Topology([[0.0]], [1.0]), u0[None, :])
    return AgentView(index=j, n_agents=M, horizon=N, reference=reference,
                     u0=u0, pinning=s, senders=senders, receivers=receivers, problem=local, whole=exp.problem, law=law, design=design,
                     safeguards=exp.safeguards, network=net, supervision=supervision, tolerance=scenario.tolerance,
                     lossy=lossy, rounds=rounds, leader_rounds=leader_rounds)
