"""The law ``auto``: the law and gain chosen from the identified data, then run.

``init`` calls :func:`masilc.tuning.recommendation.recommend` on the problem and
the identification (no plant trial) and keeps the chosen law and its
state; ``step``, the per-agent path and ``operator`` are the chosen law's.
With an input limit (the law's ``limit`` or the safeguards'
``input_limit``) the chosen law is wrapped in
:class:`~masilc.laws.constrained.ConstrainedLaw`, so that measurement
noise, which the noise-free forecast does not see, can never push an
input beyond the limit either.

The choice is a design-time computation on everyone's identified data and
the graph (as the choice of a gain is); once made, every agent updates
with its own data only.  Only the parameters below are stored in a
checkpoint: on resume the same identification gives the same choice.

**Validation** (``validate = True``, the default).  Every learning trial
k >= 1 is also a validation trial of the model
(:func:`masilc.identification.model_error.validation_error`): its measured
change y_k − y_{k−1} against the predicted Ĝ_j (u_k − u_{k−1}) gives each
agent's relative prediction error ε_j beyond the noise, at the amplitude
learning actually uses (a nonlinear plant's departure from its
linearisation included; an agent whose predicted change is within
:data:`SNR` noise standard deviations, or below :data:`ROUNDING` times the
largest output, is not judged).  No extra trial is
spent.  When max_j ε_j exceeds
:data:`~masilc.identification.model_error.LARGE` (at most
:data:`MAX_RECHOICES` times in a run), the law is chosen again, for the
K − k remaining iterations, on the model re-centred at the measured trial
(ŷ(u) = y_k + Ĝ (u − u_k)) and on plants drawn within the measured error
(:func:`~masilc.tuning.robust.robust_choice`); the new choice and why are
in ``state.recommendation`` and the run's ``law_choice``.  This needs one
number from each agent per trial, ε_j (a max-consensus along the graph,
as the supervisor's), and the identified data of all agents at a re-choice
(as for the first choice); the per-agent path (``agent_step``) runs the
first choice.  Replaying the same trials (resume) makes the same
decisions.

**An input map.**  The validation trials are data on the plant's static
input map ψ_j as well (:mod:`masilc.tuning.input_map_error`: a Hammerstein
plant, e.g. a saturating actuator).  Where a map fitted on them explains
an agent's trials much better than the linear model, a re-choice scores
its laws on plants that take their inputs through it, held at the edges of
the inputs the trials reached; the next validation then judges the
prediction through ψ, Ĝ (ψ(u_k) − ψ(u_{k−1})), and keeps the choice when
that prediction holds.  After a re-identification the map is fitted again
on the new model with the trials seen so far.

**After a re-identification.**  When the supervisor identifies the plant
again around its best input (:mod:`masilc.running.supervision.reidentification`),
:meth:`AutoLaw.renewed` makes the choice again on the new model, for the
iterations left, and keeps the record: every earlier decision stays in
``state.decisions`` (and so in the run's ``law_choice``), in order, and
the re-identification's choice is one more.  The model error the run
measured is carried into that choice: per agent the larger of the largest
validation error and the supervisor's largest prediction miss since its
last progress (the misses that made it identify again; one number, the
max over the agents, shared as the supervisor's μ_k is).  It is carried
although the new model is local and fresher: what a validation measures
beyond the noise is the plant's departure from a linear model along a
learning step (a nonlinear plant, a gain the identification had wrong),
and a model identified anew around one input with small perturbations
does not remove it along the steps learning then takes; the supervisor
re-identifies precisely because the model stopped predicting, and a model
identified with perturbations scaled down to stay in the safety envelope
carries a larger standard error than the one it replaces.  So a
re-started choice on a plant that already showed a large error is made
on plants drawn within it (:func:`~masilc.tuning.robust.robust_choice`),
as a re-choice is, not on the new model alone.  The new model is then
validated at the next learning trial, as the first one was (with its own
:data:`MAX_RECHOICES`).

**Drift.**  A drift the identification trials showed
(``diagnostics["drift"]``, :func:`~masilc.identification.diagnostics.drifting`,
with its rate per trial) makes the first choice, and every re-choice (the
re-centred model keeps the identification's diagnostics), one for a
drifting plant (:mod:`masilc.tuning.drift_choice`: no iterate averaging or
decreasing gain, scored on the model whose gain drifts at that rate), and
the validations take the drift between the two trials out of the measured
change (the first one compares with the identification's base trial, as
many trials back as the identification took).  A drift that begins after
the identification is watched for in the learning trials
(:mod:`masilc.tuning.drift_rechoice`): once they show it, the law is
chosen again for a drifting plant, and the watch ends: once for each model
(a model the supervisor identifies anew, :meth:`AutoLaw.renewed`, is
watched again from its first learning trial); the decision and why are in
``decisions`` with the validation's.  The watch needs, per trial and
agent, the product Ĝ_j u_j and the last m outputs, and one bit along the
graph (an OR over agents: a max-consensus).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from masilc._cputime import counting
from masilc._validation import finite_real, positive_int
from masilc.errors import MasilcError
from masilc.identification.diagnostics import drifting, estimated_noise
from masilc.identification.model import IdentifiedModel
from masilc.identification.model_error import LARGE, ModelError, identification_error, validation_error
from masilc.laws.base import Law, register_law
from masilc.laws.constrained import ConstrainedLaw, respects_limit
from masilc.problem import ILCProblem
from masilc.tuning.drift_choice import drift_rate
from masilc.tuning.drift_rechoice import drift_decision, watch_step
from masilc.tuning.input_map_error import with_input_map
from masilc.tuning.recommendation import DEFAULT_FAMILIES, FAMILIES, recommend

__all__ = ["AutoLaw", "AutoState", "RecentredModel", "MAX_RECHOICES", "SNR", "ROUNDING"]

#: Re-choices after a validation trial measured a large model error, at most, in one run.
MAX_RECHOICES = 2
#: A validation judges agent j only when its predicted change has an rms above SNR·√2·χ̂ ...
SNR = 3.0
#: ... and above ROUNDING times the largest output (a change at the rounding level is not a test of the model).
ROUNDING = 1e-6


@dataclass(frozen=True)
class AutoState:
    """The chosen law, its state and the full recommendation.

    ``context`` holds what a pending validation needs (problem, model,
    safeguards, limit, and after trial 0 its input and output); ``offset`` is
    the iteration the current choice started from (1 after a re-choice);
    ``decisions`` the record of every validation and re-choice in the run
    (re-identifications included); ``planned`` the re-centred problem and
    model a re-choice was made on; ``measured`` the largest model error
    (:class:`~masilc.identification.model_error.ModelError`) a validation
    trial measured in the run (carried into a choice after a re-identification).
    """

    law: Law
    state: object
    recommendation: object
    context: dict | None = field(default=None, repr=False)
    offset: int = 0
    decisions: tuple = ()
    planned: tuple | None = field(default=None, repr=False)   # (problem, model) of a re-choice
    measured: object = field(default=None, repr=False)        # the largest model error a validation measured


@dataclass(frozen=True)
class RecentredModel(IdentifiedModel):
    """The identified model re-centred at a measured trial: ŷ(u) = y_r + Ĝ (u − u_r) (what a re-choice forecasts on).

    An :class:`~masilc.identification.model.IdentifiedModel`: it keeps the identification's diagnostics
    (its drift test among them); the attributes it does not set are those of a model without single
    experiments or details.
    """

    iocp: np.ndarray
    lifted: np.ndarray
    base_outputs: np.ndarray
    base_estimate: np.ndarray
    delta: np.ndarray
    repeats: int
    noise_std: float | None
    trials: int = 0
    method: str = "re-centred"
    variance: None = None
    experiments: None = None
    diagnostics: dict | None = None
    bandwidth: int | None = None
    details: None = None
    estimator: None = None


def _drift_corrected(model, ctx: dict, k: int) -> np.ndarray:
    """The reference trial of a validation, moved by the drift the identification measured (none: as it is).

    With the output gain drifting by r_j per trial (:func:`~masilc.tuning.drift_choice.drift_rate`), the
    output of trial k − 1 that the prediction Ĝ (u_k − u_{k−1}) is added to is y_{k−1} (1 + r_j n), n the
    trials between the two: 1 between learning trials, the identification's trials when iteration 0
    reused its base trial.
    """
    y_prev = ctx["y_prev"]
    rate = drift_rate(drifting(model), y_prev.shape[0])
    if rate is None:
        return y_prev
    base = np.asarray(model.base_outputs, dtype=float)[0] if model.base_outputs is not None else None
    reused = k == 1 and base is not None and np.array_equal(y_prev, base)
    gap = max(int(model.trials or 0), 1) if reused else 1
    return y_prev * (1.0 + rate * gap)[:, None]


def _mapped(error, model, ctx: dict):
    """``error`` with the static input map that the trials seen so far fit on ``model``
    (:mod:`masilc.tuning.input_map_error`)."""
    seen = ctx.get("seen", ())
    return with_input_map(error, model, ctx["problem"].u0, [u for u, _ in seen], [y for _, y in seen])


@register_law
@dataclass(frozen=True)
class AutoLaw(Law):
    """Choose the law and gain with the fewest predicted trials among the safe ones (see the module doc).

    Parameters
    ----------
    iterations : int
        K, the learning iterations the forecasts look ahead.
    tolerance : float, optional
        Target max |e| for "trials to tolerance".
    limit : float, optional
        Input limit U; by default the safeguards' input_limit.
    families : tuple of str
        Law families to choose from (:data:`~masilc.tuning.recommendation.DEFAULT_FAMILIES` by default: all
        of :data:`~masilc.tuning.recommendation.FAMILIES` but max-norm).
    validate : bool
        Use the first learning trial as a validation of the model and choose
        again on plants within a large measured error (see the module doc).
    """

    iterations: int = 100
    tolerance: float | None = None
    limit: float | None = None
    families: tuple = DEFAULT_FAMILIES
    validate: bool = True

    name = "auto"
    needs = "lifted"
    linear = False

    def __post_init__(self):
        object.__setattr__(self, "iterations", positive_int(self.iterations, "law 'auto' iterations", minimum=1))
        if self.tolerance is not None:
            object.__setattr__(self, "tolerance", finite_real(self.tolerance, "law 'auto' tolerance", positive=True))
        if self.limit is not None:
            object.__setattr__(self, "limit", finite_real(self.limit, "law 'auto' limit", positive=True))
        fams = tuple(self.families)
        unknown = sorted(set(fams) - set(FAMILIES))
        if unknown or not fams:
            raise MasilcError(f"law 'auto' families: unknown family {unknown[0]!r} (known: {', '.join(FAMILIES)})"
                              if unknown else "law 'auto' families: give at least one")
        object.__setattr__(self, "families", fams)
        if not isinstance(self.validate, bool):
            raise MasilcError(f"law 'auto' validate: expected true or false, got {self.validate!r}")

    def init(self, problem, model, *, safeguards=None) -> AutoState:
        with counting("design"):   # the choice: the run's timings count its CPU seconds (masilc._cputime)
            return self._init(problem, model, safeguards)

    def _init(self, problem, model, safeguards) -> AutoState:
        limit = self.limit if self.limit is not None else (None if safeguards is None else safeguards.input_limit)
        rec = recommend(problem, model, iterations=self.iterations, tolerance=self.tolerance, input_limit=limit,
                        families=self.families)
        law = rec.choice
        if limit is not None and not respects_limit(law):
            law = ConstrainedLaw(base=law, limit=limit)
        context = None
        if self.validate and self.iterations >= 2 and model is not None and model.lifted is not None:
            context = {"problem": problem, "model": model, "safeguards": safeguards, "limit": limit}
        return AutoState(law=law, state=law.init(problem, model, safeguards=safeguards), recommendation=rec,
                         context=context)

    def step(self, state: AutoState, k: int, u, y, xi):
        state = self.observe(state, k, u, y)
        u_next, inner = state.law.step(state.state, k - state.offset, u, y, xi)
        return u_next, dataclasses.replace(state, state=inner)

    def observe(self, state: AutoState, k: int, u, y) -> AutoState:
        """The state after learning trial k ``(M, N)`` was measured, before the chosen law's step from it.

        Trial k >= 1 is a validation of the model (a re-choice when its error
        is large, see the module doc); the trial is kept as the reference of
        the next validation.  :meth:`step` is ``observe`` then the chosen law's
        step at ``k - offset``; a deployed run calls ``observe`` alone where
        every agent's trial is gathered (:mod:`masilc.deploy.auto`).
        """
        ctx = state.context
        # trial k: a validation (until MAX_RECHOICES re-choices are made)
        if ctx is not None and k >= 1 and "y_prev" in ctx and k < self.iterations and not ctx.get("validated"):
            with counting("design"):
                state = self._validated(state, ctx, k, u, y)
            ctx = state.context
        if ctx is not None and k >= 1 and k < self.iterations and ctx.get("watch", True) is not None:
            with counting("design"):   # drift the learning trials show: masilc.tuning.drift_rechoice
                state = self._watched(state, ctx, k, u, y)
            ctx = state.context
        if ctx is not None:
            ctx = {**ctx, "u_prev": np.array(u, dtype=float), "y_prev": np.array(y, dtype=float)}
        return dataclasses.replace(state, context=ctx)

    def _validated(self, state: AutoState, ctx: dict, k: int, u, y) -> AutoState:
        """Trial k against the prediction from trial k − 1; a new choice on the re-centred model when the error
        is large (see the module doc)."""
        model = ctx["model"]
        base = ctx.get("base")
        if base is None:
            base = ctx["base"] = identification_error(model)
        error = validation_error(model, ctx["u_prev"], _drift_corrected(model, ctx, k), u, y, base=base, trial=k)
        G = np.asarray(model.lifted, dtype=float)
        predicted = np.einsum("jts,js->jt", G, np.asarray(u, dtype=float) - ctx["u_prev"])
        floor = max(SNR * np.sqrt(2.0) * (base.noise_std or 0.0), ROUNDING * float(np.abs(ctx["y_prev"]).max()))
        judged = np.sqrt(np.mean(predicted * predicted, axis=1)) > floor
        error = dataclasses.replace(error, validation=np.where(judged, error.validation, 0.0),
                                    validation_sigma=np.where(judged, error.validation_sigma, 0.0),
                                    gain=np.where(judged, error.gain, 1.0),
                                    gain_spread=np.where(judged, error.gain_spread, 0.0),
                                    secant=dataclasses.replace(error.secant,
                                                               residual=error.secant.residual * judged[:, None]))
        # every validation trial is data on the plant's input map (masilc.tuning.input_map_error)
        ctx = {**ctx, "seen": (*ctx.get("seen", ()), (np.array(u, dtype=float), np.array(y, dtype=float)))}
        psi = ctx.get("map")
        if error.large and psi is not None:
            # the choice was made on the model behind the input map ψ: the trial validates that prediction,
            # Ĝ (ψ(u_k) − ψ(u_{k−1})), on a trial the map was not fitted on
            through = validation_error(model, psi(ctx["u_prev"]), _drift_corrected(model, ctx, k), psi(u), y,
                                       base=base, trial=k)
            through = dataclasses.replace(through, validation=np.where(judged, through.validation, 0.0),
                                          input_map=psi, map_misfit=np.where(judged, through.validation, 0.0))
            if not through.large:
                error = through
        if error.large and drifting(model) is None:
            error = _mapped(error, model, ctx)
        note = f"k = {k}: validation: {error.describe()}"
        state = dataclasses.replace(state, context=ctx)
        if state.measured is None or error.relative > state.measured.relative:
            state = dataclasses.replace(state, measured=error)
        rechoices = ctx.get("rechoices", 0)
        first = not ctx.get("on_record", False)   # the model's first validation (k = 1, or after a re-identification)
        if not error.large or rechoices >= MAX_RECHOICES:
            if not first and not error.large:
                return state
            kept = note + ("; choice kept" if not error.large else
                           f"; large, but {MAX_RECHOICES} re-choices are made: choice kept, no further validation")
            ctx = {**ctx, "on_record": True}   # the model's first validation is on record
            if error.large:   # no further validation; the drift watch goes on
                ctx["validated"] = True
            rec = state.recommendation
            return AutoState(law=state.law, state=state.state,
                             recommendation=dataclasses.replace(rec, notes=(*rec.notes, kept),
                                                                model_error=error if first else rec.model_error),
                             context=ctx, offset=state.offset, decisions=(*state.decisions, kept),
                             planned=state.planned, measured=state.measured)
        moved, here, rec, law = self._chosen_again(ctx, k, u, y, model.diagnostics, model_error=error)
        decision = (f"{note}: large; law chosen again from k = {k} on the model re-centred at trial {k}: "
                    f"{law.describe()} instead of {state.law.describe()}")
        rec = dataclasses.replace(rec, notes=(*rec.notes, decision))
        ctx = {**ctx, "rechoices": rechoices + 1, "on_record": True, "map": error.input_map}
        return AutoState(law=law, state=law.init(moved, here, safeguards=ctx["safeguards"]), recommendation=rec,
                         context=ctx, offset=k, decisions=(*state.decisions, decision), planned=(moved, here),
                         measured=state.measured)

    def renewed(self, previous: AutoState, problem, model, *, safeguards=None, start: int, k: int,
                missed=None) -> AutoState:
        """The choice made again on ``model``, identified anew around the input ``problem.u0`` after learning
        trial ``k``; the law steps first from trial ``start`` (the best one, whose input ``problem.u0`` is).

        Chosen for the K − k iterations left, on plants drawn within the model error the run measured when
        that is large (:data:`~masilc.identification.model_error.LARGE`), on the new model alone otherwise
        (see the module doc: why it is carried).  That error is, per agent, the larger of the largest
        validation error (``previous.measured``, ε_j) and the supervisor's prediction miss ``missed``
        ``(trial, μ)``: the largest relative miss of the old model's predictions beyond the noise band
        (:func:`~masilc.running.supervision.measures.agent_miss`, shared as a max over the agents) since the
        last progress, the misses that made the supervisor identify again.  ``previous.decisions`` stay, the
        new choice is one more.  The new model is validated at the next learning trial.
        """
        with counting("design"):
            limit = self.limit if self.limit is not None else (None if safeguards is None else safeguards.input_limit)
            measured = previous.measured
            own = identification_error(model)   # the new model's noise and standard error
            M = own.standard_error.shape[0]
            eps = np.zeros(M) if measured is None or measured.validation is None else np.asarray(measured.validation)
            miss = 0.0 if missed is None or not np.isfinite(missed[1]) else float(missed[1])
            carried = None
            if max(float(np.max(eps, initial=0.0)), miss) > LARGE:
                by_miss = miss > float(np.max(eps, initial=0.0))
                carried = ModelError(noise_std=own.noise_std, standard_error=own.standard_error,
                                     validation=np.maximum(eps, miss),
                                     validation_sigma=None if measured is None else measured.validation_sigma,
                                     validated_at=missed[0] if by_miss else measured.validated_at,
                                     gain=None if by_miss or measured is None else measured.gain,
                                     gain_spread=None if by_miss or measured is None else measured.gain_spread)
                seen = () if previous.context is None else previous.context.get("seen", ())
                if seen and drifting(model) is None:   # the trials so far, as data on the input map
                    carried = _mapped(carried, model, {"problem": problem, "seen": seen})
                why = ("on plants drawn within the model error the run measured: "
                       + (f"the old model's prediction missed by {miss:.3g} of the predicted change at trial "
                          f"{missed[0]}" if by_miss else
                          f"{measured.relative:.3g} of the predicted change at the validation trial "
                          f"{measured.validated_at}") + ", carried to the new model"
                       + ("" if carried.input_map is None else
                          f"; {carried.describe_map()}, fitted again on the new model"))
            else:
                why = "on the new model"
            rec = recommend(problem, model, iterations=max(self.iterations - k, 1), tolerance=self.tolerance,
                            input_limit=limit, families=self.families, model_error=carried)
            law = rec.choice
            if limit is not None and not respects_limit(law):
                law = ConstrainedLaw(base=law, limit=limit)
            decision = (f"k = {k}: identified again around k = {start}'s input: law chosen again {why}: "
                        f"{law.describe()} instead of {previous.law.describe()}")
            rec = dataclasses.replace(rec, notes=(*rec.notes, decision))
            context = None
            if self.validate and self.iterations - k >= 2 and model is not None and model.lifted is not None:
                context = {"problem": problem, "model": model, "safeguards": safeguards, "limit": limit,
                           "seen": () if previous.context is None else previous.context.get("seen", ())}
            return AutoState(law=law, state=law.init(problem, model, safeguards=safeguards), recommendation=rec,
                             context=context, offset=start, decisions=(*previous.decisions, decision),
                             measured=measured)

    def _watched(self, state: AutoState, ctx: dict, k: int, u, y) -> AutoState:
        """Trial k in the drift watch; a new choice for a drifting plant when it shows drift (module doc)."""
        ctx, found = watch_step(ctx, state.recommendation, u, y)
        if found is None:
            return dataclasses.replace(state, context=ctx)
        model = ctx["model"]
        diagnostics = {**(model.diagnostics or {}), "drift": found}
        ctx = {**ctx, "model": dataclasses.replace(model, diagnostics=diagnostics)}   # later validations, re-choices
        moved, here, rec, law = self._chosen_again(ctx, k, u, y, diagnostics)
        decision = drift_decision(k, found, law, state.law)
        rec = dataclasses.replace(rec, notes=(*rec.notes, decision))
        return AutoState(law=law, state=law.init(moved, here, safeguards=ctx["safeguards"]), recommendation=rec,
                         context=ctx, offset=k, decisions=(*state.decisions, decision), planned=(moved, here),
                         measured=state.measured)

    def _chosen_again(self, ctx: dict, k: int, u, y, diagnostics, model_error=None):
        """The law chosen for iterations k..K on the model re-centred at trial k: (problem, model, recommendation, law)."""
        model, problem, limit = ctx["model"], ctx["problem"], ctx["limit"]
        here = RecentredModel(iocp=np.asarray(model.iocp, dtype=float), lifted=np.asarray(model.lifted, dtype=float),
                              base_outputs=np.array(y, dtype=float)[None], base_estimate=np.array(y, dtype=float),
                              delta=np.asarray(model.delta, dtype=float), repeats=int(model.repeats or 1),
                              noise_std=estimated_noise(model), diagnostics=diagnostics)
        moved = ILCProblem(problem.reference, problem.topology, np.array(u, dtype=float))
        rec = recommend(moved, here, iterations=max(self.iterations - k, 1), tolerance=self.tolerance,
                        input_limit=limit, families=self.families, model_error=model_error)
        law = rec.choice
        if limit is not None and not respects_limit(law):
            law = ConstrainedLaw(base=law, limit=limit)
        return moved, here, rec, law

    def agent_state(self, state: AutoState, j: int):
        return (state.law, state.law.agent_state(state.state, j))

    def agent_step(self, agent_state, k: int, u_j, y_j, xi_j):
        law, inner = agent_state
        u_next, inner = law.agent_step(inner, k, u_j, y_j, xi_j)
        return u_next, (law, inner)

    def operator(self, state: AutoState, k: int):
        return state.law.operator(state.state, k)

    def analysis_operator(self, state: AutoState, k: int):
        return state.law.analysis_operator(state.state, k)
