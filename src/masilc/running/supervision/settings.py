"""The supervisor's settings: the :class:`Supervision` dataclass, the ``[supervision]`` table of a scenario.

Every field is validated where the object is made (a bad value raises
:class:`~masilc.errors.MasilcError` naming the ``supervision.<key>``), so a
scenario's table, ``supervision=`` of :func:`masilc.run` and a deployed
agent's view all hold the same checked settings.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from masilc._validation import finite_real, positive_int
from masilc.errors import MasilcError

__all__ = ["ACTIONS", "Supervision", "as_supervision"]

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
