"""The run forecast on stand-in plants: each drawn within what the trials measured, run as ``masilc run`` runs.

:func:`path_band` draws stand-ins (:mod:`masilc.analysis.probe`) within the
identification's standard error (Theorem 3), the stand-in's own error and
the measurement noise, and runs on each the law, supervision included when
a ``runner`` gives the run (:class:`Run`); without one the law alone
(:func:`law_run`).  The final true max|e| over the drawn plants makes the
:class:`Band` of ``masilc check --predict``.
"""

from __future__ import annotations

import time

import numpy as np

from masilc.analysis.forecast import BLOW_UP, model_base_output
from masilc.analysis.probe import StandIn
from masilc.analysis.surrogate import SurrogatePlant
from masilc.system.plant import run_trials
from masilc.tuning.noise_choice import is_measurement_noise

__all__ = ["Band", "Run", "law_run", "PreparedLaw", "path_band", "BAND_PLANTS"]

#: Plants drawn for the band (fewer when a law's forecast is slow: at least 5, about 3 s in all).
BAND_PLANTS = 20


class Band:
    """The final true max|e| over the drawn plants: ``finals`` ``(S,)``, ``peaks`` ``(S,)`` (peak / initial)."""

    def __init__(self, finals, peaks, plants: int, noise_std: float, stops=()):
        self.finals = np.asarray(finals, dtype=float)
        self.peaks = np.asarray(peaks, dtype=float)
        self.plants, self.noise_std = plants, noise_std
        self.stops = list(stops)

    @property
    def median(self) -> float:
        return float(np.median(self.finals))

    @property
    def low(self) -> float:
        """10th percentile."""
        return float(np.percentile(self.finals, 10))

    @property
    def high(self) -> float:
        """90th percentile."""
        return float(np.percentile(self.finals, 90))

    def to_dict(self) -> dict:
        return {"median": self.median, "p10": self.low, "p90": self.high, "plants": self.plants,
                "noise_std": self.noise_std, "peak_p90": float(np.percentile(self.peaks, 90))}


class Run:
    """What a forecast reads of a run: ``true_error_max`` ``(k+1, M)`` (noise-free), ``inputs`` ``(k+1, M, N)``,
    ``stop_reason``."""

    def __init__(self, true_error_max, inputs, stop_reason: str = "completed"):
        self.true_error_max = np.asarray(true_error_max, dtype=float)
        self.inputs = np.asarray(inputs, dtype=float)
        self.stop_reason = stop_reason

    @classmethod
    def of(cls, history) -> "Run":
        """From a :class:`~masilc.running.history.History` of a run on a plant with noise-free outputs."""
        return cls(history.true_error_max, history.inputs, str(history.metadata.get("stop_reason", "completed")))

    @property
    def finals(self) -> float:
        """The final true max|e| over the agents."""
        return float(np.max(self.true_error_max[-1]))

    @property
    def peak_ratio(self) -> float:
        e = np.max(self.true_error_max, axis=1)
        return float(np.max(e) / e[0]) if e[0] > 0 else float(np.max(e) > 0)


def law_run(law, problem, model, plant, iterations: int, *, safeguards=None, state=None) -> Run:
    """The law alone (no supervisor) run on ``plant`` for K iterations: the fallback of a forecast without a runner."""
    u = np.broadcast_to(np.asarray(problem.u0, dtype=float), (problem.n_agents, problem.horizon)).copy()
    P = problem.topology.P
    ref = problem.reference[None, :]
    if state is None:
        state = law.init(problem, model, safeguards=safeguards)
    emax, inputs, why = [], [], "completed"
    with np.errstate(over="ignore", invalid="ignore"):
        for k in range(iterations + 1):
            y = run_trials(plant, u[None])[0]
            true = plant.noise_free_outputs(u[None])[0]
            emax.append(np.abs(ref - true).max(axis=1))
            inputs.append(u)
            if k == iterations:
                break
            if not np.all(np.isfinite(emax[-1])) or emax[-1].max() > BLOW_UP * max(emax[0].max(), 1e-300):
                why = "blown up"
                break
            u, state = law.step(state, k, u, y, P @ (ref - y))
            u = np.asarray(u, dtype=float)
    return Run(emax, inputs, why)


def _same_problem(a, b) -> bool:
    """The same reference, base input and graph (an :class:`~masilc.problem.ILCProblem` made again from one scenario)."""
    if a is b:
        return True
    return (np.array_equal(a.reference, b.reference) and np.array_equal(np.asarray(a.u0), np.asarray(b.u0))
            and np.array_equal(a.topology.P, b.topology.P))


class PreparedLaw:
    """``law`` with its ``init`` on one (problem, model, safeguards) done once and reused.

    A forecast runs the same law on many stand-in plants from the same
    identified model, and the law's state after ``init`` depends on the
    model alone (the choice of ``auto`` is the costly case); a law's step
    is pure (:mod:`masilc.laws.base`), so the state can be shared, and one
    made already (``state``) can be given.  Any
    other ``init`` (a supervisor's re-identified model) is the law's own.
    Everything else is the wrapped law's.
    """

    def __init__(self, law, problem, model, safeguards=None, *, state=None):
        self._law, self._key = law, (problem, model, safeguards)
        self._state = law.init(problem, model, safeguards=safeguards) if state is None else state

    def init(self, problem, model, *, safeguards=None):
        p, m, g = self._key
        if model is m and safeguards == g and _same_problem(problem, p):
            return self._state
        return self._law.init(problem, model, safeguards=safeguards)

    def __getattr__(self, name):
        return getattr(self._law, name)



def path_band(law, problem, model, iterations: int, error, stand_in: "StandIn | None", *, runner=None,
              safeguards=None, seed: int = 0, plants: int = BAND_PLANTS, budget_seconds: float = 3.0,
              prepared=None) -> Band:
    """The run forecast on stand-in plants drawn within what the trials measured.

    Plant i is ``stand_in.plant(...)`` (:class:`~masilc.analysis.probe.StandIn`; the model itself without one) with

    * G_j = f_j·Ĝ_j + E_j: entries E_j(t, s) ~ N(0, σ_id(j, s)²) where Ĝ_j is
      causal and nonzero (the identification's standard error, Theorem 3) and
      a gain factor f_j = 1 + ε_j z: ε_j the stand-in's relative error at the
      validation trial beyond the noise (``stand_in.spread``); without a
      stand-in the validation's gain and spread (as :func:`~masilc.tuning.prediction.forecast_band`);
    * the base output and the probed outputs moved by their measurement
      noise (χ̂/√Q and χ̂ per sample): the true outputs the measured ones may
      stand for (the input map is refitted on them);
    * beyond the last knot of the path, a curvature drawn uniformly in [0, 1]:
      from the last segment's slope held to its last change of slope continued;
    * measurement noise of std χ̂ (when the identification measured noise).

    Each is run by ``runner(plant, law)`` (a History with noise-free outputs:
    the run as ``masilc run`` makes it, law and supervision) or, without one,
    by the law alone (:func:`law_run`); the final true max|e| of each makes the band.

    Parameters
    ----------
    law, problem, model, iterations, error, safeguards, seed, plants, budget_seconds
        As :func:`~masilc.tuning.prediction.forecast_band` (``budget_seconds``: CPU seconds for the band).
    stand_in : StandIn or None
    runner : callable, optional
    prepared : PreparedLaw, optional
        ``law`` with its ``init`` done (made here when None).

    Returns
    -------
    Band
        With ``stops``: the runs stopped before K (the supervisor's or a limit's reason).
    """
    G = np.asarray(model.lifted, dtype=float)
    y0 = model_base_output(model)
    chi = error.noise_std if is_measurement_noise(error.noise_std, problem, model) else 0.0
    chi = float(chi or 0.0)
    repeats = int(model.repeats or 1)
    law = PreparedLaw(law, problem, model, safeguards) if prepared is None else prepared
    causal = np.tril(np.ones(G.shape[1:], dtype=bool))[None] & (G != 0)
    sd = np.broadcast_to(np.asarray(error.sigma, dtype=float), G.shape[:2])[:, None, :]
    if stand_in is not None:
        centre, width = np.ones(G.shape[0]), np.asarray(stand_in.spread, dtype=float)
    elif error.gain is not None:
        centre, width = np.asarray(error.gain, dtype=float), np.asarray(error.gain_spread, dtype=float)
    elif error.validation is not None:
        centre, width = np.ones(G.shape[0]), np.asarray(error.validation, dtype=float)
    else:
        centre, width = np.ones(G.shape[0]), np.zeros(G.shape[0])
    u0 = np.broadcast_to(np.asarray(problem.u0, dtype=float), y0.shape)
    rng = np.random.default_rng(seed)
    finals, peaks, stops = [], [], []
    started = time.process_time()
    S, i = int(plants), 0
    while i < S:
        factors = np.maximum(centre + width * rng.standard_normal(centre.shape), 0.05)
        drawn = G * factors[:, None, None] + np.where(causal, sd * rng.standard_normal(G.shape), 0.0)
        base = y0 + chi / np.sqrt(repeats) * rng.standard_normal(y0.shape)
        if stand_in is None:
            plant = SurrogatePlant(drawn, base, u0, noise_std=chi, seed=seed + 1 + i)
        else:
            measured = stand_in.probe.outputs
            if chi > 0:
                measured = measured + chi * rng.standard_normal(measured.shape)
            plant = stand_in.plant(model, lifted=drawn, base_output=base, outputs=measured if chi > 0 else None,
                                   curvature=float(rng.uniform()), noise_std=chi, seed=seed + 1 + i)
        if runner is not None:
            run = Run.of(runner(plant, law))
        else:
            run = law_run(law, problem, model, plant, iterations, safeguards=safeguards)
        finals.append(run.finals if np.all(np.isfinite(run.true_error_max[-1])) else float("inf"))
        peaks.append(run.peak_ratio)
        stops.append(run.stop_reason)
        if i == 0:
            took = time.process_time() - started
            S = max(min(S, int(budget_seconds / max(took, 1e-9))), min(5, S))
        i += 1
    return Band(finals, peaks, len(finals), chi, stops=[r for r in stops if r not in ("completed", "tolerance")])
