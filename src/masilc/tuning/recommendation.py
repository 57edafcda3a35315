"""Gains and laws chosen from the identified data alone: :func:`recommend`.

For each law family, a grid of its tuning parameter (the gain γ of the
paper's law, P-type, PD-type and gradient ILC; the weight r of
norm-optimal ILC) is scored on the identified model, without a plant
trial:

* ‖T‖₂ < 1 (:func:`~masilc.analysis.convergence.monotonic_norm`): the
  error's 2-norm is predicted to fall at every iteration; the most
  aggressive such value is refined by bisection (``monotone_limit``);
* the law is run on the model (:func:`~masilc.analysis.forecast.forecast`):
  predicted learning trials to the tolerance (or, without a tolerance or
  when none reaches it, the predicted max |e| after K iterations), the
  predicted peak and the largest input.

A candidate is *safe* when its forecast never exceeds the initial max |e|
and never proposes an input beyond the input limit (when one is given).
``fastest`` is, per family, the safe value with the fewest predicted
trials.  With an input limit, the constrained (projected) norm-optimal
law joins; where the spectrum of P is real and positive, the heavy-ball
acceleration (:mod:`masilc.laws.momentum`) joins with its classical
weights, and its safety is decided by the same forecast and by the rate
of its second-order recursion (computed only for a candidate the forecast
has not already refused).  The polynomial law (:mod:`masilc.laws.polynomial`:
step sizes 1/λ_i(P) in a repeating period around norm-optimal ILC) is
scored over the weight r by the same forecast, and the period's rate
ρ(Φ)^(1/p) is checked for its fastest safe candidate.  The choice over all families is the safe
candidate with the fewest predicted trials (ties: the simpler law, in the
order of ``FAMILIES``).

Measurement noise: where the identification estimates it (the variance of
Q > 1 repeated experiments, or a design's residual), the chosen law's
noise-aware variants (gated first step, decreasing gain, iterate
averaging) are scored on the model under simulated noise of that std and
the best is run (:mod:`masilc.tuning.noise_choice`), so that the noise is averaged
out after the transient instead of leaving the floor of Theorem 4 — unless
the identification trials showed the plant drifting
(:func:`~masilc.identification.diagnostics.drifting`): an average of
inputs that suited earlier plants is then worse than the floor, and the
chosen variant runs without averaging or a decreasing gain
(:func:`~masilc.tuning.noise_choice.tracking`).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from numpy.linalg import LinAlgError   # the class scipy.linalg raises
from masilc._cputime import counting
from masilc._threads import blas_threads
from masilc.analysis.convergence import (DENSE_EIG_LIMIT, lifted_error_map, momentum_rate, monotonic_norm,
                                         monotonic_norm_bounds, periodic_rate)
from masilc.analysis.forecast import Forecast, model_base_output
from masilc.errors import MasilcError
from masilc.identification.diagnostics import drifting, estimated_noise
from masilc.identification.model_error import LARGE, identification_error, plausible_plant
from masilc.laws.constrained import ConstrainedLaw, respects_limit
from masilc.laws.base import Schedule
from masilc.laws.linear import LinearLaw
from masilc.laws.maxnorm import MaxNormLaw
from masilc.laws.momentum import MomentumLaw, MomentumState, heavy_ball_parameters
from masilc.laws.optimal import GradientLaw, NormOptimalLaw
from masilc.laws.polynomial import PolynomialLaw, PolynomialState
from masilc.laws.pd import PDTypeLaw, PTypeLaw
from masilc.laws.reciprocal import ReciprocalIOCPLaw
from masilc.problem import Safeguards
from masilc.tuning.batch_forecast import BATCH_BYTES, forecast_many
from masilc.tuning.design_memo import digest, remembered
from masilc._deferred import Deferred, deferred, stored
from masilc.tuning.drift_choice import drift_choice, drift_rate
from masilc.tuning.noise_choice import is_measurement_noise, noise_aware, tracking
from masilc.tuning.robust import conservative_variants, gain_factors, robust_choice

__all__ = ["FAMILIES", "DEFAULT_FAMILIES", "Candidate", "FamilyRecommendation", "Recommendation", "recommend"]

#: Law families scored by :func:`recommend`, simplest first.
FAMILIES = ("paper", "p-type", "pd-type", "gradient", "norm-optimal", "constrained", "momentum", "polynomial",
            "max-norm")
#: The families scored unless others are asked for: all but max-norm, whose forecast solves one linear
#: programme per agent and iteration (seconds on Example 3 instead of milliseconds).
DEFAULT_FAMILIES = FAMILIES[:-1]

_GAINS = tuple(sorted({*np.geomspace(0.05, 4.0, 10), 1.0}))  # γ = 1: the paper's law itself is always scored
#: Families whose fastest law also has its smaller-step variants scored on plants within a large model error.
ROBUST_FAMILIES = 3
#: Golden-section steps refining the best grid value of each family.
REFINE_STEPS = 8
_WEIGHTS = tuple(np.geomspace(1e-8, 1.0, 9))


@dataclass(frozen=True)
class Candidate:
    """One law with one parameter value, scored on the model.

    ``norm`` (‖T‖₂, reported for each family's fastest law; it decides nothing) is
    computed when first read.
    """

    family: str
    parameter: str
    value: float
    law: object
    norm: float | None = deferred()
    forecast: Forecast
    trials: int | None
    safe: bool

    def score(self) -> tuple:
        """Smaller is better: reaches the tolerance first, else the smallest final error."""
        if self.trials is not None:
            return (0, self.trials, self.forecast.final)
        return (1, self.forecast.final if np.isfinite(self.forecast.final) else np.inf, 0)

    def to_dict(self) -> dict:
        f = self.forecast
        return {"family": self.family, "parameter": self.parameter, "value": self.value, "law": self.law.to_dict(),
                "norm_T": self.norm, "trials_to_tolerance": self.trials, "final": f.final, "peak": f.peak,
                "initial": f.initial, "input_max": float(f.input_max.max()), "safe": self.safe}


@dataclass(frozen=True)
class FamilyRecommendation:
    """Per family: the most aggressive monotone value and the fastest safe one.

    ``monotone_limit`` (reported; it decides nothing) is computed when first read.
    """

    family: str
    parameter: str
    monotone_limit: float | None = deferred()
    fastest: Candidate | None
    candidates: tuple

    def to_dict(self) -> dict:
        return {"family": self.family, "parameter": self.parameter, "monotone_limit": self.monotone_limit,
                "fastest": None if self.fastest is None else self.fastest.to_dict()}


@dataclass(frozen=True)
class Recommendation:
    """What :func:`recommend` found; ``choice`` is the law ``auto`` runs."""

    choice: object
    chosen: Candidate
    families: tuple
    tolerance: float | None
    iterations: int
    input_limit: float | None
    noise_std: float | None
    reason: str
    notes: tuple = field(default=())
    under_noise: object = None   # masilc.tuning.noise_choice.NoiseChoice when the identification estimated noise
    model_error: object = None   # masilc.identification.model_error.ModelError the choice was made with
    robust: object = None        # masilc.tuning.robust.RobustChoice when the model error is large

    def to_dict(self) -> dict:
        return {"choice": self.choice.to_dict(), "chosen": self.chosen.to_dict(), "reason": self.reason,
                "tolerance": self.tolerance, "iterations": self.iterations, "input_limit": self.input_limit,
                "noise_std": self.noise_std, "families": [f.to_dict() for f in self.families],
                "notes": list(self.notes),
                "under_noise": None if self.under_noise is None else self.under_noise.to_dict(),
                "model_error": None if self.model_error is None else self.model_error.to_dict(),
                "robust": None if self.robust is None else self.robust.to_dict()}


def _too_large(G) -> bool:
    """More rows M·N than a dense (M·N)² error map may have here (:data:`DENSE_EIG_LIMIT`)."""
    G = np.asarray(G) if not hasattr(G, "shape") else G
    return G.shape[0] * G.shape[1] > DENSE_EIG_LIMIT


def _monotone(G, K, P) -> bool:
    """‖T‖₂ < 1, decided by a Cholesky factorisation of I − TᵀT (cheaper than an SVD)."""
    from scipy.linalg import cholesky   # start-up: not needed to load a scenario

    if _too_large(G):
        # no dense (M·N)² map: decide on the upper end of the Lanczos interval of ‖T‖₂
        return bool(monotonic_norm_bounds(G, K, P, stop_above=1.0).upper < 1.0)
    with blas_threads():
        T = lifted_error_map(G, K, P)
        try:
            cholesky(np.eye(T.shape[0]) - T.T @ T, lower=True)
        except LinAlgError:
            return False
    return True


class _Scorer:
    def __init__(self, problem, model, iterations, tolerance, input_limit, safeguards, plant=None):
        self.problem, self.model = problem, model
        # the forecasts run on the plausible plant where there is one; the laws are initialised on the model
        self.on = model if plant is None else dataclasses.replace(model, lifted=plant.lifted)
        self.K, self.tol, self.limit = iterations, tolerance, input_limit
        self.safeguards = safeguards
        self.G = np.asarray(model.lifted, dtype=float)
        self.P = problem.topology.P
        self._states: dict = {}     # operator key -> LinearState, oldest first
        self._norms: dict = {}      # law -> ‖T‖₂ (reported norms)
        self._digests: dict = {}    # what a law needs of the model -> its digest (tuning/design_memo)

    def digest(self, needs: str = "lifted") -> bytes:
        """A digest of the graph, the sizes and what a law that ``needs`` it reads of the model (once per scorer)."""
        if needs not in self._digests:
            part = {"iocp": self.model.iocp, "lifted": self.model.lifted}.get(needs)
            part = None if part is None else np.asarray(part, dtype=float)
            self._digests[needs] = digest(needs, self.problem.n_agents, self.problem.horizon,
                                          np.asarray(self.P, dtype=float), part)
        return self._digests[needs]

    def init(self, law):
        """``law.init`` on the model, shared by the laws that differ only in gain and schedule.

        A :class:`~masilc.laws.linear.LinearLaw` precomputes K_j at γ = 1, which
        neither field changes, so a family's grid, its refinement and its
        monotone limit build K_j once.  The states kept hold at most as many
        bytes as Ĝ (and at least the newest one); a choice made before on the
        same model built them already (:mod:`masilc.tuning.design_memo`).  The
        polynomial law and heavy-ball momentum around a linear law take their
        base's state from here (what their ``init`` makes, with the norm-optimal
        grid's K_j), and the polynomial schedule of the graph is made once.
        """
        if type(law) is PolynomialLaw and isinstance(law.base, LinearLaw):
            # PolynomialLaw.init: the base's state (the norm-optimal grid's own K_j) and the graph's schedule
            schedule = remembered(("schedule", self.digest("none"), law.max_period, law.cluster),
                                  lambda: law.schedule_for(self.problem))
            return PolynomialState(base=self.init(law.base), schedule=schedule, previous=None)
        if type(law) is MomentumLaw and isinstance(law.base, LinearLaw):   # MomentumLaw.init, the base's state shared
            return MomentumState(base=self.init(law.base), previous=None)
        if not isinstance(law, LinearLaw):
            return law.init(self.problem, self.model, safeguards=self.safeguards)
        key = dataclasses.replace(law, gain=1.0, schedule=Schedule())
        state = self._states.pop(key, None)
        if state is None:   # the same K_j as an earlier choice on this model built (a re-choice's: tuning/design_memo)
            state = remembered(("linear", type(key).__name__, repr(key.to_dict()), self.digest(key.needs)),
                               lambda: law.init(self.problem, self.model, safeguards=self.safeguards))
        self._states[key] = state
        while len(self._states) > 1 and sum(s.operators.nbytes for s in self._states.values()) > self.G.nbytes:
            del self._states[next(iter(self._states))]
        return state

    def with_norm(self, c: Candidate | None) -> Candidate | None:
        """The candidate with ‖T‖₂ (one SVD) computed when first read, for the ones that are reported."""
        if c is None:
            return c
        return dataclasses.replace(c, norm=Deferred(lambda law=c.law: _capped(self.norm, law)))

    def norm(self, law) -> float | None:
        """‖T‖₂ of ``law`` on the model (None for a law without a linear operator), once per law."""
        key = repr(law.to_dict())
        if key not in self._norms:
            op = law.operator(self.init(law), 0)
            self._norms[key] = None if op is None else float(monotonic_norm(self.G, op, self.P))
        return self._norms[key]

    def scored(self, family, parameter, value, law, f) -> Candidate:
        """The candidate of ``law`` from its forecast ``f``: trials to the tolerance, safe or not."""
        trials = None if self.tol is None else f.trials_to(self.tol)
        safe = f.never_above_initial and np.all(np.isfinite(f.error_max))
        if self.limit is not None:
            safe = safe and float(f.input_max.max()) <= self.limit * (1 + 1e-12)
        return Candidate(family, parameter, float(value), law, None, f, trials, bool(safe))

    def candidate(self, family, parameter, value, law) -> Candidate | None:
        """``law`` scored on the model; None when its ``init`` refuses the model."""
        return self.candidates([(family, parameter, value, law)])[0]

    def candidates(self, items) -> list:
        """:meth:`candidate` of every ``(family, parameter, value, law)``, the forecasts run in batches.

        The forecasts are those of :func:`~masilc.analysis.forecast.forecast`, bit for bit
        (:func:`~masilc.tuning.batch_forecast.forecast_many`); the states of one batch are held
        together, at most about :data:`~masilc.tuning.batch_forecast.BATCH_BYTES` of operators.
        """
        out: list = [None] * len(items)
        batch: list = []
        held, seen = 0, set()

        def flush():
            nonlocal held
            if batch:
                entries = [(items[i][3], state) for i, state in batch]
                for (i, _), f in zip(batch, forecast_many(entries, self.problem, self.on, self.K,
                                                          safeguards=self.safeguards)):
                    out[i] = self.scored(*items[i], f)
            batch.clear()
            seen.clear()
            held = 0

        for i, (_, _, _, law) in enumerate(items):
            try:
                state = self.init(law)
            except MasilcError:
                continue
            ops = getattr(state, "operators", getattr(getattr(state, "base", None), "operators", None))
            if ops is not None and id(ops) not in seen:
                seen.add(id(ops))
                held += ops.nbytes
            batch.append((i, state))
            if held > BATCH_BYTES:
                flush()
        flush()
        return out


def _capped(function, *args):
    """``function(*args)`` under the BLAS thread cap (a deferred figure is computed after :func:`recommend`)."""
    with blas_threads():
        return function(*args)


def _golden(family, parameter, make, cands):
    """Golden-section search (in log scale) between the grid neighbours of the best safe value.

    A generator: it yields the list of values it needs scored and is sent their candidates
    (None where ``init`` refused the model); it returns the candidates it scored.
    """
    safe = sorted((c for c in cands if c.safe), key=Candidate.score)
    if not safe:
        return []
    values = sorted(c.value for c in cands)
    i = values.index(safe[0].value)
    lo = np.log(values[i - 1] if i > 0 else values[i] / 2)
    hi = np.log(values[i + 1] if i + 1 < len(values) else values[i] * 2)
    found = []

    def score(c):
        if c is None:
            return (2, np.inf, 0)
        found.append(c)
        return c.score() if c.safe else (2, np.inf, 0)

    g = (np.sqrt(5) - 1) / 2
    a, b = lo, hi
    x1, x2 = b - g * (b - a), a + g * (b - a)
    c1, c2 = yield [x1, x2]
    f1, f2 = score(c1), score(c2)
    for _ in range(REFINE_STEPS - 2):
        if f1 <= f2:
            b, x2, f2 = x2, x1, f1
            x1 = b - g * (b - a)
            f1 = score((yield [x1])[0])
        else:
            a, x1, f1 = x1, x2, f2
            x2 = a + g * (b - a)
            f2 = score((yield [x2])[0])
    return found


def _refine_all(sc, jobs) -> list:
    """The golden-section refinement of every family at once: one batch of forecasts per step.

    ``jobs``: ``(family, parameter, make, candidates)`` per family; returns the refined candidates of
    each, as each family's own search would find them.
    """
    gens = [_golden(*job) for job in jobs]
    found: list = [[] for _ in jobs]
    asks: dict = {}

    def advance(i, sent):
        try:
            asks[i] = gens[i].send(sent)
        except StopIteration as stop:
            found[i] = stop.value
            asks.pop(i, None)

    for i in range(len(gens)):
        advance(i, None)
    while asks:
        order = sorted(asks)
        items = [(jobs[i][0], jobs[i][1], float(np.exp(x)), jobs[i][2](float(np.exp(x)))) for i in order
                 for x in asks[i]]
        got = iter(sc.candidates(items))
        replies = {i: [next(got) for _ in asks[i]] for i in order}
        for i in order:
            advance(i, replies[i])
    return found


def _refine(sc, family, parameter, make, cands) -> list:
    """Golden-section search (in log scale) between the grid neighbours of the best safe value."""
    return _refine_all(sc, [(family, parameter, make, cands)])[0]


def _gain_monotone(scorer, make):
    """``v -> ‖T(v)‖₂ < 1`` for a family whose operator is v·K (a gain): one product for all v.

    T(v) = I − vB with B = blkdiag(G_j K_j)(P ⊗ I) at v = 1, so
    I − T(v)ᵀT(v) = v(B + Bᵀ) − v²BᵀB; each v costs one Cholesky factorisation.
    """
    from scipy.linalg import cholesky   # start-up: not needed to load a scenario

    law = make(1.0)
    with blas_threads():
        B = -lifted_error_map(scorer.G, law.operator(scorer.init(law), 0), scorer.P)
        B[np.diag_indices(B.shape[0])] += 1.0
        S, Q = B + B.T, B.T @ B

    def monotone(v):
        with blas_threads():
            try:
                cholesky(v * S - v * v * Q, lower=True)
            except LinAlgError:
                return False
        return True
    return monotone


def _monotone_limit(scorer, make, values, increasing=True) -> float | None:
    """Most aggressive value with ‖T‖₂ < 1, refined by bisection towards the first failing value.

    ``increasing``: the parameter is a gain (operator v·K), decided by :func:`_gain_monotone`;
    otherwise (the weight r of norm-optimal ILC) each value builds its own T.
    """
    def monotone(v):
        law = make(v)
        return _monotone(scorer.G, law.operator(scorer.init(law), 0), scorer.P)

    if increasing and isinstance(make(1.0), LinearLaw) and make(1.0).schedule.constant and not _too_large(scorer.G):
        monotone = _gain_monotone(scorer, make)  # noqa: F811

    order = list(values) if increasing else list(values)[::-1]
    ok, bad = None, None
    for v in order:
        if monotone(v):
            ok = v
        else:
            if ok is not None:
                bad = v
                break
    if ok is None:
        return None
    if bad is None:
        return float(ok)
    lo, hi = ok, bad
    for _ in range(8):
        mid = np.sqrt(lo * hi)
        if monotone(mid):
            lo = mid
        else:
            hi = mid
    return float(lo)


def recommend(problem, model, *, iterations: int, tolerance: float | None = None, input_limit: float | None = None,
              families=DEFAULT_FAMILIES, safeguards=None, model_error=None) -> Recommendation:
    """Score the law families on the identified model and choose one (see the module doc).

    Parameters
    ----------
    problem : ILCProblem
    model : IdentificationResult
        Needs ``lifted`` (and ``iocp``); no plant trial is run.
    iterations : int
        K, the learning iterations planned.
    tolerance : float, optional
        Target max |e|; without it candidates are ranked by predicted final error.
    input_limit : float, optional
        U: candidates whose forecast sends |u| > U are not safe; adds the constrained law.
    families : sequence of str
        Which of :data:`FAMILIES` to score (:data:`DEFAULT_FAMILIES` by default).
    safeguards : Safeguards, optional
    model_error : ModelError, optional
        How far the plant may be from the model
        (:mod:`masilc.identification.model_error`); by default what the
        identification alone reveals.  When it is large (a validation trial
        measured a relative prediction error above
        :data:`~masilc.identification.model_error.LARGE`), the choice is made on
        plants drawn within it (:func:`~masilc.tuning.robust.robust_choice`),
        among each family's fastest law and its more conservative variants.
        Given (a re-choice of ``auto``), the families' monotone limits and
        ‖T‖₂, which decide nothing, are not computed (None).

    Returns
    -------
    Recommendation
    """
    with counting("design"), blas_threads():   # the run's timings count its CPU seconds (masilc._cputime)
        return _recommend(problem, model, iterations=iterations, tolerance=tolerance, input_limit=input_limit,
                          families=families, safeguards=safeguards, model_error=model_error)


def _recommend(problem, model, *, iterations, tolerance, input_limit, families, safeguards,
               model_error) -> Recommendation:
    unknown = sorted(set(families) - set(FAMILIES))
    if unknown:
        raise MasilcError(f"recommend: unknown law family {unknown[0]!r} (known: {', '.join(FAMILIES)})")
    if model is None or model.lifted is None:
        raise MasilcError("recommend: needs an identification that keeps the lifted matrices G_j")
    want = (problem.n_agents, problem.horizon, problem.horizon)
    if tuple(model.lifted.shape) != want:
        raise MasilcError(f"recommend: the identified lifted matrices have shape {tuple(model.lifted.shape)}, "
                          f"the problem needs {want}")
    notes = []
    if input_limit is None and safeguards is not None:
        input_limit = safeguards.input_limit
    if safeguards is None and input_limit is not None:
        safeguards = Safeguards(input_limit=input_limit)
    noise = estimated_noise(model)
    error = model_error if model_error is not None else identification_error(model, noise)
    measured = is_measurement_noise(noise, problem, model)
    plant = plausible_plant(model, error) if measured else None
    if plant is not None:
        notes.append(f"forecasts run on the plausible plant given the identification's standard error (up to "
                     f"{float(np.max(error.standard_error)):.3g} per entry of G): Ĝ with the lags its noise explains "
                     f"shrunk, {plant.distance(model):.3g} of ‖Ĝ_j‖₂ taken for noise (largest agent); the laws "
                     "use Ĝ")
    sc = _Scorer(problem, model, iterations, tolerance, input_limit, safeguards, plant)
    G = sc.G
    N = G.shape[1]
    diag = np.abs(G[:, np.arange(N), np.arange(N)])
    gscale = float(np.median(diag[diag > 0])) if np.any(diag > 0) else 1.0
    sigma2 = float(np.median(np.linalg.norm(G, 2, axis=(1, 2)) ** 2))
    makers = {
        "paper": ("gain", lambda v: ReciprocalIOCPLaw(gain=v), _GAINS, True),
        "p-type": ("gain", lambda v: PTypeLaw(gain=v), tuple(g / gscale for g in _GAINS), True),
        "pd-type": ("gain", lambda v: PDTypeLaw(gain=v), tuple(g / gscale for g in _GAINS), True),
        "gradient": ("gain", lambda v: GradientLaw(gain=v), _GAINS, True),
        "norm-optimal": ("weight", lambda v: NormOptimalLaw(weight=v), tuple(w * sigma2 for w in _WEIGHTS), False),
    }
    out = []
    best_weight = None
    fams = [f for f in FAMILIES if f in families and f in makers]
    # every family's grid in one batch of forecasts, then the refinements side by side (_refine_all)
    grid = iter(sc.candidates([(fam, makers[fam][0], v, makers[fam][1](v)) for fam in fams for v in makers[fam][2]]))
    grids = [[c for c in [next(grid) for _ in makers[fam][2]] if c is not None] for fam in fams]
    refined = _refine_all(sc, [(fam, makers[fam][0], makers[fam][1], cands) for fam, cands in zip(fams, grids)])
    limits = []
    for fam, cands, more in zip(fams, grids, refined):
        parameter, make, values, increasing = makers[fam]
        cands = cands + more
        # a re-choice (on a validated model error) reports its choice, not the monotone limits and norms that the
        # first choice reported: they decide nothing, and cost a factorisation or a Lanczos run each; the first
        # choice computes them when they are read (masilc check --predict prints them, a run does not)
        limit = (Deferred(lambda make=make, values=values, increasing=increasing:
                          _capped(_monotone_limit, sc, make, values, increasing))
                 if cands and model_error is None else None)
        limits.append(limit)
        safe = [c for c in cands if c.safe]
        fastest = min(safe, key=Candidate.score) if safe else None
        fastest = sc.with_norm(fastest) if model_error is None else fastest
        if fam == "norm-optimal" and cands:
            best_weight = (fastest or min(cands, key=Candidate.score)).value
        out.append(FamilyRecommendation(fam, parameter, limit, fastest, tuple(cands)))
    weight = best_weight if best_weight is not None else 1e-4 * sigma2
    if "constrained" in families and input_limit is not None and np.abs(problem.u0).max() <= input_limit:
        cands = []
        # a re-choice on a validated model error scores one weight: each forecast solves M box-constrained least
        # squares per iteration (the robust scoring tries larger weights)
        weights = {weight} if model_error is not None else {weight, weight * 100.0, weight * 1e-2}
        cands = [c for c in sc.candidates([("constrained", "weight", w, ConstrainedLaw(base=NormOptimalLaw(weight=w)))
                                           for w in sorted(weights)]) if c is not None]
        safe = [c for c in cands if c.safe]
        out.append(FamilyRecommendation("constrained", "weight", None,
                                        min(safe, key=Candidate.score) if safe else None, tuple(cands)))
    if "momentum" in families:
        eig = np.linalg.eigvals(sc.P)
        try:
            gamma, mu = heavy_ball_parameters(eig)
        except MasilcError:
            notes.append("momentum: the spectrum of P is not real and positive; heavy ball not tried")
        else:
            cands = []
            bases = (NormOptimalLaw(weight=weight, gain=gamma), ReciprocalIOCPLaw(gain=gamma))
            scored = sc.candidates([("momentum", "momentum", mu, MomentumLaw(base=base, momentum=mu)) for base in bases])
            for base, c in zip(bases, scored):
                if c is None:
                    continue
                if not c.safe:   # already refused by the forecast: the recursion's rate cannot save it
                    cands.append(c)
                    continue
                if _too_large(G):
                    notes.append(f"momentum on {base.name}: M*N = {G.shape[0] * G.shape[1]} > {DENSE_EIG_LIMIT}, "
                                 "the recursion's rate needs a dense eigenvalue computation; not safe")
                    cands.append(dataclasses.replace(c, safe=False))
                    continue
                op = base.operator(sc.init(base), 0)
                rate = remembered(("momentum", sc.digest(), digest(op, mu)),
                                  lambda op=op: momentum_rate(G, op, sc.P, mu))
                if rate >= 1:
                    notes.append(f"momentum on {base.name}: recursion rate {rate:.4g} >= 1, not safe")
                    c = dataclasses.replace(c, safe=False)
                cands.append(c)
            safe = [c for c in cands if c.safe]
            out.append(FamilyRecommendation("momentum", "momentum", None,
                                            min(safe, key=Candidate.score) if safe else None, tuple(cands)))
    if "polynomial" in families:
        out.append(_polynomial_family(sc, weight, sigma2, notes))
    if "max-norm" in families:
        cands = [c for g in (1.0, 0.5) if (c := sc.candidate("max-norm", "gain", g, MaxNormLaw(gain=g))) is not None]
        safe = [c for c in cands if c.safe]
        out.append(FamilyRecommendation("max-norm", "gain", None, min(safe, key=Candidate.score) if safe else None,
                                        tuple(cands)))
    everything = [c for f in out for c in f.candidates]
    if not everything:
        raise MasilcError("recommend: no law family could be scored on this model")
    safe = [c for c in everything if c.safe]
    tolerance_used = tolerance
    if tolerance is None and safe:
        # no tolerance given: the target is to come within 5% of the best predicted final error
        finals = [c.forecast.final for c in safe if np.isfinite(c.forecast.final)]
        if finals:
            target = 1.05 * min(finals)
            notes.append(f"no tolerance given: candidates ranked by predicted trials to max|e| <= {target:.4g} "
                         "(within 5% of the best predicted final error)")
            tolerance_used = target
            fams = []
            for fam in out:
                cands = tuple(dataclasses.replace(c, trials=c.forecast.trials_to(target)) for c in fam.candidates)
                ok = [c for c in cands if c.safe]
                fastest = min(ok, key=Candidate.score) if ok else None
                fastest = sc.with_norm(fastest) if model_error is None else fastest
                fams.append(dataclasses.replace(fam, candidates=cands, fastest=fastest,   # the limit left deferred
                                                monotone_limit=stored(fam, "monotone_limit")))
            out = fams
            everything = [c for f in out for c in f.candidates]
            safe = [c for c in everything if c.safe]
    order = {f: i for i, f in enumerate(FAMILIES)}
    if safe:
        chosen = min(safe, key=lambda c: (*c.score(), order[c.family]))
        how = (f"{chosen.trials} predicted learning trials to max|e| <= {tolerance_used:.4g}" if chosen.trials is not None
               else f"predicted max|e| {chosen.forecast.final:.4g} after {iterations} iterations")
        reason = (f"{chosen.family} with {chosen.parameter} = {chosen.value:.4g}: {how}, the fewest among "
                  f"{len(safe)} of {len(everything)} candidates predicted never to exceed the initial max|e| "
                  f"{chosen.forecast.initial:.4g}" + (f" and to keep |u| <= {input_limit:g}" if input_limit else "")
                  + f" (predicted peak {chosen.forecast.peak:.4g}, max|u| {float(chosen.forecast.input_max.max()):.4g})")
    else:
        chosen = min(everything, key=lambda c: (c.forecast.peak_ratio, *c.score()))
        reason = (f"no candidate is predicted safe; {chosen.family} with {chosen.parameter} = {chosen.value:.4g} "
                  f"has the smallest predicted peak ({chosen.forecast.peak_ratio:.3g} x the initial max|e|)")
        notes.append(reason)
    choice = chosen.law
    alternatives = [f.fastest.law for f in out if f.fastest]
    robust = None
    if error.large:   # scored on plants drawn within the model error: masilc.tuning.robust
        fastest = sorted((f.fastest for f in out if f.fastest), key=lambda c: (*c.score(), order[c.family]))
        pool = [(f"{c.family}, fastest on the model", c.law) for c in fastest]
        # smaller steps of the ROBUST_FAMILIES best families (each variant is S forecasts on drawn plants)
        reach = 1.0 if error.validation is None else float(np.max(gain_factors(error.validation)))
        pool += [(f"{label} ({'constrained' if respects_limit(c.law) else c.law.name})", law)
                 for c in fastest[:ROBUST_FAMILIES] for label, law in conservative_variants(c.law, reach)]
        if not pool:
            pool = [(f"{chosen.family} (no candidate predicted safe)", chosen.law)]
        chi = noise if measured else 0.0
        # behind a fitted input map ψ (Hammerstein plants) the gains are drawn within what ψ leaves unexplained
        relative = error.validation if error.input_map is None else error.map_misfit
        robust = robust_choice(pool, problem, model, iterations, error.sigma, relative=relative,
                               noise_std=chi, tolerance=tolerance_used, safeguards=safeguards, plant=plant,
                               input_map=error.input_map)
        notes.append(f"on the model alone: {reason}")
        reason = f"model error ({error.describe()}): the choice is made on plants drawn within it: {robust.reason}"
        choice = robust.law
        ranked = [law for _, law, _, ok in robust.scored if ok]
        alternatives = ranked[:3] if ranked else [choice]
    if robust is None and measured:
        spread = float(np.max(error.expected_relative(model, _first_step(choice, problem, model, safeguards))))
        if spread > LARGE:   # a noisy Ĝ against the step: score smaller steps of every family under noise too
            notes.append(f"the identification's standard error alone makes the first step's prediction uncertain "
                         f"by {spread:.3g} of it (> {LARGE:g}): smaller gains and larger weights are scored too")
            alternatives = alternatives + [law for fast in alternatives for _, law in conservative_variants(fast)]
    drift = drifting(model)
    rate = drift_rate(drift, problem.n_agents)
    if noise is not None and noise > 0 and rate is None:   # scored under simulated noise: masilc.tuning.noise_choice
        under_noise = noise_aware(choice, problem, model, iterations, noise, input_limit=input_limit,
                                  safeguards=safeguards, alternatives=alternatives, model_error=error.sigma,
                                  plant=plant)
        choice = under_noise.law
        notes.extend(under_noise.notes)
    else:
        under_noise = None
    if rate is not None:   # scored on the drifting model instead: masilc.tuning.drift_choice
        notes.append(f"drift: {drift['note']}")
        tracked = drift_choice([choice, *alternatives], problem, model, iterations, noise or 0.0, rate,
                               offset=int(model.trials or 0), input_limit=input_limit, safeguards=safeguards,
                               plant=plant)
        choice = tracked.law
        notes.extend(tracked.notes)
    elif drift is not None and tracking(choice) is not choice:
        choice = tracking(choice)
        notes.append(f"identification: {drift['note']}: iterate averaging and decreasing gains, which assume a "
                     f"plant that stays, are not used: {choice.describe()}")
    return Recommendation(choice=choice, chosen=chosen, families=tuple(out), tolerance=tolerance,
                          iterations=iterations, input_limit=input_limit, noise_std=noise, reason=reason,
                          notes=tuple(notes), under_noise=under_noise, model_error=error, robust=robust)


def _first_step(law, problem, model, safeguards) -> np.ndarray:
    """Δu_0 = u_1 − u_0 of ``law`` on the model: ``(M, N)``."""
    state = law.init(problem, model, safeguards=safeguards)
    y0 = model_base_output(model)
    u0 = np.asarray(problem.u0, dtype=float)
    u1, _ = law.step(state, 0, u0, y0, problem.topology.P @ (problem.reference[None, :] - y0))
    return np.asarray(u1, dtype=float) - u0


def _polynomial_family(sc, weight, sigma2, notes) -> FamilyRecommendation:
    """Step sizes 1/λ_i(P) around norm-optimal ILC (:mod:`masilc.laws.polynomial`), over the weight r.

    The schedule depends on P alone; each weight r gives K_j and one forecast.
    A candidate whose forecast passes the initial max|e| or the input limit is
    not safe (as for every family); the period's rate ρ(Φ)^(1/p) is computed
    for the fastest safe one only (:func:`masilc.analysis.convergence.periodic_rate`).
    """
    law0 = PolynomialLaw()
    try:
        schedule = law0.schedule_for(sc.problem)
    except MasilcError as exc:
        notes.append(f"polynomial: {exc}")
        return FamilyRecommendation("polynomial", "weight", None, None, ())
    weights = sorted({weight, *(x * sigma2 for x in _WEIGHTS)})
    cands = [c for c in sc.candidates([("polynomial", "weight", w, PolynomialLaw(base=NormOptimalLaw(weight=w)))
                                       for w in weights]) if c is not None]
    safe = [c for c in cands if c.safe]
    fastest = min(safe, key=Candidate.score) if safe else None
    if fastest is not None:
        law = fastest.law
        steps = law.period_steps(sc.init(law))
        rate = remembered(("periodic", sc.digest(), digest(*[a for step in steps for a in step])),
                          lambda: periodic_rate(sc.G, steps, sc.P))
        notes.append(f"polynomial: {schedule.kind} schedule of period {schedule.period} from the spectrum of P "
                     f"(gains {', '.join(f'{g:.4g}' for g in schedule.current)}; exact-model transient bound "
                     f"{schedule.transient:.3g} x the initial max|e|); with r = {fastest.value:.3g} the period's "
                     f"rate on the identified model is {rate:.3g} per trial")
        if rate > 1 + 1e-6:   # 1 itself: directions the weight r leaves unlearnt (they stay, they do not grow)
            notes.append(f"polynomial: periodic rate {rate:.6g} > 1, not safe")
            fastest = None
            cands = [dataclasses.replace(c, safe=False) if c is fastest else c for c in cands]
    return FamilyRecommendation("polynomial", "weight", None, fastest, tuple(cands))

