"""Identification designs run trial by trial: one protocol for every method.

A design is a small frozen parameter object (``NStepDesign``, ``CombDesign``,
``RandomDesign``, ``NoDesign``, ``AutoDesign``) whose :meth:`session`
returns the mutable run of that design for a base input u0:

* ``session.pending()`` – the inputs ``(B, M, N)`` that can be applied now
  (all remaining trials of a fixed design; the next decided ones of an
  adaptive design; none when done),
* ``session.record(outputs)`` – the measured outputs of the first B <= len(pending) of them,
* ``session.done`` and ``session.result()`` – the identification
  (an :class:`~masilc.identification.model.IdentifiedModel`),
* ``session.envelope()`` – ``(M, N)``: the largest |u| any trial of the
  design can send, checked against the input limit before the first trial.

A session's decisions are a function of the outputs recorded so far, so
replaying recorded trials (a checkpoint) rebuilds it exactly, and running
a design one trial at a time gives the numbers of a batch run.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from masilc._validation import per_agent_time, positive_int
from masilc.errors import MasilcError
from masilc.identification.comb import CombDesign, RandomDesign
from masilc.identification.model import NoIdentification

if TYPE_CHECKING:   # imported by the methods that run a design: reading a scenario needs none of them
    from masilc.identification.nstep import IdentificationAccumulator
    from masilc.identification.session import FixedSession

__all__ = ["NStepDesign", "NoDesign", "CombDesign", "RandomDesign", "design_from_dict", "run_design", "DESIGNS"]


@dataclass(frozen=True)
class NStepDesign:
    """The paper's N-step design (Theorems 1, 3; Remark 4): Q·(N+1) trials.

    A thin adapter over :func:`plan_identification` / :func:`estimate_iocp`,
    which it leaves exactly as they are.
    """

    delta: object = 1.0
    repeats: int = 1

    method = "n-step"

    def __post_init__(self):
        positive_int(self.repeats, "repeats Q")

    def session(self, u0, *, zero_tolerance: float = 1e-8, **keep) -> IdentificationAccumulator:
        """The streaming session (``keep``: ``lifted``, ``keep_experiments``, ``memory`` of
        :class:`~masilc.identification.nstep.IdentificationAccumulator`); the numbers are
        those of :func:`estimate_iocp` on all outputs at once."""
        # start-up: reading a scenario needs the design, not its estimator
        from masilc.identification.nstep import IdentificationAccumulator, plan_identification

        plan = plan_identification(u0, self.delta, self.repeats)
        return IdentificationAccumulator(plan, zero_tolerance=zero_tolerance, **keep)

    def n_trials(self, horizon: int) -> int:
        return self.repeats * (horizon + 1)

    def to_dict(self) -> dict:
        return {"method": "n-step", "repeats": self.repeats}


@dataclass(frozen=True)
class NoDesign:
    """``method = "none"``: no identification trial; model-free laws only."""

    method = "none"

    def session(self, u0, **_) -> FixedSession:
        # start-up: reading a scenario needs the design, not its estimator
        from masilc.identification.session import FixedSession

        u0 = np.asarray(u0, dtype=float)
        M, N = u0.shape

        class _Empty:
            n_trials = 0

            def trial_input(self, i):  # pragma: no cover - never called with n_trials = 0
                raise MasilcError("method none runs no identification trial")

        return FixedSession(_Empty(), lambda Y: NoIdentification(n_agents=M, horizon=N), np.abs(u0))

    def n_trials(self, horizon: int) -> int:
        return 0

    def to_dict(self) -> dict:
        return {"method": "none"}


#: Names of the designs, as in ``[identification] method``.
DESIGNS = ("n-step", "comb", "random", "none", "auto")


def design_from_dict(data: dict, delta=1.0):
    """Rebuild a design from ``design.to_dict()`` and its δ (checkpoints)."""
    # start-up: reading a scenario needs the design, not its estimator
    from masilc.identification.auto import AutoDesign

    d = dict(data)
    method = d.pop("method")
    if method == "n-step":
        return NStepDesign(delta=delta, **d)
    if method == "comb":
        return CombDesign(delta=delta, **d)
    if method == "random":
        return RandomDesign(delta=delta, **d)
    if method == "none":
        return NoDesign()
    if method == "auto":
        return AutoDesign.from_dict(d, delta)
    raise MasilcError(f"identification method: unknown {method!r} (known: {', '.join(DESIGNS)})")


def run_design(design, plant, u0, *, zero_tolerance: float = 1e-8):
    """Run a design on a plant, each batch of pending trials at once; return its result."""
    from masilc.system.plant import run_trials   # start-up: reading a scenario needs the design, not its estimator

    u0 = per_agent_time(u0, plant.n_agents, plant.horizon, "u0")
    # start-up: reading a scenario needs the design, not its estimator
    from masilc.identification.session import stalled_error

    session = design.session(u0, zero_tolerance=zero_tolerance)
    while not session.done:
        if session.pending_count() == 0:
            raise stalled_error(design.method)
        session.record(run_trials(plant, session.pending()))
    return session.result()
