"""Local re-identification: the run's own identification design, run again around the best input.

When the line search is exhausted and the model's predictions missed
since the last progress, or after :data:`MISSES_TO_REIDENTIFY` missed
predictions in a row that each delivered less than half the decrease the
model promised (the model stopped describing the plant, e.g. a nonlinear
one away from where it was identified), the design runs again around the
best input (its trials are learning trials of the run) and the law is
rebuilt on the new model with the best input as its base: a Newton-type
ILC for nonlinear plants.  Its perturbations are scaled down (δ by powers
of 2, at most 1/64) until the model predicts each of them within the
safety envelope (:func:`design_within_envelope`), as the trust region
does a step.  Until a trial measures the new model, the trust region
holds it to at least the largest prediction miss of the old one since
the last progress (the misses that made the supervisor identify again);
a law that chooses itself (``auto``) chooses again within that miss and
keeps its record (:meth:`~masilc.tuning.auto_law.AutoLaw.renewed`).  A
design that refuses its model (a zero IOCP, e.g. at an input where an
actuator saturates) is a failed re-identification: recorded, and the run
goes on from the best input.  Distributed, every agent starts it on the same shared
numbers and runs the design's perturbations on its own input; the scale
of its δ is the min-consensus of the agents' factors (one number, once
per re-identification).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from masilc._batched import matvec

__all__ = ["MISSES_TO_REIDENTIFY", "new_session", "design_within_envelope"]

#: Missed predictions in a row (on kept trials) after which the model is identified again.
MISSES_TO_REIDENTIFY = 3


def new_session(design, u):
    """A session of ``design`` around the input ``u`` ``(R, N)`` (the N-step design keeps its full lifted Ĝ)."""
    if getattr(design, "method", None) == "n-step":
        return design.session(u, lifted="full")
    return design.session(u)


def design_within_envelope(design, G, best, reference, envelope, trust, shared):
    """``design`` with its δ scaled down (by powers of 2, at most 1/64) until the model predicts every
    perturbation trial around the best trial within the envelope.

    Parameters
    ----------
    design : object
        The run's identification design (:mod:`masilc.identification.design`).
    G : ndarray or operator or None
        The identified lifted Ĝ (None: the design as it is).
    best : TrialPoint
        The trial the perturbations are taken around.
    reference : ndarray, shape (N,)
        y_d.
    envelope : float or None
        E (None: the design as it is).
    trust : TrustRegion
        The held agents' trust regions (:meth:`~.envelope.TrustRegion.steps`).
    shared : SharedNumbers
        The min-consensus of the agents' factors.
    """
    if G is None or envelope is None or not hasattr(design, "delta"):
        return design
    pending = getattr(design.session(best.u), "pending", None)
    trials = None if pending is None else pending()
    if trials is None or not len(trials):
        return design
    e = reference[None, :] - best.y
    factor = 1.0
    for U in trials:
        du = U - best.u
        if not np.any(du):
            continue
        dy_hat = matvec(G, du) if isinstance(G, np.ndarray) else G.matvec(du)
        rows = np.flatnonzero(np.any(du != 0, axis=1))
        factor = min(factor, float(np.min(trust.steps(e[rows], dy_hat[rows], du[rows], envelope, rows)[0])))
    factor = -shared.max([-factor])[0]   # the min-consensus of the agents' factors
    if factor >= 1.0:
        return design
    factor = max(2.0 ** math.floor(math.log2(factor)) if factor > 0 else 0.0, 2.0 ** -6)
    return dataclasses.replace(design, delta=np.asarray(design.delta, dtype=float) * factor)
