"""Validation trials read as data on the plant's input map: the model error of a Hammerstein plant.

A validation trial (:func:`~masilc.identification.model_error.validation_error`)
measures how far a step's output change is from the model's prediction
Ĝ_j Δu_j (eq. 3.1).  Where the plant differs from its linearisation at
u_0 mainly in what happens to the input before the dynamics (an actuator
that saturates: a gain that falls with the amplitude), its trials follow

    y_j(u) = ŷ_{0,j} + Ĝ_j (ψ_j(u_j) − ψ_j(u_{0,j}))

with a static map ψ_j (:mod:`masilc.analysis.input_map`).  Every trial
measures ψ_j at its N input values at once, so the validation trials a
run already spent (learning trials: no extra trial) determine it over the
inputs they reached.  :func:`with_input_map` fits ψ_j on them and on the
identification's own trials (Ĝ_j is the secant of ψ_j over δ at u_0,
Theorem 1), with its knots at the inputs the trials hold and fewer knots
than samples (:data:`SAMPLES_PER_KNOT`), non-decreasing (an actuator's
output does not fall as its command rises; a fit free to wiggle between
close knots would forecast steep gains nowhere measured), so that a good fit is a finding
and not a property of the fit: one trial of a plant whose gain depends on
its state, not on its input (a bilinear term, gravity along a path),
leaves a large misfit.  Agent j's map is kept when it leaves at most
:data:`MAP_SHARE` of the linear model's relative error on the same trials,
and the plants the choice is scored on (:func:`~masilc.tuning.robust.robust_choice`)
take their inputs through it, held at its values at the edges of the inputs the
trials reached beyond them (no trial measured ψ_j there: a step that goes further
is not credited with a response that nothing showed); an agent whose map does not explain its
trials keeps ψ_j = identity and its validated error.  A step that sends
the input deep into a saturation then shows, on those plants, what it
does on the plant: nothing beyond the range the actuator responds in,
and trials lost to bring it back.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from masilc.analysis.forecast import model_base_output
from masilc.analysis.input_map import KNOTS, InputMap, fit_input_map
from masilc.identification.model_error import ModelError

__all__ = ["with_input_map", "MAP_SHARE", "SAMPLES_PER_KNOT"]

#: Agent j's fitted map is used when its relative misfit is at most this share of the linear model's error.
MAP_SHARE = 0.5
#: Trial samples per knot of ψ_j, at least (an over-determined fit: a map that fits is a finding).
SAMPLES_PER_KNOT = 2


def with_input_map(error: ModelError, model, base_input, inputs, outputs) -> ModelError:
    """``error`` with the static input map that explains the trials, where one does (see the module doc).

    Parameters
    ----------
    error : ModelError
        The validated error (ε_j per agent).
    model : IdentificationResult
        Ĝ, its base output ŷ_0 and δ.
    base_input : array_like, shape (M, N)
        u_0, the input of the identification's base trial.
    inputs, outputs : sequence of array_like, shape (M, N)
        The trials measured since (e.g. the validation trials).

    Returns
    -------
    ModelError
        ``error`` itself when no agent's map explains its trials; otherwise with
        ``input_map`` (ψ_j, the identity for the agents it does not explain) and
        ``map_misfit`` (the fit's relative misfit where used, ε_j elsewhere).
    """
    if error.validation is None or not len(inputs):
        return error
    G = np.asarray(model.lifted, dtype=float)
    M, N, _ = G.shape
    y0 = model_base_output(model)
    u0 = np.broadcast_to(np.asarray(base_input, dtype=float), (M, N))
    U = np.stack([np.asarray(u, dtype=float) for u in inputs])
    Y = np.stack([np.asarray(y, dtype=float) for y in outputs])
    if not (np.all(np.isfinite(U)) and np.all(np.isfinite(Y))):
        return error
    knots = int(max(3, min(KNOTS, U.shape[0] * N // SAMPLES_PER_KNOT)))
    psi, misfit = fit_input_map(G, y0, u0, U, Y, delta=model.delta, knots=knots, spacing="data",
                                 monotone=True)
    change = Y - y0[None]
    linear = np.einsum("jts,mjs->mjt", G, U - u0[None]) - change
    size = np.sqrt(np.sum(change * change, axis=(0, 2)))
    with np.errstate(divide="ignore", invalid="ignore"):
        relative = np.where(size > 0, np.sqrt(np.sum(linear * linear, axis=(0, 2))) / size, 0.0)
    judged = np.asarray(error.validation) > 0
    used = judged & (relative > 0) & np.isfinite(misfit) & (misfit <= MAP_SHARE * relative)
    if not np.any(used):
        return error
    # beyond the inputs the trials reached no trial measured ψ_j: the plants the choice is scored on get no more
    # of the input there than at the edge of what was measured (a saturating actuator's gain may well end there)
    pts = np.concatenate([U.transpose(1, 0, 2).reshape(M, -1), u0, u0 + np.broadcast_to(model.delta, (M, N))],
                         axis=1)
    lo, hi = pts.min(axis=1, keepdims=True), pts.max(axis=1, keepdims=True)
    at_lo = np.array([np.interp(lo[j, 0], psi.grids[j], psi.values[j]) for j in range(M)])[:, None]
    at_hi = np.array([np.interp(hi[j, 0], psi.grids[j], psi.values[j]) for j in range(M)])[:, None]
    cautious = np.where(psi.grids < lo, at_lo, np.where(psi.grids > hi, at_hi, psi.values))
    values = np.where(used[:, None], cautious, psi.grids)   # ψ_j = identity where the map does not explain
    return dataclasses.replace(error, input_map=InputMap(psi.grids, values),
                               map_misfit=np.where(used, misfit, np.asarray(error.validation, dtype=float)))
