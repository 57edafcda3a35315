"""Plant faults as a wrapper around a plant: initial-state shifts, saturation, disturbances.

The paper assumes an exact reset x_{j,k}(0) = x_{j,0} (Assumption 3) and
that the plant applies the input it is sent.  :class:`FaultyPlant` wraps a
plant and breaks both, trial by trial:

* **iteration-varying initial states** (:class:`InitialShift`):
  x_{j,k}(0) = x_{j,0} + Δ_{j,k}, Δ Gaussian or bounded (uniform) per state.
  For the linear agents of eq. 2.1 the shift enters by superposition,
  y(u, x0 + Δ) = y(u, x0) + O_j Δ with the free response
  O_j(t) = c_j(t) Φ_j(t, 0) (eq. 3.15), computed once from the agents
  with one simulator call (zero input, unit initial states);
* **actuator saturation** (:class:`Saturation`): the plant applies
  clip(u, lower, upper) and reports it (:meth:`FaultyPlant.applied_inputs`),
  so the learning law is told the input that was really applied;
* **iteration-varying disturbance** (:class:`Disturbance`):
  d_k(t) = d(t) + w_k(t), a repeating part d and a random part w_k
  (Gaussian), added to the outputs or to the applied inputs.

Every random draw of plant trial i (counted from 0 over the wrapper's
life) comes from ``default_rng(SeedSequence(seed, spawn_key=(1, i)))``, so a
run is reproducible from the seed.  :meth:`FaultyPlant.noise_free_outputs`
gives the outputs of trials that were run, with their shifts and
disturbances but without measurement noise (the "true" outputs of a
history); it matches each input to the earliest trial with exactly that
applied input that no earlier call matched (the latest one once all are
matched), so asking once per trial, in order, gives each trial its own faults.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from masilc._validation import as_float_array, finite_real
from masilc.errors import MasilcError
from masilc.system.agents import LTVAgent
from masilc.system.plant import NoiseFreePlant
from masilc.system.simulator import MultiAgentSystem

__all__ = ["InitialShift", "Saturation", "Disturbance", "FaultyPlant", "free_response", "applied_inputs"]


@dataclass(frozen=True)
class InitialShift:
    """x_{j,k}(0) = x_{j,0} + Δ_{j,k}, drawn per trial and per state.

    Parameters
    ----------
    std : float, optional
        Δ ~ N(0, std²) independently in every state of every agent.
    bound : float, optional
        Δ ~ U[−bound, bound] (a bounded shift, |Δ| <= bound).  Give one of the two.
    """

    std: float | None = None
    bound: float | None = None

    def __post_init__(self):
        if (self.std is None) == (self.bound is None):
            raise MasilcError("initial_shift: give exactly one of std or bound")
        if self.std is not None:
            object.__setattr__(self, "std", finite_real(self.std, "initial_shift.std", nonnegative=True))
        if self.bound is not None:
            object.__setattr__(self, "bound", finite_real(self.bound, "initial_shift.bound", nonnegative=True))

    @property
    def variance(self) -> float:
        """Variance of one entry of Δ."""
        return self.std ** 2 if self.std is not None else self.bound ** 2 / 3.0

    def sample(self, rng: np.random.Generator, size: int) -> np.ndarray:
        if self.std is not None:
            return rng.normal(0.0, 1.0, size) * self.std
        return rng.uniform(-1.0, 1.0, size) * self.bound

    def to_dict(self) -> dict:
        return {"std": self.std} if self.std is not None else {"bound": self.bound}


@dataclass(frozen=True)
class Saturation:
    """The actuator applies clip(u, lower, upper).

    Parameters
    ----------
    lower, upper : float
        lower < upper; use ``Saturation.symmetric(limit)`` for [−limit, limit].
    """

    lower: float
    upper: float

    def __post_init__(self):
        lo = finite_real(self.lower, "saturation.lower")
        hi = finite_real(self.upper, "saturation.upper")
        if not lo < hi:
            raise MasilcError(f"saturation: lower must be < upper, got [{lo}, {hi}]")
        object.__setattr__(self, "lower", lo)
        object.__setattr__(self, "upper", hi)

    @classmethod
    def symmetric(cls, limit: float) -> "Saturation":
        limit = finite_real(limit, "saturation limit", positive=True)
        return cls(-limit, limit)

    def apply(self, u: np.ndarray) -> np.ndarray:
        return np.clip(u, self.lower, self.upper)

    def to_dict(self) -> dict:
        return {"lower": self.lower, "upper": self.upper}


@dataclass(frozen=True)
class Disturbance:
    """d_k(t) = d(t) + w_k(t): a repeating part and a Gaussian random part per trial.

    Parameters
    ----------
    repeating : float or array_like, shape (N,) or (M, N), optional
        d(t), the same at every trial (0 by default).
    std : float
        Standard deviation of w_k(t), independent over agents, t and trials.
    where : {"output", "input"}
        Added to the outputs (y + d) or to the applied inputs (the plant sees u + d).
    """

    repeating: object = 0.0
    std: float = 0.0
    where: str = "output"

    def __post_init__(self):
        object.__setattr__(self, "repeating", as_float_array(self.repeating, "disturbance.repeating", ndim=(0, 1, 2)))
        object.__setattr__(self, "std", finite_real(self.std, "disturbance.std", nonnegative=True))
        if self.where not in ("output", "input"):
            raise MasilcError(f"disturbance.where: expected 'output' or 'input', got {self.where!r}")

    def sample(self, rng: np.random.Generator, shape: tuple) -> np.ndarray:
        M, N = shape
        try:
            d = np.broadcast_to(self.repeating, (M, N)).astype(float)
        except ValueError:
            raise MasilcError(f"disturbance.repeating: shape {self.repeating.shape} does not fit (M, N) = ({M}, {N})") from None
        return d + rng.normal(0.0, 1.0, (M, N)) * self.std

    def to_dict(self) -> dict:
        rep = self.repeating.tolist()
        return {"repeating": rep, "std": self.std, "where": self.where}


def free_response(agents, horizon: int, *, backend: str = "auto") -> list[np.ndarray]:
    """O_j(t) = c_j(t) Φ_j(t, 0) for t = 1..N (eq. 3.15 with u = 0), one ``(N, n_j)`` per agent.

    Computed with the built-in simulator (``backend``, see
    :class:`~masilc.system.simulator.MultiAgentSystem`): one batch of agents
    that start from the unit vectors e_i with zero input.
    """
    probes, sizes = [], []
    for a in agents:
        A, b, c = a.matrices(horizon)
        n = a.state_size
        sizes.append(n)
        probes += [LTVAgent(A, b, c, x0=np.eye(n)[i]) for i in range(n)]
    y = MultiAgentSystem(probes, horizon, backend=backend).noise_free_outputs(np.zeros((1, len(probes), horizon)))[0]
    out, start = [], 0
    for n in sizes:
        out.append(y[start:start + n].T.copy())
        start += n
    return out


def applied_inputs(plant, inputs: np.ndarray) -> np.ndarray | None:
    """The inputs ``plant`` really applies for ``inputs`` ``(B, M, N)``, if it reports them (else None)."""
    fn = getattr(plant, "applied_inputs", None)
    return None if fn is None else np.asarray(fn(inputs), dtype=float)


class FaultyPlant:
    """A plant with iteration-varying initial states, saturation and disturbances (module doc).

    Parameters
    ----------
    plant : Plant
        The plant wrapped.  Initial shifts need its agents (``plant.agents``,
        LTV agents as in :class:`~masilc.system.simulator.MultiAgentSystem`).
    initial_shift : InitialShift, optional
    saturation : Saturation, optional
    disturbance : Disturbance, optional
    seed : int or None
        Seed of every draw (shifts, disturbances); the measurement noise
        stays the wrapped plant's.

    Examples
    --------
    >>> import numpy as np
    >>> from masilc import LTVAgent, MultiAgentSystem
    >>> inner = MultiAgentSystem([LTVAgent([[0.5]], [1.0], [1.0])], horizon=3)
    >>> plant = FaultyPlant(inner, saturation=Saturation.symmetric(1.0))
    >>> plant.run_trials(np.full((1, 1, 3), 5.0))[0, 0]
    array([1.  , 1.5 , 1.75])
    """

    def __init__(self, plant, *, initial_shift: InitialShift | None = None, saturation: Saturation | None = None,
                 disturbance: Disturbance | None = None, seed: int | None = None):
        for name, value, kind in (("initial_shift", initial_shift, InitialShift), ("saturation", saturation, Saturation),
                                  ("disturbance", disturbance, Disturbance)):
            if value is not None and not isinstance(value, kind):
                raise MasilcError(f"{name}: expected a {kind.__name__}, got {type(value).__name__}")
        if seed is not None and (isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0):
            raise MasilcError(f"seed: expected a non-negative integer or None, got {seed!r}")
        self.plant = plant
        self.initial_shift = initial_shift
        self.saturation = saturation
        self.disturbance = disturbance
        self.seed = int(np.random.SeedSequence().entropy) if seed is None else int(seed)  # recorded, so reproducible
        self._O = None
        if initial_shift is not None:
            agents = getattr(plant, "agents", None)
            if agents is None:
                raise MasilcError("initial_shift: needs a plant that exposes its LTV agents (a MultiAgentSystem)")
            if getattr(plant, "linear", True) is False:
                raise MasilcError("initial_shift: shifts are added through the free response of LTV agents "
                                  "(eq. 3.15); the plant has nonlinear agents")
            self._O = free_response(agents, plant.horizon)
            self._sizes = [O.shape[1] for O in self._O]
        self.trials_run = 0
        self._log: dict[bytes, list[int]] = {}
        self._cursor: dict[bytes, int] = {}

    @property
    def n_agents(self) -> int:
        return self.plant.n_agents

    @property
    def horizon(self) -> int:
        return self.plant.horizon

    @property
    def agents(self):
        return getattr(self.plant, "agents", None)

    def to_dict(self) -> dict:
        return {"initial_shift": None if self.initial_shift is None else self.initial_shift.to_dict(),
                "saturation": None if self.saturation is None else self.saturation.to_dict(),
                "disturbance": None if self.disturbance is None else self.disturbance.to_dict(),
                "seed": self.seed}

    # -- what the plant does to one trial ---------------------------------
    def applied_inputs(self, inputs) -> np.ndarray:
        """The inputs the actuators apply, ``(B, M, N)``: clipped when saturated."""
        u = np.asarray(inputs, dtype=float)
        return u.copy() if self.saturation is None else self.saturation.apply(u)

    def trial_faults(self, i: int) -> tuple[list[np.ndarray] | None, np.ndarray | None]:
        """The shifts Δ_j (one ``(n_j,)`` per agent) and disturbance ``(M, N)`` of plant trial i."""
        rng = np.random.default_rng(np.random.SeedSequence(self.seed, spawn_key=(1, int(i))))
        shifts = None
        if self.initial_shift is not None:
            flat = self.initial_shift.sample(rng, sum(self._sizes))
            shifts = np.split(flat, np.cumsum(self._sizes)[:-1])
        d = None
        if self.disturbance is not None:
            d = self.disturbance.sample(rng, (self.n_agents, self.horizon))
        return shifts, d

    def shift_response(self, shifts) -> np.ndarray:
        """O_j Δ_j for every agent, ``(M, N)``."""
        return np.stack([O @ s for O, s in zip(self._O, shifts)])

    def _prepare(self, inputs):
        u = np.asarray(inputs, dtype=float)
        if u.ndim != 3 or u.shape[1:] != (self.n_agents, self.horizon):
            raise MasilcError(f"inputs: expected shape (B, {self.n_agents}, {self.horizon}), got {u.shape}")
        return self.applied_inputs(u)

    def _faulted(self, applied, trials, outputs_of):
        """Outputs with the faults of ``trials`` for the applied inputs; ``outputs_of`` runs the inner plant."""
        faults = [self.trial_faults(i) for i in trials]
        plant_in = applied.copy()
        if self.disturbance is not None and self.disturbance.where == "input":
            plant_in += np.stack([d for _, d in faults])
        y = np.asarray(outputs_of(plant_in), dtype=float)
        if self.disturbance is not None and self.disturbance.where == "output":
            y = y + np.stack([d for _, d in faults])
        if self.initial_shift is not None:
            y = y + np.stack([self.shift_response(s) for s, _ in faults])
        return y

    def run_trials(self, inputs) -> np.ndarray:
        """Measured outputs ``(B, M, N)`` of trials with this wrapper's faults."""
        applied = self._prepare(inputs)
        trials = list(range(self.trials_run, self.trials_run + applied.shape[0]))
        y = self._faulted(applied, trials, self.plant.run_trials)
        for i, u in zip(trials, applied):
            self._log.setdefault(u.tobytes(), []).append(i)
        self.trials_run += applied.shape[0]
        return y

    def noise_free_outputs(self, inputs) -> np.ndarray:
        """Outputs without measurement noise of trials already run with these (applied) inputs."""
        if not isinstance(self.plant, NoiseFreePlant):
            raise MasilcError("noise_free_outputs: the wrapped plant cannot give noise-free outputs")
        applied = self._prepare(inputs)
        trials = []
        for b, u in enumerate(applied):
            key = u.tobytes()
            runs = self._log.get(key)
            if not runs:
                raise MasilcError(f"noise_free_outputs: input {b} was never run on this plant (the faults of a "
                                  "trial are known only for trials that were run)")
            n = self._cursor.get(key, 0)
            trials.append(runs[min(n, len(runs) - 1)])
            self._cursor[key] = n + 1
        return self._faulted(applied, trials, self.plant.noise_free_outputs)
