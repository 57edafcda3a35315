"""Probe trials along the path a run takes, and the stand-in plants fitted on them.

The identified model (eq. 3.1) is the plant's linearisation around u_0; a
run moves the input far from it.  A few trials on the plant at
u_0 + s D, D the step from u_0 to where the run on the model ends
(:func:`probe_path`, :class:`PathProbe`), measure how the plant departs
from the model where the run goes.  Two classes of stand-in are fitted on
them (:class:`StandIn`, :func:`make_stand_in`): the model corrected along
the probed path (:class:`~masilc.analysis.surrogate.SurrogatePlant`) and
the model behind a static input map
(:class:`~masilc.analysis.input_map.InputMapPlant`); a validation trial
neither fit used chooses between them agent by agent, and the chosen
class's error at trials it was not fitted on is measured beyond the noise
(its ``spread``, the relative error ε_j of
:mod:`masilc.identification.model_error`).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from masilc._threads import blas_threads
from masilc.analysis.forecast import model_base_output
from masilc.analysis.input_map import InputMap, InputMapPlant, fit_input_map
from masilc.analysis.surrogate import PerAgentPlant, SurrogatePlant
from masilc.identification.model_error import chi_square_factor
from masilc.system.plant import run_trials

__all__ = ["PathProbe", "StandIn", "probe_path", "extend_probe", "make_stand_in", "PROBE_KNOTS",
           "PROBE_MARGIN"]

#: Knots s of the first probe trials along the path, as fractions of the step to where the model-alone run ends.
PROBE_KNOTS = (0.5, 1.0)
#: The probes reach this factor beyond the inputs of the runs on the stand-in fitted on them: a run that
#: goes further gets one more probe trial, this factor past where it went (:meth:`StandIn.covers`).
PROBE_MARGIN = 1.25


@dataclass(frozen=True)
class PathProbe:
    """Trials along the straight path from u_0 towards where a forecast of the run ends.

    Attributes
    ----------
    base_input : ndarray, shape (M, N)
        u_0.
    direction : ndarray, shape (M, N)
        D: the trials were at u_0 + s_i D.
    knots : ndarray, shape (m,)
        0 < s_1 < ... < s_m.
    outputs : ndarray, shape (m, M, N)
        The measured outputs Y_i.
    reach : float
        The largest s within the input limit (inf without one).
    """

    base_input: np.ndarray
    direction: np.ndarray
    knots: np.ndarray
    outputs: np.ndarray
    reach: float = float("inf")

    @property
    def trials(self) -> int:
        """m, the plant trials spent."""
        return int(self.knots.size)

    @property
    def inputs(self) -> np.ndarray:
        """``(m, M, N)``: the probed inputs u_0 + s_i D."""
        return self.base_input[None] + self.knots[:, None, None] * self.direction[None]

    def gains(self, model) -> np.ndarray:
        """``(m, M)``: each segment's measured change over the model's, ⟨Δy_j, Ĝ_jD_jΔs⟩ / ‖Ĝ_jD_jΔs‖².

        1 where the model is right along the path; a saturating actuator gives less deeper in.
        """
        G = np.asarray(model.lifted, dtype=float)
        GD = np.matmul(G, self.direction[:, :, None])[:, :, 0]
        path = np.concatenate([model_base_output(model)[None], self.outputs])
        ds = np.diff(np.concatenate([[0.0], self.knots]))
        dy = np.diff(path, axis=0)
        pred = ds[:, None, None] * GD[None]
        power = np.sum(pred * pred, axis=2)
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(power > 0, np.sum(dy * pred, axis=2) / power, 1.0)

    def coordinate(self, inputs) -> np.ndarray:
        """``(M,)``: s_j = ⟨u_j − u_{0,j}, D_j⟩ / ‖D_j‖² of an input ``(M, N)``."""
        du = np.asarray(inputs, dtype=float) - self.base_input
        DD = np.sum(self.direction * self.direction, axis=1)
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(DD > 0, np.sum(du * self.direction, axis=1) / DD, 0.0)

    def surrogate(self, model, *, lifted=None, base_output=None, outputs=None, curvature: float = 0.0,
                  noise_std: float = 0.0, seed=None) -> SurrogatePlant:
        """The stand-in plant through these trials (:class:`~masilc.analysis.surrogate.SurrogatePlant`)."""
        G = np.asarray(model.lifted, dtype=float)
        return SurrogatePlant(G if lifted is None else lifted,
                              model_base_output(model) if base_output is None else base_output,
                              self.base_input, self.direction, self.knots,
                              self.outputs if outputs is None else outputs, tangent=G, curvature=curvature,
                              noise_std=noise_std, seed=seed)


def probe_path(plant, problem, end_input, *, knots=PROBE_KNOTS, input_limit: float | None = None) -> PathProbe | None:
    """Run the trials u_0 + s D, D = ``end_input`` − u_0, at the ``knots`` on ``plant`` (one trial each).

    With an input limit the path is shortened to stay within it: the knots
    scale by the largest s <= 1 with max |u_0 + s D| <= the limit.  None
    when D = 0 (the forecast does not move the input).

    Parameters
    ----------
    plant : Plant
    problem : ILCProblem
    end_input : array_like, shape (M, N)
    knots : sequence of float
        Increasing, in (0, 1].
    input_limit : float, optional

    Returns
    -------
    PathProbe or None
    """
    u0 = np.broadcast_to(np.asarray(problem.u0, dtype=float), np.shape(end_input)).copy()
    D = np.asarray(end_input, dtype=float) - u0
    if not np.any(D):
        return None
    reach = _reach(u0, D, input_limit)
    s = np.asarray(knots, dtype=float) * min(1.0, reach)
    if not s[0] > 0:
        return None
    Y = run_trials(plant, u0[None] + s[:, None, None] * D[None])
    return PathProbe(base_input=u0, direction=D, knots=s, outputs=np.asarray(Y, dtype=float), reach=reach)


def extend_probe(probe: PathProbe, plant, s: float) -> PathProbe:
    """``probe`` with one more trial at u_0 + s D (s within its reach, beyond its last knot)."""
    s = min(float(s), probe.reach)
    if not s > probe.knots[-1]:
        return probe
    y = run_trials(plant, (probe.base_input + s * probe.direction)[None])
    return dataclasses.replace(probe, knots=np.append(probe.knots, s),
                               outputs=np.concatenate([probe.outputs, np.asarray(y, dtype=float)]))


def _reach(u0, D, limit) -> float:
    """The largest s with max |u_0 + s D| <= limit (inf without a limit)."""
    if limit is None:
        return float("inf")
    with np.errstate(divide="ignore", invalid="ignore"):
        room = np.where(D > 0, (limit - u0) / D, np.where(D < 0, (-limit - u0) / D, np.inf))
    return float(max(np.min(room), 0.0))


@dataclass(frozen=True)
class StandIn:
    """The stand-in plants of a forecast: per agent the class that predicted the validation trial better.

    Two classes are fitted on the probe trials (:class:`PathProbe`):
    the model corrected along the probed path
    (:class:`~masilc.analysis.surrogate.SurrogatePlant`, exact at every probed
    trial) and the model behind a static input map
    (:class:`~masilc.analysis.input_map.InputMapPlant`, ψ_j fitted by
    :func:`~masilc.analysis.input_map.fit_input_map`).  The validation trial
    (u_1, y_1), which neither fit used, judges them: agent j takes the class
    with the smaller ‖ŷ_j(u_1) − y_{1,j}‖ (see :func:`make_stand_in`).

    Attributes
    ----------
    probe : PathProbe
    input_map : InputMap
    uses_map : ndarray of bool, shape (M,)
    misfit : ndarray, shape (2, M)
        ‖ŷ_j(u_1) − y_{1,j}‖ / ‖y_{1,j} − ŷ_{0,j}‖ of the path and of the input map (nan for an
        agent the validation trial did not move, and without one).
    spread : ndarray, shape (M,)
        The chosen class's relative error beyond the noise (as ε_j of
        :mod:`masilc.identification.model_error`) at the validation trial and at the probe trials left
        out of its fit, the larger; the band draws it as a gain error.
    """

    probe: PathProbe
    input_map: InputMap
    uses_map: np.ndarray
    misfit: np.ndarray
    spread: np.ndarray

    def plant(self, model, *, lifted=None, base_output=None, outputs=None, curvature: float = 0.5,
              noise_std: float = 0.0, seed=None):
        """A stand-in: the chosen class per agent, with ``lifted`` (default Ĝ) across the path, the base
        output and probed outputs given (default the measured ones; the input map is refitted on them)."""
        G = np.asarray(model.lifted, dtype=float)
        lifted = G if lifted is None else lifted
        y0 = model_base_output(model) if base_output is None else base_output
        path = self.probe.surrogate(model, lifted=lifted, base_output=y0, outputs=outputs, curvature=curvature)
        if not self.uses_map.any():
            return PerAgentPlant([path], np.zeros(G.shape[0], dtype=int), noise_std=noise_std, seed=seed)
        imap = self.input_map
        if outputs is not None:
            imap, _ = fit_input_map(G, y0, self.probe.base_input, self.probe.inputs, outputs,
                                    delta=model.delta)
        mapped = InputMapPlant(lifted, y0, self.probe.base_input, imap)
        return PerAgentPlant([path, mapped], self.uses_map.astype(int), noise_std=noise_std, seed=seed)

    def covers(self, inputs) -> float:
        """How far ``inputs`` ``(..., M, N)`` (e.g. every input of a forecast run) reach beyond what was
        probed, as the factor by which the last knot must grow to cover them (<= 1: covered).

        For an agent on the path, its largest coordinate s_j over the last knot; on the input map, the
        input values' reach from u_0 over the probed inputs' reach (up and down).
        """
        p = self.probe
        u = np.asarray(inputs, dtype=float).reshape(-1, *p.base_input.shape)
        s = np.max(np.stack([p.coordinate(x) for x in u]), axis=0) / p.knots[-1]
        centre = p.base_input.mean(axis=1)
        U = p.inputs
        with np.errstate(divide="ignore", invalid="ignore"):
            up = (u.max(axis=(0, 2)) - centre) / (U.max(axis=(0, 2)) - centre)
            down = (centre - u.min(axis=(0, 2))) / (centre - U.min(axis=(0, 2)))
        mapped = np.nan_to_num(np.maximum(up, down), nan=0.0, posinf=np.inf, neginf=0.0)
        return float(np.max(np.where(self.uses_map, mapped, s)))


@blas_threads()
def make_stand_in(model, probe: PathProbe, trial=None, noise_std: float = 0.0) -> StandIn:
    """Fit both stand-in classes on ``probe`` and choose per agent by the validation ``trial`` (u_1, y_1).

    An agent the validation trial moved by more than its noise (‖y_{1,j} − ŷ_{0,j}‖² beyond the
    chi-square bound of two noisy measurements) is judged by its own change; the others take the class that
    predicted the moved agents' changes better in sum (the input map where none moved, or without a
    validation trial: it holds off the path, the path's correction does not).  The spread is the larger of
    two relative errors beyond the noise: the chosen class's at the validation trial (a moved agent) and its
    error at each probe trial but the last when fitted without that trial (:func:`_left_out_error`).
    """
    G = np.asarray(model.lifted, dtype=float)
    y0 = model_base_output(model)
    delta = model.delta
    imap, _ = fit_input_map(G, y0, probe.base_input, probe.inputs, probe.outputs, delta=delta)
    M, N = G.shape[:2]
    floor = 2.0 * noise_std ** 2 * chi_square_factor(N)      # E|r|^2 per sample of two noisy measurements, bound
    if trial is None:
        uses_map = np.ones(M, dtype=bool)
        return StandIn(probe, imap, uses_map, np.full((2, M), np.nan),
                       _left_out_error(model, probe, uses_map, floor))
    u1, y1 = (np.asarray(x, dtype=float) for x in trial)
    path = probe.surrogate(model, curvature=0.5)
    mapped = InputMapPlant(G, y0, probe.base_input, imap)
    residuals = [c.noise_free_outputs(u1[None])[0] - y1 for c in (path, mapped)]
    size = np.linalg.norm(y1 - y0, axis=1)
    moved = size ** 2 > N * floor
    with np.errstate(divide="ignore", invalid="ignore"):
        misfit = np.stack([np.where(moved, np.linalg.norm(r, axis=1) / size, np.nan) for r in residuals])
    pooled = [float(np.sum(np.linalg.norm(r[moved], axis=1) ** 2)) for r in residuals]
    uses_map = np.where(moved, misfit[1] < misfit[0], not (moved.any() and pooled[0] < pooled[1]))
    r = np.where(uses_map[:, None], residuals[1], residuals[0])
    excess = np.maximum(np.mean(r * r, axis=1) - floor, 0.0)
    rms = np.sqrt(np.mean((y1 - y0) ** 2, axis=1))
    with np.errstate(divide="ignore", invalid="ignore"):
        validated = np.where(moved, np.sqrt(excess) / rms, 0.0)
    spread = np.maximum(validated, _left_out_error(model, probe, uses_map, floor))
    return StandIn(probe, imap, uses_map, misfit, spread)


def _left_out_error(model, probe: PathProbe, uses_map, floor: float) -> np.ndarray:
    """``(M,)``: the largest relative error beyond the noise at probe trial i (every one but the last) of the
    class ``uses_map`` chooses, fitted on the other probe trials: its error between the trials it was fitted
    on, where the runs it stands in for go."""
    G = np.asarray(model.lifted, dtype=float)
    y0 = model_base_output(model)
    M = G.shape[0]
    worst = np.zeros(M)
    for i in range(probe.trials - 1):
        keep = np.arange(probe.trials) != i
        rest = dataclasses.replace(probe, knots=probe.knots[keep], outputs=probe.outputs[keep])
        u = probe.inputs[i][None]
        pred = rest.surrogate(model).noise_free_outputs(u)[0]
        if np.any(uses_map):
            imap, _ = fit_input_map(G, y0, rest.base_input, rest.inputs, rest.outputs,
                                    delta=model.delta)
            pred = np.where(uses_map[:, None], InputMapPlant(G, y0, rest.base_input, imap).noise_free_outputs(u)[0],
                            pred)
        r = pred - probe.outputs[i]
        rms = np.sqrt(np.mean((probe.outputs[i] - y0) ** 2, axis=1))
        with np.errstate(divide="ignore", invalid="ignore"):
            rel = np.where(rms ** 2 > floor, np.sqrt(np.maximum(np.mean(r * r, axis=1) - floor, 0.0)) / rms, 0.0)
        worst = np.maximum(worst, rel)
    return worst
