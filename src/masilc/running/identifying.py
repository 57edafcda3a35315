"""The identification phase of a campaign: one design's session, fed trial by trial.

:class:`IdentificationDriver` runs the design of an
:class:`~masilc.identification.spec.IdentificationSpec` (the paper's
N-step design, eq. 3.6 and Theorem 3, by default) for a
:class:`~masilc.running.campaign.Campaign`: it refuses, before any trial,
a design that would send an input beyond the input limit or that
identifies nothing for a law that needs a model; it says which inputs are
pending, takes the measured outputs, and gives the identified model once
the design is done.  Its decisions are a function of the outputs recorded
so far, so a checkpoint's replay rebuilds it exactly.
"""

from __future__ import annotations

import numpy as np

from masilc.errors import MasilcError
from masilc.identification.design import NStepDesign
from masilc.identification.nstep import IdentificationAccumulator
from masilc.identification.session import stalled_error
from masilc.identification.spec import IdentificationSpec
from masilc.problem import ILCProblem, Safeguards

__all__ = ["IdentificationDriver"]


class IdentificationDriver:
    """The design of ``spec`` run for ``problem``, one batch of recorded trials at a time.

    Parameters
    ----------
    spec : IdentificationSpec
    problem : ILCProblem
        Its base input u0 is the base trial of every experiment.
    needs : {"none", "iocp", "lifted"}
        What the law reads of the model (``law.needs``).
    watched : bool
        Whether the analysis or the supervisor reads the lifted matrices Ĝ_j
        (eq. 3.1): the N-step design keeps them (``spec.lifted`` of them)
        only then, and whole for a law that needs them.
    guard : Safeguards
        Every input the design can send (its envelope) is checked against the
        input limit here, before the first trial.
    law_name : str
        Named in the refusal of a design that identifies nothing.

    Raises
    ------
    MasilcError
        The design identifies nothing (``none``) but the law needs a model,
        or it would send an input beyond the input limit.
    """

    def __init__(self, spec: IdentificationSpec, problem: ILCProblem, *, needs: str, watched: bool,
                 guard: Safeguards, law_name: str):
        self.design = spec.design
        if self.design.method == "none" and needs != "none":
            raise MasilcError(f"law {law_name!r} needs the identified {needs}, but identification "
                              "method 'none' identifies nothing")
        if isinstance(self.design, NStepDesign):
            kept = "full" if needs == "lifted" else (spec.lifted if watched else "none")
            self.session = self.design.session(problem.u0, lifted=kept, memory=spec.memory)
        else:
            self.session = self.design.session(problem.u0)
        violation = guard.input_violation(self.session.envelope())
        if violation:
            raise MasilcError(f"identification: u0 + delta would send {violation}; lower delta or u0")
        #: Identification trials recorded so far.
        self.count = 0

    @property
    def done(self) -> bool:
        """Whether the design has all the trials it plans."""
        return self.session.done

    def result(self):
        """The identified model (:mod:`masilc.identification.model`) once :attr:`done`."""
        return self.session.result()

    def pending_count(self) -> int:
        return self.session.pending_count()

    def pending(self, max_trials: int | None = None) -> np.ndarray:
        """The inputs ``(B, M, N)`` the design plans now (at most ``max_trials`` of an N-step one)."""
        if self.session.pending_count() == 0:   # neither done nor planning: a loop without end
            raise stalled_error(self.design.method)
        if max_trials is not None and isinstance(self.session, IdentificationAccumulator):
            return self.session.pending(max_trials)
        return self.session.pending()

    def next_input(self) -> np.ndarray:
        """The input ``(M, N)`` of the next identification trial."""
        return self.session.next_input()

    def record(self, Y: np.ndarray) -> None:
        """Record the measured outputs ``(B, M, N)`` of the next B pending trials."""
        self.count += Y.shape[0]
        self.session.record(Y)

    def check_applied(self, U: np.ndarray) -> None:
        """Refuse applied inputs ``(B, M, N)`` that differ from the planned ones (an identification
        experiment is only what it is when u0 + δ was applied as planned)."""
        planned = self.pending()[:U.shape[0]]
        if not np.array_equal(U, planned):
            b, j = np.argwhere(np.any(U != planned, axis=2))[0]
            raise MasilcError(f"identification trial {self.count + b}: agent {j + 1}'s input was not applied as "
                              "planned (saturated?); identification needs u0 + delta within the actuator limits")
