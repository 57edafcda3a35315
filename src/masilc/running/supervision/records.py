"""What the supervisor keeps and shows: a trial as it keeps it, its decisions, and their text in reports.

Every decision is a :class:`Decision` in ``history.metadata["supervision"]``
(and ``summary.json``); :func:`summary_text` and :func:`decision_lines`
give the report's and the compare table's lines from that record.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Decision", "TrialPoint", "summary_text", "decision_lines"]


@dataclass(frozen=True)
class Decision:
    """One decision of the supervisor after trial k.

    ``action`` is "reject" (a worse trial taken back), "predicted" (a step
    halved, or handed on, before it was sent), "trust" (agents' steps
    shortened to the envelope before it was sent), "miss" (a trial kept whose
    prediction missed), "remeasure"/"remeasured" (the best input sent again),
    "reidentify"/"reidentified" (a local identification started, done),
    "escalate", "input" (agents' steps scaled to the input limit) or "stop";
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
    if counts.get("input"):
        parts.append(f"{counts['input']} step(s) scaled to the input limit")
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

