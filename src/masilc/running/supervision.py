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
the predicted tracking error (laws with a lifted Ĝ_j): from the anchor
trial's measured e_{a,j}, the step s_j Δu_j of agent j gives (eq. 3.1)

    ê_j(s_j) = e_{a,j} − s_j Ĝ_j Δu_j,

and the true e_j differs from it by (G_j − Ĝ_j) s_j Δu_j.  Its margin is
s_j σ_j(t) + ε_j max_t |Ĝ_jΔu_j| max(s_j, r_j s_j²), with σ_j(t)
(:func:`prediction_spread`) the spread the identification's standard
error √(2/Q)·χ̂_j/δ (Theorem 3) leaves in Ĝ_jΔu_j(t), and ε_j the
relative model error beyond it: ``model_error`` (ε_0) until a trial has
measured it, then from each kept trial's residual Δy_j − Ĝ_jΔu_j beyond
the noise of two trials (:func:`agent_model_error`): 2 ε_obs at the
first, then ε_j ← max(2 ε_obs, 0.7 ε_j).  ε_j holds up to the amplitude
A_j it was measured at (the largest max_t |Δu_j| of the trials that
measured it; δ_j for ε_0) and grows in proportion beyond it,
r_j = max_t |Δu_j| / A_j: a nonlinear
plant departs from its linearisation at second order in the step, so a
model confirmed on small steps is not trusted on a large one.  Each
agent's step is scaled by the largest s_j in [0, 1] with
max_t(|ê_j(s_j)(t)| + margin) <= the aim
(:func:`agent_trust`): E less the typical largest noise of a measured
e_j (q χ̂_j, q = sqrt(2 ln 2MN)), or the agent's measured max|e_{a,j}|
where that is higher, never above E.  A transient the model predicts
within the envelope is sent as the law wants it (packet loss, switching
graphs and initial shifts change what a law learns from, not the
plant's response to Δu); one it predicts beyond is cut before any trial
is spent; one it did not predict is taken back and its model error
narrows the next steps.  When every agent that would move must hold,
the step fails before it is sent (the next action below).  A local
re-identification's perturbations are scaled down (δ by powers of 2, at
most 1/64) until the model predicts each of them within the envelope.
With noise-free trials and a model whose error the margin covers, no
trial passes E; under noise the measured e carries its band (the target
is then E plus the noise band).

The noise bands come from the noise the identification measured
(χ̂_j of :mod:`masilc.identification.diagnostics`, or the residual noise of
a least-squares design; 0 when the trials could not show any):

* β = z · max_j χ̂_{ξ,j}, with χ̂_{ξ,j}² = Σ_i P_ji² χ̂_i² the variance of
  ξ_j(t) and z = sqrt(2 ln(2MN/α)): by the union (max-of-Gaussians) bound
  P(max over the MN samples of |noise| > zχ) <= α, so a measured m_k lies
  within β of its noise-free value with probability >= 1 − α, and two
  measurements within 2β;
* b_j = χ̂_j · sqrt(2 · q), q = N + 2 sqrt(N x) + 2x, x = ln(M/α): the
  2-norm of the noise of a difference of two trials (variance 2χ̂_j² per
  sample) stays below b_j with probability >= 1 − α/M per agent (the
  Laurent–Massart bound on a χ²_N quantile).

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
and one beyond ``input_limit`` is pulled back toward the best input by
halving the step before it is sent (no trial spent; reason
``"input_limit"`` if ``max_halvings`` halvings do not suffice).

Every trial is a learning trial of the campaign (counted in
``learning_trials``), the taken-back ones included; the record
(:meth:`Supervisor.record`) lists the decisions, e.g. ``"k = 17: max|ξ|
1.3 against best 0.2 (k = 15) + band 0.01; back to k = 15's input, step
halved to 0.5"``.  The supervisor's state is a function of the recorded
trials alone, so a campaign resumed from its checkpoint (which replays
them) takes exactly the same decisions.

Distributed form
----------------
Per agent j, from its own data only:

* its error measure ``agent_error(ξ_j) = max_t |ξ_j(t)|``;
* its prediction miss ``agent_miss(Ĝ_j, Δu_j, Δy_j, b_j)`` (its own Ĝ_j,
  u_j and y_j);
* its bands (:func:`error_band`, :func:`prediction_band`: its χ̂_j, its row
  of P and its neighbours' χ̂_i, known once after identification).

The measure is taken on the nominal ξ_j = Σ_i P_ji e_i of the trial (eq.
3.12), from the neighbours' outputs of *this* trial: over a lossy network
(:mod:`masilc.system.network`) the law may learn from what arrived, but a
lost or held output would make the measure lie (a missing leader link
makes ξ_j look small), so the neighbours' outputs are resent before the
decision, which is taken between trials.

Shared along the graph, per trial: **three numbers** (four with a lifted model), the max-consensus of
the error measures (m_k), of the agents' measured max_t |e_j(t)| (the
envelope's post-trial check) and of the misses (μ_k), which reach every
agent within the graph's diameter of message rounds; once after
identification, the max-consensus of the ξ bands (β) and of the noise
levels χ̂_j (the envelope's band); once after the first learning trial,
E, from the max-consensus of that trial's max|e_j|.  Agent j forms
e_j = y_d − y_j, so the envelope needs y_d at every agent: N numbers,
once, before learning, for each agent that is not pinned.  A deployment
that keeps y_d at the pinned agents alone (the paper's setting, and
``masilc agent``'s) cannot keep the envelope at the others: there the
post-trial check and the trust region can act on the pinned agents' e_j only
and the guarantee elsewhere is the one on ξ.  With the same numbers every
agent takes the same decision (:meth:`Supervisor.decide`), and applies it
to its own row: the best input u_{best,j}, the step Δu_j and the scale
are per agent.  Three numbers with a lifted model: the test of a kept
trial that improved less than half of what the model promised, and the
``precheck``, use the predicted max|ξ̂|, ξ̂_j = ξ_{a,j} − Σ_i P_ji Ĝ_i Δu_i:
for it each agent sends its predicted output change Ĝ_j Δu_j to the
neighbours that receive its output (N numbers, the size of the output it
sends anyway), and a third max-consensus gives max_j max_t |ξ̂_j|; a
model-free law needs neither.  A local re-identification needs no extra
message: every agent starts it on the same shared numbers and runs the
design's perturbations on its own input; the scale of its δ is the
min-consensus of the agents' factors (one number, once per
re-identification).

The trust region is local: agent j's ê_j, margin and s_j need only its
own e_{a,j}, Ĝ_j, Δu_j, χ̂_j and ε_j (agents' outputs do not couple,
eq. 2.1), and E.  One bit per trial is shared before sending: whether any
agent moves (an OR by max-consensus); when none does, every agent takes
the same failure action.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from masilc._batched import matvec
from masilc._validation import finite_real, positive_int
from masilc.errors import MasilcError
from masilc.laws.base import make_law
from masilc.problem import ILCProblem
from masilc.system.consensus import apply_P, topology_consensus

__all__ = ["Supervision", "Supervisor", "SharedNumbers", "Decision", "TrialPoint", "ACTIONS", "agent_error", "agent_miss", "error_band",
           "prediction_band", "prediction_spread", "agent_model_error", "agent_trust", "noise_std_of",
           "standard_error_of", "summary_text", "decision_lines"]

#: Each trial that shows no larger model error keeps this fraction of the model error measured before it.
MODEL_ERROR_MEMORY = 0.7
#: The measured model error is taken this many times over in the trust region's margin.
MODEL_ERROR_SAFETY = 2.0
#: Standard deviations of the identification's error (Ĝ_j − G_j)Δu_j in the trust region's margin.
SPREAD = 1.0


#: Missed predictions in a row (on kept trials) after which the model is identified again.
MISSES_TO_REIDENTIFY = 3

#: What the supervisor may do when a step fails, in a user-chosen order.
ACTIONS = ("halve", "reidentify", "conservative", "stop")


@dataclass(frozen=True)
class Supervision:
    """Settings of the supervisor (the ``[supervision]`` table of a scenario).

    Parameters
    ----------
    enabled : bool
        False runs the law as it is, unwatched (the paper's method as printed).
    rise : float
        >= 0: a trial is worse when m_k > (1 + rise) m_best + 2β + floor · m_0.
    floor : float
        >= 0: changes of max|ξ| below floor × its initial value are not judged
        (a resolution: the laws' own transients near convergence are left alone).
    miss : float
        > 0: the prediction missed when μ_k > miss (relative to ‖Ĝ_j Δu_j‖).
    false_alarm : float
        α in (0, 0.5): the probability that noise alone crosses a band.
    max_halvings : int
        >= 0: step halvings in a row before the next action.
    actions : tuple of str
        The order of :data:`ACTIONS` to take when a step fails; the line
        search is ``"halve"``.  Without ``"stop"`` the last action repeats.
    stop_ratio : float
        > 1: stop once m_k > stop_ratio · m_0 + 2β.
    conservative_gain : float
        In (0, 1): the gain of the conservative law, and its factor per escalation.
    max_escalations : int
        >= 0: conservative hand-overs at most (each at a smaller gain).
    max_reidentifications : int
        >= 0: local re-identifications at most.
    precheck : bool
        With an identified Ĝ: halve a step before it is sent while the model
        predicts it worse than the best trial (no trial spent).
    envelope : float
        >= 0: the safety envelope E = (1 + envelope) · max|e_0|, on the
        tracking error e of the first learning trial.  With an identified Ĝ,
        each agent's step is shortened before it is sent until the model's
        predicted max|e_j| plus the model error measured so far stays within
        E (a trust region, no trial spent); a trial measured beyond E plus
        twice the noise band is taken back.
    model_error : float
        >= 0: ε_0, the relative error of the model's predicted output change
        assumed for an agent until a trial has measured it (the trust
        region's start).

    Examples
    --------
    >>> Supervision().enabled, Supervision.off().enabled
    (True, False)
    >>> Supervision.from_dict({"max_halvings": 3}).max_halvings
    3
    """

    enabled: bool = True
    rise: float = 0.5
    floor: float = 1e-3
    miss: float = 0.5
    false_alarm: float = 1e-3
    max_halvings: int = 5
    actions: tuple = ("halve", "reidentify", "conservative", "stop")
    stop_ratio: float = 10.0
    conservative_gain: float = 0.5
    max_escalations: int = 3
    max_reidentifications: int = 3
    precheck: bool = True
    envelope: float = 0.05
    model_error: float = 0.25

    def __post_init__(self):
        for key in ("enabled", "precheck"):
            value = getattr(self, key)
            if not isinstance(value, (bool, np.bool_)):
                raise MasilcError(f"supervision {key}: expected true or false, got {value!r}")
            object.__setattr__(self, key, bool(value))
        object.__setattr__(self, "rise", finite_real(self.rise, "supervision rise", nonnegative=True))
        object.__setattr__(self, "floor", finite_real(self.floor, "supervision floor", nonnegative=True))
        object.__setattr__(self, "envelope", finite_real(self.envelope, "supervision envelope", nonnegative=True))
        object.__setattr__(self, "model_error", finite_real(self.model_error, "supervision model_error",
                                                            nonnegative=True))
        object.__setattr__(self, "miss", finite_real(self.miss, "supervision miss", positive=True))
        alpha = finite_real(self.false_alarm, "supervision false_alarm", positive=True)
        if not alpha < 0.5:
            raise MasilcError(f"supervision false_alarm: must be in (0, 0.5), got {alpha:g}")
        object.__setattr__(self, "false_alarm", alpha)
        object.__setattr__(self, "max_halvings", positive_int(self.max_halvings, "supervision max_halvings",
                                                              minimum=0, maximum=60))
        actions = self.actions
        if isinstance(actions, str) or not isinstance(actions, (list, tuple)) or not actions:
            raise MasilcError(f"supervision actions: expected a non-empty list of {', '.join(ACTIONS)}, "
                              f"got {actions!r}")
        for a in actions:
            if a not in ACTIONS:
                raise MasilcError(f"supervision actions: unknown action {a!r} (expected {', '.join(ACTIONS)})")
        if len(set(actions)) != len(actions):
            raise MasilcError(f"supervision actions: each action at most once, got {list(actions)}")
        object.__setattr__(self, "actions", tuple(actions))
        object.__setattr__(self, "max_escalations", positive_int(self.max_escalations, "supervision max_escalations",
                                                                 minimum=0, maximum=60))
        object.__setattr__(self, "max_reidentifications", positive_int(
            self.max_reidentifications, "supervision max_reidentifications", minimum=0, maximum=1000))
        ratio = finite_real(self.stop_ratio, "supervision stop_ratio", positive=True)
        if not ratio > 1:
            raise MasilcError(f"supervision stop_ratio: must be > 1, got {ratio:g}")
        object.__setattr__(self, "stop_ratio", ratio)
        gain = finite_real(self.conservative_gain, "supervision conservative_gain", positive=True)
        if not gain < 1:
            raise MasilcError(f"supervision conservative_gain: must be in (0, 1), got {gain:g}")
        object.__setattr__(self, "conservative_gain", gain)

    @classmethod
    def off(cls) -> "Supervision":
        """Supervision disabled."""
        return cls(enabled=False)

    def to_dict(self) -> dict:
        return {"enabled": self.enabled, "rise": self.rise, "floor": self.floor, "miss": self.miss, "false_alarm": self.false_alarm,
                "max_halvings": self.max_halvings, "actions": list(self.actions), "stop_ratio": self.stop_ratio,
                "conservative_gain": self.conservative_gain, "max_escalations": self.max_escalations,
                "max_reidentifications": self.max_reidentifications,
                "precheck": self.precheck, "envelope": self.envelope, "model_error": self.model_error}

    @classmethod
    def from_dict(cls, data) -> "Supervision":
        """From a table (unknown keys refused) or an existing Supervision; a bool switches it on or off."""
        if isinstance(data, Supervision):
            return data
        if data is None:
            return cls()
        if isinstance(data, bool):
            return cls(enabled=data)
        if not isinstance(data, dict):
            raise MasilcError(f"supervision: expected a table, true or false, got {type(data).__name__}")
        known = set(cls.__dataclass_fields__)
        unknown = sorted(set(data) - known)
        if unknown:
            raise MasilcError(f"supervision.{unknown[0]}: unknown key (allowed: {', '.join(sorted(known))})")
        data = dict(data)
        if isinstance(data.get("actions"), list):
            data["actions"] = tuple(data["actions"])
        return cls(**data)


def as_supervision(value) -> Supervision:
    """``supervision=`` of a campaign or run: None (on, defaults), a bool, a dict or a Supervision."""
    return Supervision.from_dict(value)


# --------------------------------------------------------------------------- per-agent quantities

def agent_error(xi_j) -> float:
    """Agent j's error measure: max_t |ξ_j(t)| of its consensus error ``(N,)`` (eq. 3.12)."""
    return float(np.max(np.abs(xi_j), initial=0.0))


def agent_miss(predicted_dy_j, dy_j, band_j: float) -> float:
    """Agent j's prediction miss: max(0, ‖Δy_j − Ĝ_jΔu_j‖₂ − b_j) / ‖Ĝ_jΔu_j‖₂.

    ``predicted_dy_j`` is Ĝ_j Δu_j ``(N,)``, ``dy_j`` the measured change of
    its output between the anchor trial and this one ``(N,)``.  0 when the
    step predicted no change and none beyond the band was measured; inf when
    it predicted none and one was measured.
    """
    resid = float(np.linalg.norm(np.asarray(dy_j) - np.asarray(predicted_dy_j)))
    excess = max(0.0, resid - band_j)
    scale = float(np.linalg.norm(predicted_dy_j))
    if excess == 0.0:
        return 0.0
    return excess / scale if scale > 0 else math.inf


def prediction_spread(standard_error_j, du_j) -> np.ndarray:
    """``(N,)``: a bound on the standard deviation at each t of the error (Ĝ_j − G_j)Δu_j that the
    identification's standard error σ_id ``(N,)`` (Theorem 3) leaves in a predicted output change, for the
    input change Δu_j ``(N,)`` (causal entries s <= t of eq. 3.1):

        sqrt( Σ_{s<=t} σ_id(j, s)² Δu_j(s)²  +  ½ (Σ_{s<=t} σ_id(j, s) Δu_j(s))² ).

    The first term is the spread of independent entries; the second that of
    the N-step design, whose columns share one base trial: column s is
    (y_s − y_0)/δ, so the base trial's noise enters every column alike and
    (Ĝ_j − G_j)Δu_j(t) holds −ω_0(t) Σ_{s<=t} Δu_j(s)/δ (each of the two
    parts has half the variance σ_id²).  The sum bounds both designs.
    """
    w = np.asarray(standard_error_j, dtype=float) * np.asarray(du_j, dtype=float)
    return np.sqrt(np.cumsum(w ** 2) + 0.5 * np.cumsum(w) ** 2)


def agent_model_error(predicted_dy_j, dy_j, allowance_j) -> float | None:
    """Agent j's measured relative model error in the max-norm: max_t max(0, |Δy_j − Ĝ_jΔu_j| − a_j)(t) / max_t|Ĝ_jΔu_j|.

    ``allowance_j`` a_j (a number or ``(N,)``) is what noise and the
    identification's standard error explain (the supervisor: √2·z·χ̂_j for
    the noise of two trials plus the standard error's spread,
    :func:`prediction_spread`).  None when the step predicted no change
    (nothing to compare with).
    """
    predicted = np.asarray(predicted_dy_j, dtype=float)
    size = float(np.max(np.abs(predicted), initial=0.0))
    if not size > 0:
        return None
    excess = np.abs(np.asarray(dy_j, dtype=float) - predicted) - allowance_j
    return float(np.max(excess, initial=0.0)) / size


def agent_trust(e_j, predicted_dy_j, margin_j, bound: float, model_error: float = 0.0, ratio: float = 0.0,
                beyond: float | None = None) -> float:
    """Agent j's step factor s_j in [0, 1]: the largest s with U_j(s) <= ``bound``, where

        U_j(s) = max_t ( |e_{a,j}(t) − s (Ĝ_jΔu_j)(t)| + s m_j(t) ) + c s + c' max(0, r s² − s)

    is the predicted max|e_j| after the step s Δu_j from the anchor trial's
    measured error e_{a,j} ``(N,)`` (eq. 3.1: e_{k+1} = e_a − G Δu) plus
    its margin: s m_j (``margin_j``, a number or ``(N,)``: the spread the
    identification's standard error leaves, :func:`prediction_spread`) and
    the model error's part, c = ``model_error`` = ε_j max_t |Ĝ_jΔu_j|: the
    relative error ε_j holds up to the amplitude A_j it was measured at
    and grows in proportion beyond it (a nonlinear plant's departure from
    its linearisation, of second order in the step), r = ``ratio`` =
    max_t |Δu_j| / A_j, at the rate c' = ``beyond`` (c by default).  U_j is convex
    in s, so {s : U_j(s) <= bound} is an interval: 1 when the whole step
    fits, else its upper end by bisection when the anchor itself is within
    the bound, else the largest of 1/2, 1/4, ..., 1/64 that fits, else 0
    (the agent holds its input).
    """
    e = np.asarray(e_j, dtype=float)
    g = np.asarray(predicted_dy_j, dtype=float)
    m = np.asarray(margin_j, dtype=float)
    c2 = model_error if beyond is None else beyond

    def U(x):
        return (float(np.max(np.abs(e - x * g) + x * m, initial=0.0)) + model_error * x
                + c2 * max(0.0, ratio * x * x - x))

    if U(1.0) <= bound:
        return 1.0
    if U(0.0) <= bound:
        lo, hi = 0.0, 1.0
        for _ in range(40):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if U(mid) <= bound else (lo, mid)
        return lo
    for i in range(1, 7):
        if U(2.0 ** -i) <= bound:
            return 2.0 ** -i
    return 0.0


def error_band(P, noise_std, horizon: int, false_alarm: float, n_agents: int | None = None) -> np.ndarray:
    """β_j = z · χ̂_{ξ,j} per row of ``P`` ``(R,)``: the noise band of max_t |ξ_j(t)|.

    χ̂_{ξ,j}² = Σ_i P_ji² χ̂_i² (row j of P = L + S and the neighbours' noise),
    z = sqrt(2 ln(2MN/α)) (union bound over the M·N samples; M is ``n_agents``,
    by default P's number of rows: a deployed agent passes its own row of P
    and the run's M).  The band of the shared measure is β = max_j β_j.
    """
    squares = P.multiply(P) if hasattr(P, "multiply") else np.asarray(P, dtype=float) ** 2   # sparse or dense
    M = P.shape[0] if n_agents is None else int(n_agents)
    sigma = np.asarray(noise_std, dtype=float)
    z = math.sqrt(2.0 * math.log(2.0 * M * horizon / false_alarm))
    return z * np.sqrt(squares @ sigma ** 2)


def prediction_band(noise_std, horizon: int, false_alarm: float, n_agents: int | None = None) -> np.ndarray:
    """b_j per agent given ``(R,)``: a bound on ‖ω_{j,k} − ω_{j,a}‖₂, the noise of a difference of two trials.

    b_j = χ̂_j sqrt(2q) with q = N + 2 sqrt(N x) + 2x, x = ln(M/α) (Laurent and
    Massart's bound on the χ²_N quantile at 1 − α/M; M is ``n_agents``, by
    default the number of χ̂_j given).
    """
    sigma = np.asarray(noise_std, dtype=float)
    x = math.log((sigma.shape[0] if n_agents is None else int(n_agents)) / false_alarm)
    q = horizon + 2.0 * math.sqrt(horizon * x) + 2.0 * x
    return sigma * math.sqrt(2.0 * q)


def noise_std_of(identification, n_agents: int) -> tuple[np.ndarray, str]:
    """χ̂_j per agent ``(M,)`` as the identification measured it, and where it came from.

    The N-step design's pre-perturbation samples (``diagnostics["noise_std"]``),
    a least-squares design's residual noise (``noise_std``), or zeros when the
    trials could not show the noise (said in the second value).
    """
    diag = identification.diagnostics or {}
    chi = diag.get("noise_std") if isinstance(diag, dict) else None
    if chi is not None:
        return np.broadcast_to(np.asarray(chi, dtype=float), (n_agents,)).copy(), "identification trials"
    chi = identification.noise_std
    if chi is not None and np.all(np.isfinite(chi)):
        return np.broadcast_to(np.asarray(chi, dtype=float), (n_agents,)).copy(), "identification residuals"
    return np.zeros(n_agents), "none measured (bands 0)"


def standard_error_of(identification, noise_std, horizon: int) -> np.ndarray:
    """σ_id ``(M, N)``: the standard error √(2/Q)·χ̂_j/δ_{j,s} of column s of Ĝ_j (Theorem 3, Remark 4).

    Zeros where the identification has no δ (no perturbation design) or no noise was measured.
    """
    sigma = np.asarray(noise_std, dtype=float)
    delta = identification.delta
    M, N = sigma.shape[0], int(horizon)
    if delta is None or not np.any(sigma > 0):
        return np.zeros((M, N))
    delta = np.broadcast_to(np.abs(np.asarray(delta, dtype=float)), (M, N))
    repeats = max(int(identification.repeats or 1), 1)
    with np.errstate(divide="ignore", invalid="ignore"):
        se = np.sqrt(2.0 / repeats) * sigma[:, None] / delta
    return np.where(np.isfinite(se), se, 0.0)


# --------------------------------------------------------------------------- what needs the other agents

class SharedNumbers:
    """What a supervisor's decisions need from the agents it does not hold, for one that holds all M.

    A :class:`Supervisor` works on the rows it holds (all M agents in the
    centralised run, one on a deployed agent) and asks this object for what
    involves the others:

    * :meth:`nominal`: the trial's ξ (eq. 3.12) of its rows;
    * :meth:`change`: P x of its rows for a change x of the outputs (the
      predicted P Ĝ Δu of eq. 3.18), which needs the neighbours' x_i;
    * :meth:`noise_bands`: β_j of its rows (:func:`error_band`), which needs
      the neighbours' χ̂_i;
    * :meth:`max`: the maxima over every agent of a few numbers (each agent
      gives its own rows' maxima).

    Holding every agent, all of it is computed at hand.  A deployed agent's
    (:class:`masilc.deploy.shared.AgentShared`) asks its in-neighbours and
    floods the maxima along the graph, and gets the same numbers bit for bit
    (the module doc, "Distributed form").

    Attributes
    ----------
    n_agents : int
        M, the run's agents (not only the rows held).
    rows : tuple of int
        The agents held, in row order (for the texts).
    """

    def __init__(self, problem):
        self.problem = problem
        self.n_agents = problem.n_agents
        self.rows = tuple(range(problem.n_agents))

    def nominal(self, y, xi):
        """ξ of the trial's outputs ``y`` ``(M, N)``, eq. 3.12 (``xi``, what the law received, may have lost links)."""
        return topology_consensus(y, self.problem.reference, self.problem.topology)

    def change(self, x):
        """P x ``(M, N)``, summed in the order of eq. 3.12."""
        return apply_P(x, self.problem.topology)

    def noise_bands(self, noise_std, horizon: int, false_alarm: float) -> np.ndarray:
        """β_j of every agent ``(M,)`` (:func:`error_band`)."""
        return error_band(self.problem.topology.P_sparse, noise_std, horizon, false_alarm)

    def max(self, values) -> list[float]:
        """The maxima over every agent of ``values`` (here already taken over all rows)."""
        return [float(v) for v in values]


def _default_init(law, problem, model, safeguards):
    return law.init(problem, model, safeguards=safeguards)


# --------------------------------------------------------------------------- the supervisor

@dataclass(frozen=True)
class Decision:
    """One decision of the supervisor after trial k.

    ``action`` is "reject" (a worse trial taken back), "predicted" (a step
    halved, or handed on, before it was sent), "trust" (agents' steps
    shortened to the envelope before it was sent), "miss" (a trial kept whose
    prediction missed), "remeasure"/"remeasured" (the best input sent again),
    "reidentify"/"reidentified" (a local identification started, done),
    "escalate", "input" (a step halved for the input limit) or "stop";
    ``text`` is the line shown to the user.
    """

    k: int
    action: str
    measured: float
    best: float
    best_k: int
    band: float
    scale: float
    predicted: float | None = None
    miss: float | None = None
    text: str = ""

    def to_dict(self) -> dict:
        return {"k": self.k, "action": self.action, "measured": self.measured, "best": self.best,
                "best_k": self.best_k, "band": self.band, "scale": self.scale, "predicted": self.predicted,
                "miss": self.miss, "text": self.text}


@dataclass
class TrialPoint:
    """One learning trial as the supervisor keeps it (arrays ``(M, N)``, or one agent's row ``(1, N)``).

    Its fields: the learning iteration ``k``; the inputs sent ``u`` and the
    outputs measured ``y``; ``xi``, the consensus error the law received
    (eq. 3.18, through the network); ``measure``, m_k, the shared
    max-consensus of the agents' max_t |ξ_j(t)| of ``nominal``, ξ = P e of
    the whole trial (eq. 3.12); ``du``, the law's step from this trial
    (times the law's factor) once computed, and ``state``, the law's state
    after that step; ``error``, the shared max-consensus of the agents'
    measured max_t |e_j(t)|, e_j = y_d − y_j (what the envelope is on).
    """

    k: int
    u: np.ndarray
    y: np.ndarray
    xi: np.ndarray
    measure: float
    nominal: np.ndarray
    du: np.ndarray | None = None
    state: object = None
    error: float = 0.0


@dataclass
class _Law:
    """The law now in charge (the user's, or a conservative one), its state and step factor."""

    law: object
    state: object
    factor: float = 1.0
    label: str = ""
    escalations: int = 0


class Supervisor:
    """Watches every learning step of a law (see the module doc).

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
    """

    def __init__(self, settings: Supervision, problem, identification, law, state, safeguards, design=None,
                 iterations: int | None = None, shared: SharedNumbers | None = None, init=None):
        self.settings = settings
        self.problem = problem
        self.identification = identification
        self.law = law
        self.guard = safeguards
        self.shared = SharedNumbers(problem) if shared is None else shared
        self._init = _default_init if init is None else init
        M, N = problem.n_agents, problem.horizon   # the rows held (all M, or one agent's)
        whole = self.shared.n_agents                # the run's M, in the bands' union bounds
        self.noise_std, self.noise_source = noise_std_of(identification, M)
        bands = self.shared.noise_bands(self.noise_std, N, settings.false_alarm)
        # the envelope: z χ̂_j bounds the noise of max_t |e_j| (error_band with P = I), and σ_id the model's entries
        self._z = math.sqrt(2.0 * math.log(2.0 * whole * N / settings.false_alarm))
        self.error_bands = self._z * self.noise_std
        self.band, self.tracking_band = self.shared.max([float(np.max(bands, initial=0.0)),
                                                         float(np.max(self.error_bands, initial=0.0))])
        # the typical largest noise of a trial's e_j, q χ̂_j with q = sqrt(2 ln 2MN) (the expected max of MN
        # Gaussians): the trust region aims that far inside the envelope, for the noise of the anchor's e
        self.aim_margin = math.sqrt(2.0 * math.log(2.0 * whole * N)) * self.noise_std
        self.standard_error = standard_error_of(identification, self.noise_std, N)
        self.model_error = np.full(M, settings.model_error)   # ε_j: the trust region's relative model error
        # A_j, the largest max_t |Δu_j| the model error was measured at (the prior ε_0: the identification's δ_j)
        self._measured = np.zeros(M, dtype=bool)
        delta = identification.delta
        self.measured_at = (np.full(M, np.inf) if delta is None else
                          np.abs(np.broadcast_to(np.asarray(delta, dtype=float), (M, N))).max(axis=1))
        self.initial_error: float | None = None   # max|e_0|, measured
        self.envelope: float | None = None        # E = (1 + envelope) max|e_0|
        self.shortened = 0                        # steps shortened by the trust region before they were sent
        self._observed = None                     # ε_obs of the last trial, learnt once the trial is kept
        self.prediction_bands = prediction_band(self.noise_std, N, settings.false_alarm, n_agents=whole)
        self.decisions: list[Decision] = []
        self.scale = 1.0          # the line search's factor on the law's step
        self.halvings = 0         # halvings in a row since the last kept trial
        self.rejected = 0
        self.missed = 0
        self.initial: float | None = None
        self.best: TrialPoint | None = None
        self.anchor: TrialPoint | None = None   # the point the step now on the plant was taken from
        self._action = 0                     # index into settings.actions of the next failure action
        self._base_label = f"law {getattr(law, 'name', type(law).__name__)!r}"
        self.active = _Law(law, state, 1.0, self._base_label)
        self.user_state = state              # the user's law's latest state (what Campaign.law_state shows)
        self._design = design
        self._iterations = iterations
        self._session = None                 # a local re-identification in progress
        self._session_start = 0
        self.reidentified = 0                # local re-identifications completed
        self.reidentification_trials = 0
        self._remeasuring = False            # the next trial is the best input again
        self._best_fresh = False             # the best input was measured again since the last progress
        self._missed_since_progress = False
        self._misses_in_row = 0

    # -- the model's prediction ---------------------------------------------
    def _model_at(self, point: "TrialPoint"):
        """The lifted Ĝ the step from ``point`` was computed on: a refined one (adaptive law) or the identified one."""
        refiner = getattr(point.state, "refiner", None)   # the state of an adaptive law carries its refined model
        lifted = None if refiner is None else refiner.model.lifted
        return lifted if lifted is not None else self.identification.lifted

    def _prediction(self, point: "TrialPoint"):
        """(predicted max|ξ̂|, shared miss μ_k) of the step that produced ``point``; (None, None) without a model."""
        a = self.anchor
        G = None if a is None else self._model_at(a)
        if G is None:
            return None, None
        du = point.u - a.u
        dy_hat = matvec(G, du) if isinstance(G, np.ndarray) else G.matvec(du)
        dy = point.y - a.y
        misses = [agent_miss(dy_hat[j], dy[j], self.prediction_bands[j]) for j in range(dy.shape[0])]
        xi_hat = a.nominal - self.shared.change(dy_hat)   # ξ̂ = P(e_a − Ĝ Δu) (the third shared number, module doc)
        predicted, miss = self.shared.max([float(np.max(np.abs(xi_hat), initial=0.0)), float(max(misses, default=0.0))])
        return predicted, miss

    def _predictor(self, point: "TrialPoint"):
        """The lifted Ĝ that predicts the step from ``point`` of the law now in charge."""
        return self._model_at(point) if self.active.law is self.law else self.identification.lifted

    def _validate(self, point: "TrialPoint") -> None:
        """Measure each agent's relative model error on the step anchor → ``point`` (the trust region's ε_j).

        ε_obs,j of :func:`agent_model_error`, beyond what the noise of the two trials (√2 z χ̂_j) and
        the identification's standard error (z · :func:`prediction_spread`) explain; it enters ε_j
        (:meth:`_learn_model_error`) once the trial is kept: a trial taken back is the line search's
        (a single faulty trial must not shrink every later step).
        """
        self._observed = None
        a = self.anchor
        G = None if a is None else self._predictor(a)
        if G is None:
            return
        du = point.u - a.u
        if not np.any(du):
            return
        with np.errstate(invalid="ignore", over="ignore"):
            dy_hat = matvec(G, du) if isinstance(G, np.ndarray) else G.matvec(du)
            dy = point.y - a.y
        observed = np.full(du.shape[0], np.nan)
        for j in range(du.shape[0]):
            allowance = math.sqrt(2.0) * self.error_bands[j] + SPREAD * prediction_spread(self.standard_error[j], du[j])
            value = agent_model_error(dy_hat[j], dy[j], allowance)
            if value is not None and math.isfinite(value):
                observed[j] = value
        self._observed = (observed, np.abs(du).max(axis=1))

    def _learn_model_error(self) -> None:
        """ε_j ← max(MODEL_ERROR_SAFETY · ε_obs,j, MODEL_ERROR_MEMORY · ε_j) for the agents the kept trial measured,
        and A_j ← max(A_j, the step's max_t |Δu_j|)."""
        observed, self._observed = self._observed, None
        if observed is None:
            return
        observed, size = observed
        known = np.isfinite(observed)
        first = known & ~self._measured    # the first measurement replaces the prior ε_0
        self.model_error[first] = MODEL_ERROR_SAFETY * observed[first]
        again = known & self._measured
        self.model_error[again] = np.maximum(MODEL_ERROR_SAFETY * observed[again],
                                             MODEL_ERROR_MEMORY * self.model_error[again])
        # the first measurement replaces the identification's δ_j (which set the prior's amplitude only)
        self.measured_at[known] = np.where(self._measured[known], np.maximum(self.measured_at[known], size[known]),
                                           size[known])
        self._measured |= known

    # -- after each trial --------------------------------------------------
    def after_trial(self, k: int, u, y, xi):
        """Decide after learning trial k (inputs u, outputs y, consensus error ξ, all ``(M, N)``).

        Returns ``(u_next, stop)``: the next input ``(M, N)``, or None with
        ``stop = (reason, detail)``.
        """
        y = np.array(y, dtype=float)
        e = self.problem.reference[None, :] - y
        nominal = self.shared.nominal(y, xi)   # ξ of the whole trial (eq. 3.12)
        measure, error = self.shared.max([max(agent_error(row) for row in nominal),   # max-consensus of the measures
                                          max(agent_error(row) for row in e)])       # and of the agents' max|e_j|
        point = TrialPoint(k, np.array(u, dtype=float), y, np.array(xi, dtype=float), measure, nominal, error=error)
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
        return self.decide(point, *self._prediction(point))

    def decide(self, point: "TrialPoint", predicted, miss):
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
            searching = "halve" in s.actions and self.halvings < s.max_halvings
            if not math.isfinite(m) or (m > limit and not searching):
                text = (f"{what}: past {s.stop_ratio:g} × the initial {self.initial:.3g} plus twice the noise band "
                        f"after the line search; stopped, the best input is k = {best.k}'s")
                self._note(k, "stop", m, predicted, miss, text)
                return None, ("diverging", text)
            return self._fail(k, m, what, predicted, miss)
        self._learn_model_error()   # the trial is kept
        progress = m <= best.measure
        if progress:   # the line search and the escalation start afresh
            self.halvings = 0
            self._action = 0
            self._missed_since_progress = False
            self._best_fresh = False
        # the model over-promised: the prediction missed and less than half the predicted decrease came
        anchor = self.anchor.measure
        promised = missed and (anchor - m) < 0.5 * (anchor - predicted)
        if missed:
            self.missed += 1
        if promised:
            self._missed_since_progress = True
            self._misses_in_row += 1
            before = self.scale
            if "halve" in s.actions and not progress:   # a trust region: smaller steps while nothing improves
                self.scale = max(self.scale / 2.0, 2.0 ** -s.max_halvings)
            what = f"k = {k}: max|ξ| {m:.3g} against {predicted:.3g} predicted (miss {miss:.3g} > {s.miss:g})"
            if (self._misses_in_row >= MISSES_TO_REIDENTIFY and "reidentify" in s.actions
                    and self._can_reidentify(k)):
                self._step_from(point, kept=True, precheck=False)   # the trial is kept: it may be the best
                return self._start_reidentification(k, m, what + f", {self._misses_in_row} in a row; trial kept",
                                                    predicted, miss)
            if self.scale != before or self._misses_in_row == 1:
                self._note(k, "miss", m, predicted, miss, f"{what}; trial kept, step scale {self.scale:.3g}")
        else:
            self._misses_in_row = 0
            self.scale = min(1.0, 2.0 * self.scale)
        return self._step_from(point, kept=True)

    def _fail(self, k: int, measured: float, what: str, predicted, miss, *, sent: bool = True):
        """A failed step (a worse trial, or one the model predicts worse): the next action, from the best point."""
        s = self.settings
        action_name = "reject" if sent else "predicted"
        if miss is not None and miss > s.miss:
            self._missed_since_progress = True
        while self._action < len(s.actions):
            action = s.actions[self._action]
            if action == "halve" and self.halvings < s.max_halvings:
                self.halvings += 1
                self.scale /= 2.0
                self._note(k, action_name, measured, predicted, miss,
                           f"{what}; back to k = {self.best.k}'s input, step halved to {self.scale:.3g}")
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
                recompute = self._escalate()
                self.halvings = 0
                self.scale = 1.0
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
                   f"{what}; back to k = {self.best.k}'s input at step {self.scale:.3g}")
        return self._step_from(self.best, kept=False, precheck=False)

    def _remeasured(self, point: "TrialPoint"):
        """The best input measured again: that trial is the new best, and the search starts afresh if it aged."""
        s = self.settings
        self._remeasuring = False
        self._best_fresh = True
        self._learn_model_error()
        old = self.best
        aged = point.measure > (1.0 + s.rise) * old.measure + 2 * self.band + s.floor * self.initial
        self.best = point
        if aged:   # the plant moved (or the old measurement was lucky): the rejections judged against a stale best
            self.halvings, self._action, self.scale = 0, 0, 1.0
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
        if self._iterations is not None and 2 * design.n_trials(self.problem.horizon) > self._iterations - k:
            return False   # it would leave fewer learning trials than it costs
        return self._violation(self._new_session().envelope()) is None

    def _new_session(self):
        design = self._design_within_envelope()
        if getattr(design, "method", None) == "n-step":
            return design.session(self.best.u, lifted="full")
        return design.session(self.best.u)

    def _design_within_envelope(self):
        """The run's design around the best input, its δ scaled down (by powers of 2, at most 1/64) until the
        model predicts every perturbation trial within the envelope, as the trust region does a step."""
        design = self._design
        G = self.identification.lifted
        if G is None or self.envelope is None or not hasattr(design, "delta"):
            return design
        pending = getattr(design.session(self.best.u), "pending", None)
        trials = None if pending is None else pending()
        if trials is None or not len(trials):
            return design
        e = self.problem.reference[None, :] - self.best.y
        factor = 1.0
        for U in trials:
            du = U - self.best.u
            if not np.any(du):
                continue
            dy_hat = matvec(G, du) if isinstance(G, np.ndarray) else G.matvec(du)
            for j in np.flatnonzero(np.any(du != 0, axis=1)):
                size = float(np.max(np.abs(dy_hat[j]), initial=0.0))
                ratio = float(np.max(np.abs(du[j]), initial=0.0)) / self.measured_at[j]
                margin = SPREAD * prediction_spread(self.standard_error[j], du[j])
                now = float(np.max(np.abs(e[j]), initial=0.0))
                factor = min(factor, agent_trust(e[j], dy_hat[j], margin, self._aim(now, j), self.model_error[j] * size,
                                                 ratio))
        factor = -self.shared.max([-factor])[0]   # the min-consensus of the agents' factors
        if factor >= 1.0:
            return design
        factor = max(2.0 ** math.floor(math.log2(factor)) if factor > 0 else 0.0, 2.0 ** -6)
        return dataclasses.replace(design, delta=np.asarray(design.delta, dtype=float) * factor)

    def _start_reidentification(self, k, measured, what, predicted, miss):
        """Run the design again around the best input; its trials come one by one."""
        self._session = self._new_session()
        self._session_start = k + 1
        n = self._design.n_trials(self.problem.horizon)
        self._note(k, "reidentify", measured, predicted, miss,
                   f"{what}; the model stopped predicting: identification ({self._design.method}, up to {n} trials) "
                   f"around k = {self.best.k}'s input, from k = {k + 1}")
        return self._session.pending()[0].copy(), None

    def _reidentifying(self, point: "TrialPoint"):
        """Record one perturbation trial; at the end rebuild the law on the new model around the best input."""
        self.reidentification_trials += 1
        self._session.record(point.y[None])
        if not self._session.done:
            return self._session.pending()[0].copy(), None
        session, self._session = self._session, None
        first = self._session_start
        failure = None
        try:
            model = session.result()
            problem = ILCProblem(self.problem.reference, self.problem.topology, self.best.u)
            state = self._init(self.law, problem, model, self.guard)
        except MasilcError as exc:
            failure = str(exc)
        if self.shared.max([float(failure is not None)])[0]:   # one agent's failure is everyone's
            what = (f"k = {first}..{point.k}: the identification around k = {self.best.k}'s input failed "
                    f"({failure or 'at another agent'})")
            self._missed_since_progress = False       # next time, not again
            return self._fail(point.k, point.measure, what, None, None)
        self.reidentified += 1
        self.identification = model
        self.standard_error = standard_error_of(model, self.noise_std, self.problem.horizon)
        # the new model is not validated yet: at least ε_0, and what the plant showed of its departure from a
        # linear model so far (a nonlinear plant's new linearisation is no better known until a trial says so)
        self.model_error = np.maximum(self.model_error, self.settings.model_error)
        self.active = _Law(self.law, state, 1.0, self._base_label + f" on the model identified at k = {first}")
        self.halvings, self.scale = 0, 1.0
        self._missed_since_progress = False
        self._misses_in_row = 0
        self._note(point.k, "reidentified", point.measure, None, None,
                   f"k = {first}..{point.k}: identified around k = {self.best.k}'s input "
                   f"({point.k - first + 1} trials); the law steps from there on the new model")
        return self._step_from(self.best, kept=False, recompute=True)

    def _escalate(self) -> bool:
        """Hand over to a more conservative law; True when its step from the best point must be computed."""
        act = self.active
        level = act.escalations + 1
        gain = self.settings.conservative_gain ** level
        if self.identification.lifted is not None:
            law = make_law("gradient", gain=gain)
            try:
                state = self._init(law, self.problem, self.identification, self.guard)
            except MasilcError:   # e.g. an agent whose identified G_j is all zero
                state = None
            if self.shared.max([float(state is None)])[0]:   # one agent's failure is everyone's
                state = None
            if state is not None:
                self.active = _Law(law, state, 1.0, f"gradient ILC (gain {gain:.3g})", level)
                return True
        # no lifted model: the law in charge with a smaller step (the best point's step scaled, not recomputed)
        factor = act.factor * self.settings.conservative_gain
        self.best.du = self.best.du * self.settings.conservative_gain
        self.active = _Law(act.law, self.best.state, factor, f"{self._base_label} with its step × {factor:.3g}", level)
        return False

    def _step_from(self, point: "TrialPoint", *, kept: bool, recompute: bool = False, precheck: bool = True):
        """The next input from ``point``: the law's step from it (computed once per point and law) times the
        scale; checked before it is sent."""
        act = self.active
        if kept or recompute:
            u_next, state = act.law.step(act.state, point.k, point.u, point.y, point.xi)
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
        if self.shared.max([float(bad.any())])[0]:
            where = np.argwhere(bad)
            at = (f"at agent {self.shared.rows[where[0][0]] + 1}, t = {where[0][1]}" if where.size
                  else "at another agent")
            text = f"k = {point.k}: the update gave a non-finite input {at}; not sent"
            self._note(point.k, "stop", point.measure, None, None, text)
            return None, ("non_finite_input", text)
        candidate = point.u + self.scale * point.du
        halved = 0
        while (detail := self._violation(candidate)) and halved < self.settings.max_halvings:
            halved += 1
            self.scale /= 2.0
            candidate = point.u + self.scale * point.du
        if detail:
            text = f"k = {point.k}: {detail} after {halved} step halvings; not sent"
            self._note(point.k, "stop", point.measure, None, None, text)
            return None, ("input_limit", detail)
        if halved:
            self._note(point.k, "input", point.measure, None, None,
                       f"k = {point.k}: the step would pass input_limit {self.guard.input_limit:g}; "
                       f"step halved {halved} time(s) to {self.scale:.3g}")
        if precheck and self.settings.precheck and "halve" in self.settings.actions:
            return self._precheck(point, candidate)
        return self._trust(point, candidate, may_fail=precheck)

    def _aim(self, now: float, j: int) -> float:
        """The bound agent j's predicted max|e_j| is held to: E less the typical noise of a measured e_j, or
        the agent's measured max|e_j| at the anchor (``now``) where that is higher, but never above E."""
        return max(self.envelope - self.aim_margin[j], min(self.envelope, now))

    def _trust(self, point: "TrialPoint", candidate: np.ndarray, *, may_fail: bool = True):
        """The trust region on the predicted tracking error: shorten each agent's step before it is sent.

        Agent j's step is scaled by s_j = :func:`agent_trust` so that its predicted
        max|e_j| (e_{point,j} − s Ĝ_jΔu_j, eq. 3.1) plus the margin s (ε_j max|Ĝ_jΔu_j| +
        z · spread) stays within the envelope E.  When every agent that moves would have to
        hold, the step fails before it is sent (the next action of ``actions``), unless
        ``may_fail`` is False (the last resort of :meth:`_fail`: the held input is sent).
        """
        G = self._predictor(point)
        du = candidate - point.u
        if G is None or self.envelope is None or not self.shared.max([float(np.any(du))])[0]:   # any agent moves?
            return candidate, None
        dy_hat = matvec(G, du) if isinstance(G, np.ndarray) else G.matvec(du)
        e = self.problem.reference[None, :] - point.y
        M = du.shape[0]
        factors, full = np.ones(M), np.zeros(M)
        for j in range(M):
            size = float(np.max(np.abs(dy_hat[j]), initial=0.0))
            margin = SPREAD * prediction_spread(self.standard_error[j], du[j])
            # ε_j holds up to the amplitude A_j it was measured at, and grows in proportion beyond it
            ratio = float(np.max(np.abs(du[j]), initial=0.0)) / self.measured_at[j]
            error = self.model_error[j] * size
            full[j] = float(np.max(np.abs(e[j] - dy_hat[j]) + margin, initial=0.0)) + error * max(1.0, ratio)
            now = float(np.max(np.abs(e[j]), initial=0.0))
            factors[j] = agent_trust(e[j], dy_hat[j], margin, self._aim(now, j), error, ratio)
        moving = np.any(du != 0, axis=1)
        cuts, any_moves = self.shared.max([float(np.any(factors != 1.0)), float(np.any(factors[moving] > 0))])
        if not cuts:
            return candidate, None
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
        return point.u + factors[:, None] * du, None

    def _precheck(self, point: "TrialPoint", candidate: np.ndarray):
        """Halve the step before it is sent while the model predicts it worse than the best trial.

        ξ̂ = ξ_point − P Ĝ (u − u_point) (eq. 3.1, 3.18): no trial is spent.  When
        the line search's halvings are used up and the model still predicts a
        worse trial, the next action is taken without sending it.
        """
        G = self._predictor(point)
        if G is None:
            return self._trust(point, candidate)
        s = self.settings
        bound = (1.0 + s.rise) * self.best.measure + 2 * self.band + s.floor * self.initial

        def predicted(u):
            du = u - point.u
            dy_hat = matvec(G, du) if isinstance(G, np.ndarray) else G.matvec(du)
            return self.shared.max([float(np.max(np.abs(point.nominal - self.shared.change(dy_hat)), initial=0.0))])[0]

        first = m_hat = predicted(candidate)
        halved = 0
        while m_hat > bound and self.halvings < s.max_halvings:
            self.halvings += 1
            halved += 1
            self.scale /= 2.0
            candidate = point.u + self.scale * point.du
            m_hat = predicted(candidate)
        what = (f"k = {point.k}: the model predicts max|ξ| {first:.3g} for the step against best "
                f"{self.best.measure:.3g} (k = {self.best.k})")
        if m_hat > bound:
            return self._fail(point.k, point.measure, what + f", still {m_hat:.3g} at step {self.scale:.3g}",
                              first, None, sent=False)
        if halved:
            self._note(point.k, "predicted", point.measure, first, None,
                       f"{what}; step halved {halved} time(s) to {self.scale:.3g} before it was sent "
                       f"({m_hat:.3g} predicted)")
        return self._trust(point, candidate)

    def _violation(self, u) -> str | None:
        """Why ``u`` may not be sent (the input limit), for any agent: the rows held, or another agent's."""
        detail = self.guard.input_violation(u)
        if self.guard.input_limit is None:    # nothing to check, here or at any agent
            return detail
        if self.shared.max([float(detail is not None)])[0] and detail is None:
            detail = f"an input of another agent exceeds input_limit {self.guard.input_limit:g}"
        return detail

    def _note(self, k, action, measured, predicted, miss, text) -> None:
        best = self.best
        self.decisions.append(Decision(k=int(k), action=action, measured=float(measured),
                                       best=float(best.measure) if best else float(measured),
                                       best_k=int(best.k) if best else int(k), band=self.band, scale=self.scale,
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


# --------------------------------------------------------------------------- what reports show

def summary_text(record) -> str:
    """One line on a run's supervision from its record (``history.metadata["supervision"]``).

    Examples
    --------
    >>> summary_text({"enabled": False})
    'off'
    """
    if not record or not record.get("enabled"):
        return "off"
    decisions = record.get("decisions", [])
    counts = {}
    for d in decisions:
        counts[d["action"]] = counts.get(d["action"], 0) + 1
    parts = [f"{record.get('rejected_trials', 0)} trial(s) taken back"]
    if record.get("missed_predictions"):
        parts.append(f"{record['missed_predictions']} missed prediction(s) kept")
    if counts.get("predicted"):
        parts.append(f"{counts['predicted']} step(s) halved before sending")
    if counts.get("trust"):
        parts.append(f"{counts['trust']} step(s) shortened to the envelope")
    if counts.get("escalate"):
        parts.append(f"{counts['escalate']} hand-over(s), now {record.get('law_now')}")
    if record.get("best_iteration") is not None:
        parts.append(f"best trial k = {record['best_iteration']}")
    return "on: " + ", ".join(parts)


def decision_lines(record, limit: int | None = None) -> list[str]:
    """The decisions' texts, the first ``limit`` of them (and how many more) when given."""
    texts = [d["text"] for d in (record or {}).get("decisions", [])]
    if limit is not None and len(texts) > limit:
        return texts[:limit] + [f"... and {len(texts) - limit} more (history.metadata['supervision'])"]
    return texts

