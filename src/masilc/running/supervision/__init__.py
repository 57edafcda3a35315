"""Supervision of a learning law: every step is checked against the trial it produced.

A law trusts its model (or, model-free, its gain).  On a plant that is not
the model (nonlinear agents, a noisy identification, drift, a fault) a
step can make the error worse, and a law left alone can run away.  The
:class:`Supervisor` wraps the ``step`` of *any* law (model-based or
model-free) and, after every learning trial k, compares what was measured

* with the best trial so far: the step from the anchor a (the trial the
  step was taken from) is **worse** when

      m_k > (1 + rise) · m_best + 2 β + floor · m_0,      m_k = max_j max_t |ξ_{j,k}(t)|,

  with ξ_k = P e_k the consensus error of eq. 3.18 that every agent has;
* with what the model predicted (laws with an identified lifted Ĝ_j of
  eq. 3.1): between two trials Δy_j ≈ Ĝ_j Δu_j (eq. 3.1 and 4.2,
  ``e_{k+1} ≈ e_a − Ĝ Δu``), so the prediction **missed** when

      μ_k = max_j  max(0, ‖Δy_j − Ĝ_j Δu_j‖₂ − b_j) / ‖Ĝ_j Δu_j‖₂  >  miss;

  a missed prediction on a trial that is not better than the best (within
  2β + floor · m_0) is a failed step too;
* with the **safety envelope** E = (1 + envelope) · max_j max_t |e_{j,0}(t)|
  on the tracking error e = y_d − y itself (what tolerances and the
  safety target are on; ξ can stay small while an agent's e grows, and
  the trial a step sends is out before it can be judged): a trial with
  max_j max_t |e_{j,k}| > E + 2 z max_j χ̂_j is worse, whatever ξ says.

The envelope is also kept **before** a step is sent, by a trust region on
the predicted tracking error (laws with a lifted Ĝ_j, :mod:`.envelope`):
each agent's step is shortened until its predicted max|e_j| plus a margin
for the model's error stays within E.  A transient the model predicts
within the envelope is sent as the law wants it (packet loss, switching
graphs and initial shifts change what a law learns from, not the
plant's response to Δu); one it predicts beyond is cut before any trial
is spent; one it did not predict is taken back and its model error
narrows the next steps.  When every agent that would move must hold,
the step fails before it is sent (the next action below).
With noise-free trials and a model whose error the margin covers, no
trial passes E; under noise the measured e carries its band (the target
is then E plus the noise band).

The noise bands come from the noise the identification measured
(:mod:`.bands`).

Decisions, in the order of ``actions`` (:class:`Supervision`):

``"halve"``
    a worse trial is taken back: the next input is the best input so far
    plus half the previous step (a line search in the trial domain), at
    most ``max_halvings`` times in a row.  A trial that is not worse but
    delivered less than half the decrease the model promised is kept, and
    while no trial improves on the best the step is halved for the next
    ones (a trust region); a trial that improves, or was predicted, doubles
    the step back, up to the law's own.  When the halvings are used up, the
    best input is first sent once more: a plant that drifted, or a best
    trial that was lucky noise, makes the old best a stale yardstick; if the
    new measurement is worse beyond the band, it becomes the best and the
    line search starts again from it.
``"reidentify"``
    when the line search is exhausted and the model's predictions missed
    since the last progress, or after :data:`MISSES_TO_REIDENTIFY` missed
    predictions in a row that each delivered less than half the decrease the
    model promised (the model stopped describing the plant, e.g. a
    nonlinear one away from where it was identified), when the trials left
    are at least twice what the design costs: the run's own
    identification design is run again around the best input (its trials
    are learning trials of the run, marked in the decisions), and the law
    is rebuilt on the new model with the best input as its base: a
    Newton-type ILC for nonlinear plants.  At most ``max_reidentifications``.
``"conservative"``
    when the line search is exhausted: from the best input, a more
    conservative law takes over: gradient ILC (:class:`~masilc.laws.optimal.GradientLaw`)
    with gain ``conservative_gain`` when the identification kept Ĝ_j,
    otherwise the same law with its step times ``conservative_gain``;
    each further escalation multiplies the gain by ``conservative_gain``.
``"stop"``
    the run stops with reason ``"supervision"`` and says why.

Whatever the actions, a trial whose m_k passes ``stop_ratio · m_0 + 2β``
stops the run at once (reason ``"diverging"``), limit or no limit; an
input that is not finite is never sent (reason ``"non_finite_input"``),
and a step that would pass ``input_limit`` is cut to it, per agent, before
it is sent (no trial spent, :mod:`.input_guard`): the samples at the limit
where the step pushes further are held there, the rest of the step is
scaled to the largest that keeps |u| <= input_limit; the run stops (reason
``"input_limit"``) only when no agent that the law would move can.

Every trial is a learning trial of the campaign (counted in
``learning_trials``), the taken-back ones included; the record
(:meth:`Supervisor.record`) lists the decisions, e.g. ``"k = 17: max|ξ|
1.3 against best 0.2 (k = 15) + band 0.01; back to k = 15's input, step
halved to 0.5"``.  The supervisor's state is a function of the recorded
trials alone, so a campaign resumed from its checkpoint (which replays
them) takes exactly the same decisions.


Modules
-------
:mod:`.settings`
    :class:`Supervision`, the ``[supervision]`` table.
:mod:`.bands`
    the noise bands β, b_j and the identification's standard error.
:mod:`.measures`
    each agent's error measure, prediction miss and model error.
:mod:`.envelope`
    the safety envelope's trust region (:func:`agent_trust`, :class:`~.envelope.TrustRegion`).
:mod:`.line_search`
    halve, step back, grow (:class:`~.line_search.LineSearch`).
:mod:`.escalation`, :mod:`.reidentification`
    a more conservative law; the design run again around the best input.
:mod:`.input_guard`
    no input beyond ``input_limit``: a step cut to the box |u| <= input_limit.
:mod:`.records`
    :class:`Decision`, :class:`TrialPoint` and the reports' lines.
:mod:`.shared`
    :class:`SharedNumbers`: what needs the other agents (the distributed form).
:mod:`.supervisor`
    :class:`Supervisor`, which takes the decisions.
"""

from __future__ import annotations

from masilc.running.supervision.bands import (error_band, noise_std_of, prediction_band, prediction_spread,
                                              standard_error_of)
from masilc.running.supervision.envelope import MODEL_ERROR_MEMORY, MODEL_ERROR_SAFETY, SPREAD, agent_trust
from masilc.running.supervision.measures import agent_error, agent_miss, agent_model_error
from masilc.running.supervision.records import Decision, TrialPoint, decision_lines, summary_text
from masilc.running.supervision.reidentification import MISSES_TO_REIDENTIFY
from masilc.running.supervision.settings import ACTIONS, Supervision, as_supervision
from masilc.running.supervision.shared import SharedNumbers
from masilc.running.supervision.supervisor import Supervisor

__all__ = ["Supervision", "Supervisor", "SharedNumbers", "Decision", "TrialPoint", "ACTIONS", "agent_error", "agent_miss",
           "error_band", "prediction_band", "prediction_spread", "agent_model_error", "agent_trust", "noise_std_of",
           "standard_error_of", "summary_text", "decision_lines", "as_supervision", "MODEL_ERROR_MEMORY",
           "MODEL_ERROR_SAFETY", "SPREAD", "MISSES_TO_REIDENTIFY"]
