"""The supervisor: after every learning trial, the decision on the next input (the package doc says which).

:class:`Supervisor` wraps the ``step`` of any law.  It measures each trial
(:mod:`.measures`, the shared numbers of :mod:`.shared`), judges it
against the best trial, the model's prediction and the safety envelope
with their noise bands (:mod:`.bands`), and takes the next action of
``actions``: the line search (:mod:`.line_search`), a local
re-identification (:mod:`.reidentification`), a more conservative law
(:mod:`.escalation`) or a stop.  Before a step is sent it keeps the input
limit (:mod:`.input_guard`) and the envelope's trust region
(:mod:`.envelope`).  Every decision is a :class:`~.records.Decision`.
"""

from __future__ import annotations

import math

import numpy as np

from masilc._batched import matvec
from masilc.errors import MasilcError
from masilc.problem import ILCProblem
from masilc.running.supervision.bands import noise_std_of, prediction_band, standard_error_of
from masilc.running.supervision.envelope import TrustRegion
from masilc.running.supervision.escalation import ActiveLaw, default_init, hand_over
from masilc.running.supervision.input_guard import input_violation, limited_step
from masilc.running.supervision.line_search import LineSearch
from masilc.running.supervision.measures import agent_error, agent_miss
from masilc.running.supervision.records import Decision, TrialPoint
from masilc.running.supervision.reidentification import MISSES_TO_REIDENTIFY, design_within_envelope, new_session
from masilc.running.supervision.settings import Supervision
from masilc.running.supervision.shared import SharedNumbers

__all__ = ["Supervisor"]


class Supervisor:
    """Watches every learning step of a law (see the package doc, :mod:`masilc.running.supervision`).

    Parameters
    ----------
    settings : Supervision
    problem : ILCProblem
    identification : IdentificationResult or None
    law : Law
        The user's law.
    state : object
        Its state from ``law.init``.
    safeguards : Safeguards
    design : object, optional
        The run's identification design (:mod:`masilc.identification.design`),
        run again around the best input by the ``"reidentify"`` action.
    iterations : int, optional
        K, the run's learning trials: a re-identification is run only when it
        leaves at least as many learning trials as it costs.
    shared : SharedNumbers, optional
        What needs the agents not held (by default: all are held).
    init : callable, optional
        ``init(law, problem, model, safeguards) -> state``: how a law is built
        on the rows held after a re-identification or for a hand-over (by
        default ``law.init``; a deployed agent builds a schedule from the
        run's P, not from its one-agent problem's).

    Attributes
    ----------
    decisions : list of Decision
    rejected, missed : int
        Trials taken back; trials kept whose prediction missed.
    band : float
        β, the noise band of the shared measure m_k.
    trust : TrustRegion
        The held agents' model errors ε_j and margins (the envelope's trust region).
    search : LineSearch
        The factor on the law's step and the halvings in a row.
    """

    def __init__(self, settings: Supervision, problem, identification, law, state, safeguards, design=None,
                 iterations: int | None = None, shared: SharedNumbers | None = None, init=None):
        self.settings = settings
        self.problem = problem
        self.identification = identification
        self.law = law
        self.guard = safeguards
        self.shared = SharedNumbers(problem) if shared is None else shared
        self._init = default_init if init is None else init
        M, N = problem.n_agents, problem.horizon   # the rows held (all M, or one agent's)
        whole = self.shared.n_agents                # the run's M, in the bands' union bounds
        self.noise_std, self.noise_source = noise_std_of(identification, M)
        bands = self.shared.noise_bands(self.noise_std, N, settings.false_alarm)
        # the envelope: z χ̂_j bounds the noise of max_t |e_j| (error_band with P = I), and σ_id the model's entries
        self.trust = TrustRegion(settings.model_error, identification, self.noise_std, whole, N, settings.false_alarm)
        self.band, self.tracking_band = self.shared.max([float(np.max(bands, initial=0.0)),
                                                         float(np.max(self.trust.error_bands, initial=0.0))])
        self.initial_error: float | None = None   # max|e_0|, measured
        self.envelope: float | None = None        # E = (1 + envelope) max|e_0|
        self.shortened = 0                        # steps shortened by the trust region before they were sent
        self.prediction_bands = prediction_band(self.noise_std, N, settings.false_alarm, n_agents=whole)
        self.decisions: list[Decision] = []
        self.search = LineSearch(settings.max_halvings)
        self.rejected = 0
        self.missed = 0
        self.initial: float | None = None
        self.best: TrialPoint | None = None
        self.anchor: TrialPoint | None = None   # the point the step now on the plant was taken from
        self._action = 0                     # index into settings.actions of the next failure action
        self._base_label = f"law {getattr(law, 'name', type(law).__name__)!r}"
        self.active = ActiveLaw(law, state, 1.0, self._base_label)
        self.user_state = state              # the user's law's latest state (what Campaign.law_state shows)
        self._design = design
        self._iterations = iterations
        self._session = None                 # a local re-identification in progress
        self._session_start = 0
        self._failed_around = None           # the best input a re-identification failed around
        self.reidentified = 0                # local re-identifications completed
        self.reidentification_trials = 0
        self._remeasuring = False            # the next trial is the best input again
        self._best_fresh = False             # the best input was measured again since the last progress
        self._missed_since_progress = False
        self._misses_in_row = 0
        self._largest_miss = None            # (k, μ_k): the largest prediction miss since the last progress
        self._applied = None                 # the last (Ĝ, x, Ĝ x) of _apply
        self._measured = None                # (trial, its shared prediction) from measure(), for after_trial()

    @property
    def model_error(self) -> np.ndarray:
        """ε_j ``(R,)``: the trust region's relative model error of each held agent."""
        return self.trust.model_error

    # -- the model's prediction ---------------------------------------------
    def _model_at(self, point: TrialPoint):
        """The lifted Ĝ the step from ``point`` was computed on: a refined one (adaptive law) or the identified one."""
        refiner = getattr(point.state, "refiner", None)   # the state of an adaptive law carries its refined model
        lifted = None if refiner is None else refiner.model.lifted
        return lifted if lifted is not None else self.identification.lifted

    def _prediction(self, u, y):
        """This agent's (or these rows') predicted max|ξ̂| and prediction miss for the step that produced the
        trial ``u``, ``y`` ``(R, N)``, before they are shared; None without a model.

        ξ̂ = P(e_a − Ĝ Δu) needs the neighbours' Ĝ_iΔu_i (:meth:`SharedNumbers.change`, the exchange).
        """
        a = self.anchor
        G = None if a is None else self._model_at(a)
        if G is None:
            return None
        du = u - a.u
        with np.errstate(invalid="ignore", over="ignore"):   # as in _validate, which reuses the product
            dy_hat = self._apply(G, du)
            dy = y - a.y
        misses = [agent_miss(dy_hat[j], dy[j], self.prediction_bands[j]) for j in range(dy.shape[0])]
        xi_hat = a.nominal - self.shared.change(dy_hat)   # ξ̂ = P(e_a − Ĝ Δu) (the third shared number, module doc)
        return [float(np.max(np.abs(xi_hat), initial=0.0)), float(max(misses, default=0.0))]

    def measure(self, k: int, u, y, xi) -> TrialPoint:
        """Trial k as the supervisor judges it (inputs u, outputs y, consensus error ξ, ``(R, N)``): m_k and
        max_j max_t |e_j| shared, and with them, when the decision after it uses them, the predicted max|ξ̂| and
        the miss μ_k: the numbers of the trial that do not depend on each other, in one max-consensus.

        :meth:`after_trial` calls it; a deployed agent calls it first for the stops every agent takes together
        (``tolerance`` and ``error_limit`` on max|e|, :attr:`TrialPoint.error`), and :meth:`after_trial` of the
        same trial then reuses it.
        """
        if self._measured is not None and self._measured[0].k == int(k):
            return self._measured[0]
        u, y = np.array(u, dtype=float), np.array(y, dtype=float)
        e = self.problem.reference[None, :] - y
        nominal = self.shared.nominal(y, xi)   # ξ of the whole trial (eq. 3.12)
        judged = self.best is not None and self._session is None and not self._remeasuring   # decide() follows
        predicted = self._prediction(u, y) if judged else None
        numbers = self.shared.max([max(agent_error(row) for row in nominal),   # max-consensus of the measures,
                                   max(agent_error(row) for row in e)]         # of the agents' max|e_j|
                                  + (predicted or []))                         # and of the prediction's numbers
        point = TrialPoint(int(k), u, y, np.array(xi, dtype=float), numbers[0], nominal, error=numbers[1])
        self._measured = (point, (numbers[2], numbers[3]) if predicted else (None, None))
        return point

    def _apply(self, G, x):
        """Ĝ x ``(R, N)`` (eq. 3.1), keeping the last product: the trial's predicted change serves both the
        prediction's test (:meth:`_prediction`) and the model error (:meth:`_validate`), the step's direction
        both the precheck and the trust region, and the input sent is kept with Ĝ applied to its step
        (:meth:`_sending`: x = u_next − u_point up to rounding), so that the next trial, when it was
        sent as it was computed, needs no product of its own.  A law's step may refine its model in place,
        so :meth:`_step_from` forgets the product after it."""
        last = self._applied
        if last is not None and last[0] is G and np.array_equal(last[1], x):
            return last[2]
        out = matvec(G, x) if isinstance(G, np.ndarray) else G.matvec(x)
        self._applied = (G, np.array(x, dtype=float), out)
        return out

    def _sending(self, G, point: TrialPoint, u_next, dy_hat):
        """``(u_next, None)``: the input sent from ``point``, whose predicted change Ĝ (u_next − u_point) is
        ``dy_hat`` (computed on the step, :meth:`_apply`)."""
        self._applied = (G, u_next - point.u, dy_hat)
        return u_next, None

    def _predictor(self, point: TrialPoint):
        """The lifted Ĝ that predicts the step from ``point`` of the law now in charge."""
        return self._model_at(point) if self.active.law is self.law else self.identification.lifted

    def _validate(self, point: TrialPoint) -> None:
        """Measure each agent's relative model error on the step anchor → ``point`` (the trust region's ε_j).

        It enters ε_j (:meth:`TrustRegion.learn`) once the trial is kept: a trial taken back is the line
        search's (a single faulty trial must not shrink every later step).
        """
        self.trust.forget()
        a = self.anchor
        G = None if a is None else self._predictor(a)
        if G is None:
            return
        du = point.u - a.u
        if not np.any(du):
            return
        with np.errstate(invalid="ignore", over="ignore"):
            dy_hat = self._apply(G, du)
            dy = point.y - a.y
        self.trust.observe(dy_hat, dy, du)

    # -- after each trial --------------------------------------------------
    def after_trial(self, k: int, u, y, xi):
        """Decide after learning trial k (inputs u, outputs y, consensus error ξ, all ``(M, N)``).

        Returns ``(u_next, stop)``: the next input ``(M, N)``, or None with
        ``stop = (reason, detail)``.
        """
        point = self.measure(k, u, y, xi)
        prediction = self._measured[1]
        self._measured = None
        if self.best is None:    # the first learning trial (u0)
            self.initial = point.measure
            self.initial_error = point.error
            self.envelope = (1.0 + self.settings.envelope) * point.error
            return self._step_from(point, kept=True)
        if self._session is not None:   # a perturbation trial of the local re-identification
            return self._reidentifying(point)
        self._validate(point)
        if self._remeasuring:           # the best input sent again
            return self._remeasured(point)
        return self.decide(point, *prediction)

    def decide(self, point: TrialPoint, predicted, miss):
        """The decision after trial ``point`` from the shared numbers: m_k (``point.measure``), μ_k (``miss``)
        and the predicted max|ξ̂| (``predicted``; both None without a lifted model).

        Returns ``(u_next, stop)`` as :meth:`after_trial`, which computes the three numbers centrally and calls it;
        a distributed runtime computes them by max-consensus (module doc) and calls it on every agent alike.
        """
        s, best, m, k = self.settings, self.best, point.measure, point.k
        missed = miss is not None and miss > s.miss
        slack = 2 * self.band + s.floor * self.initial
        beyond = self.envelope is not None and not point.error <= self.envelope + 2 * self.tracking_band
        if (not math.isfinite(m) or m > (1.0 + s.rise) * best.measure + slack
                or (missed and m > best.measure + slack) or beyond):
            self.rejected += 1
            what = f"k = {k}: max|ξ| {m:.3g} against best {best.measure:.3g} (k = {best.k}) + band {2 * self.band:.3g}"
            if predicted is not None:
                what += f", {predicted:.3g} predicted" + (f" (miss {miss:.3g})" if missed else "")
            if beyond:
                what += (f"; max|e| {point.error:.3g} beyond the envelope {self.envelope:.3g} "
                         f"({1 + s.envelope:g} × the initial {self.initial_error:.3g}) + band {2 * self.tracking_band:.3g}")
            limit = s.stop_ratio * self.initial + 2 * self.band
            searching = "halve" in s.actions and not self.search.exhausted
            if not math.isfinite(m) or (m > limit and not searching):
                text = (f"{what}: past {s.stop_ratio:g} × the initial {self.initial:.3g} plus twice the noise band "
                        f"after the line search; stopped, the best input is k = {best.k}'s")
                self._note(k, "stop", m, predicted, miss, text)
                return None, ("diverging", text)
            return self._fail(k, m, what, predicted, miss)
        self.trust.learn()   # the trial is kept
        progress = m <= best.measure
        if progress:   # the line search and the escalation start afresh
            self.search.progress()
            self._action = 0
            self._missed_since_progress = False
            self._largest_miss = None
            self._best_fresh = False
        # the model over-promised: the prediction missed and less than half the predicted decrease came
        anchor = self.anchor.measure
        promised = missed and (anchor - m) < 0.5 * (anchor - predicted)
        if missed:
            self.missed += 1
            self._miss_seen(k, miss)
        if promised:
            self._missed_since_progress = True
            self._misses_in_row += 1
            before = self.search.scale
            if "halve" in s.actions and not progress:   # a trust region: smaller steps while nothing improves
                self.search.narrow()
            what = f"k = {k}: max|ξ| {m:.3g} against {predicted:.3g} predicted (miss {miss:.3g} > {s.miss:g})"
            if (self._misses_in_row >= MISSES_TO_REIDENTIFY and "reidentify" in s.actions
                    and self._can_reidentify(k)):
                self._step_from(point, kept=True, precheck=False)   # the trial is kept: it may be the best
                return self._start_reidentification(k, m, what + f", {self._misses_in_row} in a row; trial kept",
                                                    predicted, miss)
            if self.search.scale != before or self._misses_in_row == 1:
                self._note(k, "miss", m, predicted, miss, f"{what}; trial kept, step scale {self.search.scale:.3g}")
        else:
            self._misses_in_row = 0
            self.search.grow()
        return self._step_from(point, kept=True)

    def _fail(self, k: int, measured: float, what: str, predicted, miss, *, sent: bool = True):
        """A failed step (a worse trial, or one the model predicts worse): the next action, from the best point."""
        s = self.settings
        action_name = "reject" if sent else "predicted"
        if miss is not None and miss > s.miss:
            self._missed_since_progress = True
            self._miss_seen(k, miss)
        while self._action < len(s.actions):
            action = s.actions[self._action]
            if action == "halve" and not self.search.exhausted:
                self.search.halve()
                self._note(k, action_name, measured, predicted, miss,
                           f"{what}; back to k = {self.best.k}'s input, step halved to {self.search.scale:.3g}")
                return self._step_from(self.best, kept=False)
            if action == "halve" and sent and not self._best_fresh:
                # before anything costlier: is the best trial still what it was (drift, or a lucky noisy trial)?
                self._remeasuring = True
                self._note(k, "remeasure", measured, predicted, miss,
                           f"{what}; line search exhausted: k = {self.best.k}'s input sent again, to measure it anew")
                return self.best.u.copy(), None
            if action == "reidentify" and self._can_reidentify(k):
                self._action += 1
                return self._start_reidentification(k, measured, what, predicted, miss)
            if action == "conservative" and self.active.escalations < s.max_escalations:
                self.active, recompute = hand_over(
                    self.active, s.conservative_gain, self.identification, self.best,
                    lambda law: self._init(law, self.problem, self.identification, self.guard),
                    lambda failed: self.shared.max([float(failed)])[0], self._base_label)
                self.search.restart()
                self._note(k, "escalate", measured, predicted, miss,
                           f"{what}; back to k = {self.best.k}'s input, {self.active.label} takes over")
                if "halve" in s.actions:
                    self._action = s.actions.index("halve")
                return self._step_from(self.best, kept=False, recompute=recompute)
            if action == "stop":
                text = f"{what}; line search and escalations exhausted: stopped, the best input is k = {self.best.k}'s"
                self._note(k, "stop", measured, predicted, miss, text)
                return None, ("supervision", text)
            self._action += 1
        # no "stop" in the order: keep stepping from the best input at the smallest step, the trial decides
        self._note(k, action_name, measured, predicted, miss,
                   f"{what}; back to k = {self.best.k}'s input at step {self.search.scale:.3g}")
        return self._step_from(self.best, kept=False, precheck=False)

    def _remeasured(self, point: TrialPoint):
        """The best input measured again: that trial is the new best, and the search starts afresh if it aged."""
        s = self.settings
        self._remeasuring = False
        self._best_fresh = True
        self.trust.learn()
        old = self.best
        aged = point.measure > (1.0 + s.rise) * old.measure + 2 * self.band + s.floor * self.initial
        self.best = point
        if aged:   # the plant moved (or the old measurement was lucky): the rejections judged against a stale best
            self._action = 0
            self.search.restart()
            self._best_fresh = False
        self._note(point.k, "remeasured", point.measure, None, None,
                   f"k = {point.k}: k = {old.k}'s input measured again: max|ξ| {point.measure:.3g} (was {old.measure:.3g})"
                   + ("; it aged: the line search starts again from here" if aged else "; confirmed"))
        return self._step_from(point, kept=True)

    # -- local re-identification ------------------------------------------
    def _can_reidentify(self, k: int) -> bool:
        design = self._design
        if (design is None or getattr(design, "method", "none") == "none" or not self._missed_since_progress
                or self.reidentified >= self.settings.max_reidentifications):
            return False
        if self._failed_around is not None and np.array_equal(self._failed_around, self.best.u):
            return False   # the design failed around this very input: run again there, it spends its trials again
        if self._iterations is not None and 2 * design.n_trials(self.problem.horizon) > self._iterations - k:
            return False   # it would leave fewer learning trials than it costs
        return input_violation(self.guard, self.shared, self._new_session().envelope()) is None

    def _new_session(self):
        design = design_within_envelope(self._design, self.identification.lifted, self.best, self.problem.reference,
                                        self.envelope, self.trust, self.shared)
        return new_session(design, self.best.u)

    def _start_reidentification(self, k, measured, what, predicted, miss):
        """Run the design again around the best input; its trials come one by one."""
        self._session = self._new_session()
        self._session_start = k + 1
        n = self._design.n_trials(self.problem.horizon)
        self._note(k, "reidentify", measured, predicted, miss,
                   f"{what}; the model stopped predicting: identification ({self._design.method}, up to {n} trials) "
                   f"around k = {self.best.k}'s input, from k = {k + 1}")
        return self._session.pending()[0].copy(), None

    def _reidentifying(self, point: TrialPoint):
        """Record one perturbation trial; at the end rebuild the law on the new model around the best input."""
        self.reidentification_trials += 1
        failure = None
        try:   # a design that estimates as its trials come (method auto) refuses its model at the trial that ends it
            self._session.record(point.y[None])
        except MasilcError as exc:
            failure = str(exc)
        if failure is None and not self._session.done:
            return self._session.pending()[0].copy(), None
        session, self._session = self._session, None
        first = self._session_start
        try:
            if failure is not None:
                raise MasilcError(failure)
            model = session.result()
            problem = ILCProblem(self.problem.reference, self.problem.topology, self.best.u)
            state = self._rebuilt(problem, model, point.k)
        except MasilcError as exc:
            failure = str(exc)
        if self.shared.max([float(failure is not None)])[0]:   # one agent's failure is everyone's
            what = (f"k = {first}..{point.k}: the identification around k = {self.best.k}'s input failed "
                    f"({failure or 'at another agent'})")
            self._missed_since_progress = False       # next time, not again
            self._failed_around = self.best.u.copy()  # nor around this input (the best remeasured keeps it)
            return self._fail(point.k, point.measure, what, None, None)
        self.reidentified += 1
        self.identification = model
        self.trust.standard_error = standard_error_of(model, self.noise_std, self.problem.horizon)
        # the new model is not validated yet: at least ε_0, the largest miss of the old model's predictions that
        # made it identify again, and what the plant showed of its departure from a linear model so far (a
        # nonlinear plant's new linearisation is no better known until a trial says so)
        missed = 0.0 if self._largest_miss is None or not math.isfinite(self._largest_miss[1]) else self._largest_miss[1]
        self.trust.unvalidated(max(self.settings.model_error, missed))
        self.active = ActiveLaw(self.law, state, 1.0, self._base_label + f" on the model identified at k = {first}")
        self.search.restart()
        self._missed_since_progress = False
        self._misses_in_row = 0
        self._largest_miss = None
        self._note(point.k, "reidentified", point.measure, None, None,
                   f"k = {first}..{point.k}: identified around k = {self.best.k}'s input "
                   f"({point.k - first + 1} trials); the law steps from there on the new model")
        return self._step_from(self.best, kept=False, recompute=True)

    def _rebuilt(self, problem, model, k: int):
        """The user's law on the model identified around the best input after trial ``k``.

        A law that chooses itself (``renewed``, the law auto) chooses again and keeps its record and the model
        error it measured; any other is built anew (``init``)."""
        renew = getattr(self.law, "renewed", None)
        if renew is not None and self._init is default_init:
            return renew(self.user_state, problem, model, safeguards=self.guard, start=self.best.k, k=k,
                         missed=self._largest_miss)
        return self._init(self.law, problem, model, self.guard)

    def _miss_seen(self, k: int, miss: float) -> None:
        """Keep the largest prediction miss μ_k since the last progress (what a re-identification is made on)."""
        if self._largest_miss is None or miss > self._largest_miss[1]:
            self._largest_miss = (int(k), float(miss))

    # -- before each trial -------------------------------------------------
    def _step_from(self, point: TrialPoint, *, kept: bool, recompute: bool = False, precheck: bool = True):
        """The next input from ``point``: the law's step from it (computed once per point and law) times the
        scale; checked before it is sent.

        The checks' shared numbers about the step do not depend on each other, so they travel in one
        max-consensus: the step's bits ("not finite", "cut to the input limit", "moves",
        :meth:`LimitedStep.flags <.input_guard.LimitedStep.flags>`) and the model's view of the step at the
        line search's scale (:meth:`_step_numbers`: the precheck's predicted max|ξ̂| and the trust region's two
        bits).  A step the precheck halves is a new one, whose numbers are shared anew.
        """
        act = self.active
        if kept or recompute:
            u_next, state = act.law.step(act.state, point.k, point.u, point.y, point.xi)
            self._applied = None
            with np.errstate(invalid="ignore", over="ignore"):
                point.du = act.factor * (np.asarray(u_next, dtype=float) - point.u)
            point.state = state
            if act.law is self.law:
                self.user_state = state
        if kept and (self.best is None or point.measure <= self.best.measure):
            self.best = point
        self.anchor = point
        act.state = point.state
        bad = ~np.isfinite(point.du)
        limited = limited_step(point.u, np.where(bad, 0.0, point.du), self.search.scale, self.guard.input_limit)
        checking = precheck and self.settings.precheck and "halve" in self.settings.actions
        values, trust = self._step_numbers(point, limited, self.search.scale, prechecking=checking)
        shared = self.shared.max(limited.flags(bool(bad.any())) + values)   # one max-consensus per step
        non_finite, cut, moves = shared[:3]
        known = (shared[3:], trust)
        if non_finite:
            where = np.argwhere(bad)
            at = (f"at agent {self.shared.rows[where[0][0]] + 1}, t = {where[0][1]}" if where.size
                  else "at another agent")
            text = f"k = {point.k}: the update gave a non-finite input {at}; not sent"
            self._note(point.k, "stop", point.measure, None, None, text)
            return None, ("non_finite_input", text)
        if cut and not moves:
            limit = self.guard.input_limit
            detail = (f"every agent's input sits at input_limit {limit:g} where its law pushes it: "
                      f"no positive step keeps |u| <= {limit:g}")
            self._note(point.k, "stop", point.measure, None, None, f"k = {point.k}: {detail}; not sent")
            return None, ("input_limit", detail)
        if cut:
            self._note_limited(point, limited)
        if checking:
            return self._precheck(point, limited, moves, known)
        return self._trust(point, limited, moves, may_fail=precheck, known=known)

    def _step_numbers(self, point: TrialPoint, limited, scale: float, *, prechecking: bool):
        """The held rows' numbers about ``limited``'s step at ``scale`` before they are shared: ``(values, trust)``.

        ``values`` (with a lifted Ĝ): the precheck's predicted max|ξ̂| (when ``prechecking``; it needs the
        in-neighbours' Ĝ_iΔu_i, :meth:`SharedNumbers.change`), then, with the envelope, the trust region's bits
        "a step is shortened" and "a row that moves still may" (:meth:`_trust`); ``trust`` the rows' factors and
        predicted max|e| ``(R,)`` each and the step's Ĝ Δu ``(R, N)``, or None.  The step changes agent j's output by s_j · scale · Ĝ_j d_j
        (d the step's direction; agents' outputs do not couple, eq. 2.1): Ĝ is applied once per step.
        """
        G = self._predictor(point)
        if G is None:
            return [], None
        dy_hat = (limited.factors * scale)[:, None] * self._apply(G, limited.direction)   # Ĝ_j Δu_j
        values = []
        if prechecking:   # ξ̂ = ξ_point − P Ĝ Δu (eq. 3.1, 3.18)
            values.append(float(np.max(np.abs(point.nominal - self.shared.change(dy_hat)), initial=0.0)))
        if self.envelope is None:
            return values, None
        du = limited.step(scale)
        e = self.problem.reference[None, :] - point.y
        factors, full = self.trust.steps(e, dy_hat, du, self.envelope)
        moving = np.any(du != 0, axis=1)
        values += [float(np.any(factors != 1.0)), float(np.any(factors[moving] > 0))]
        return values, (factors, full, dy_hat)

    def _note_limited(self, point: TrialPoint, limited) -> None:
        """The decision "input": the rows held whose step was cut to the limit (:mod:`.input_guard`)."""
        limit = self.guard.input_limit
        rows = np.flatnonzero(limited.held.any(axis=1) | ((limited.factors < 1.0) & np.any(limited.direction, axis=1)))
        parts = []
        for i in rows[:8]:
            n = int(limited.held[i].sum())
            parts.append(f"agent {self.shared.rows[i] + 1} × {limited.factors[i]:.2g}"
                         + (f" with {n} sample(s) held at ±{limit:g}" if n else ""))
        self._note(point.k, "input", point.measure, None, None,
                   f"k = {point.k}: step scaled to keep |u| <= {limit:g}"
                   + (f": {', '.join(parts)}{' ...' if rows.size > 8 else ''}" if parts else " (at another agent)"))

    def _trust(self, point: TrialPoint, limited, moves: bool, *, may_fail: bool = True, known=None):
        """The trust region on the predicted tracking error: shorten each agent's step Δu (``limited``'s at the
        line search's scale, :class:`~.input_guard.LimitedStep`) before it is sent; returns ``(u_next, stop)``.
        ``moves`` is the step's shared bit: whether any agent moves; ``known`` the step's shared numbers and the
        rows' trust (:meth:`_step_numbers`) when they were shared with it already.

        Agent j's step is scaled by s_j (:meth:`TrustRegion.steps`) so that its predicted
        max|e_j| (e_{point,j} − s Ĝ_jΔu_j, eq. 3.1) plus the margin s (ε_j max|Ĝ_jΔu_j| +
        z · spread) stays within the envelope E.  When every agent that moves would have to
        hold, the step fails before it is sent (the next action of ``actions``), unless
        ``may_fail`` is False (the last resort of :meth:`_fail`: the held input is sent).
        The input sent is u + s_j Δu_j with s_j in [0, 1]: within the input limit, as u + Δu is
        (:mod:`.input_guard`).
        """
        G = self._predictor(point)
        du = limited.step(self.search.scale)
        candidate = point.u + du
        if G is None or self.envelope is None or not moves:
            return candidate, None
        if known is None:
            values, trust = self._step_numbers(point, limited, self.search.scale, prechecking=False)
            cuts, any_moves = self.shared.max(values)
        else:
            (cuts, any_moves), trust = known[0][-2:], known[1]
        factors, full, dy_hat = trust
        if not cuts:
            return self._sending(G, point, candidate, dy_hat)
        j = int(np.argmax(full))
        what = (f"k = {point.k}: the model predicts max|e| up to {full[j]:.3g} for the step (agent {self.shared.rows[j] + 1}, "
                f"model error {self.model_error[j]:.2g} of the predicted change included) against the envelope "
                f"{self.envelope:.3g}")
        if may_fail and not any_moves:
            return self._fail(point.k, point.measure, what + ": every agent would hold its input", full[j], None,
                              sent=False)
        self.shortened += 1
        cut = np.flatnonzero(factors < 1.0)
        self._note(point.k, "trust", point.measure, float(full[j]), None,
                   f"{what}; step of agent(s) {', '.join(str(self.shared.rows[i] + 1) for i in cut[:8])}{' ...' if cut.size > 8 else ''} "
                   f"scaled to {', '.join(f'{factors[i]:.2g}' for i in cut[:8])} before it was sent")
        return self._sending(G, point, point.u + factors[:, None] * du, factors[:, None] * dy_hat)

    def _precheck(self, point: TrialPoint, limited, moves: bool, known=None):
        """Halve the step before it is sent while the model predicts it worse than the best trial.

        ξ̂ = ξ_point − P Ĝ (u − u_point) (eq. 3.1, 3.18): no trial is spent.  When
        the line search's halvings are used up and the model still predicts a
        worse trial, the next action is taken without sending it.  Every shorter step is
        ``limited``'s (:class:`~.input_guard.LimitedStep`) at the smaller scale: within the input limit.
        Each step's predicted max|ξ̂| is shared with its trust region's bits (:meth:`_step_numbers`);
        ``known``: those of the step at the line search's scale, when shared already.
        """
        G = self._predictor(point)
        if G is None:
            return self._trust(point, limited, moves)
        s = self.settings
        bound = (1.0 + s.rise) * self.best.measure + 2 * self.band + s.floor * self.initial
        shared = {"known": known}

        def predicted(scale):
            values, trust = self._step_numbers(point, limited, scale, prechecking=True)
            shared["known"] = (self.shared.max(values), trust)
            return shared["known"][0][0]

        first = predicted(self.search.scale) if known is None else known[0][0]
        _, m_hat, halved = self.search.halve_while(lambda m: m > bound, self.search.scale, first,
                                                   lambda scale: scale, predicted)
        what = (f"k = {point.k}: the model predicts max|ξ| {first:.3g} for the step against best "
                f"{self.best.measure:.3g} (k = {self.best.k})")
        if m_hat > bound:
            return self._fail(point.k, point.measure, what + f", still {m_hat:.3g} at step {self.search.scale:.3g}",
                              first, None, sent=False)
        if halved:
            self._note(point.k, "predicted", point.measure, first, None,
                       f"{what}; step halved {halved} time(s) to {self.search.scale:.3g} before it was sent "
                       f"({m_hat:.3g} predicted)")
        return self._trust(point, limited, moves, known=shared["known"])

    def _note(self, k, action, measured, predicted, miss, text) -> None:
        best = self.best
        self.decisions.append(Decision(k=int(k), action=action, measured=float(measured),
                                       best=float(best.measure) if best else float(measured),
                                       best_k=int(best.k) if best else int(k), band=self.band, scale=self.search.scale,
                                       predicted=predicted, miss=miss, text=text))

    # -- what the history keeps -------------------------------------------
    def record(self) -> dict:
        """JSON-able: settings, bands, counts, best trial and the decisions."""
        return {"enabled": True, "settings": self.settings.to_dict(), "band": self.band,
                "noise_std": self.noise_std.tolist(), "noise_source": self.noise_source,
                "model_prediction": self.identification.lifted is not None, "rejected_trials": self.rejected,
                "missed_predictions": self.missed,
                "best_iteration": None if self.best is None else self.best.k,
                "best_error": None if self.best is None else self.best.measure,
                "law_now": None if self.active is None else self.active.label,
                "reidentifications": self.reidentified, "reidentification_trials": self.reidentification_trials,
                "initial_error": self.initial_error, "envelope": self.envelope, "shortened_steps": self.shortened,
                "model_error": [float(x) for x in self.model_error],
                "decisions": [d.to_dict() for d in self.decisions]}
