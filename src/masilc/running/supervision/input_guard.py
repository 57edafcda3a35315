"""The input guard: no input beyond ``input_limit`` is sent, at any agent; a step is cut to the limit.

A step Δu_j of the law (times the line search's scale) that would pass
the limit L is neither sent nor stopped: it is cut, per agent, in two
parts (:func:`limited_step`).

* Samples whose input sits at the limit where the step pushes further
  out (an active bound, :func:`pushing_at_limit`) are **held** at ±L:
  their part of the step is dropped.  This is the projection of the step
  onto the box |u| <= L at those samples (the tangent cone of the box at
  u); without it one such sample would make every other sample of the
  agent hold too.
* The rest, d_j, is **scaled** by s_j, the largest factor in [0, 1] that
  keeps |u_j(t) + s_j d_j(t)| <= L at every t (:func:`largest_steps`),
  exactly in floating point.

The inputs a step starts from were sent, so they are within the box
(u_0 and the identification's inputs are checked before they are sent);
the box is convex and fl(u + fl(c · d)) is monotone in c, so every
shorter step along the same direction (the line search's, the trust
region's factors in [0, 1]) stays within it too, to the last bit.  An
agent none of whose samples can move holds its input; the run stops with
reason ``"input_limit"`` only when no agent that the law would move can.

Distributed: the held samples and s_j need only agent j's own u_j and
Δu_j.  What every agent must know alike is two bits per step: whether
any agent's step was cut (the decision recorded) and whether any agent
still moves (the stop when a step was cut and none does; the trust
region's "any agent moves" otherwise).  They travel in the one
max-consensus the step is checked with anyway, with the bit that says
whether any agent's step is not finite (:meth:`LimitedStep.flags`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["LimitedStep", "limited_step", "largest_steps", "pushing_at_limit", "input_violation"]

#: An input within this fraction of the limit from it sits at the limit (a scaled step puts its binding
#: sample there up to rounding).
AT_LIMIT = 2.0 ** -40


@dataclass
class LimitedStep:
    """A law's step cut to the input limit, for the rows held (:func:`limited_step`).

    Attributes
    ----------
    direction : ndarray, shape (R, N)
        The law's step Δu with the held samples' part dropped.
    factors : ndarray, shape (R,)
        s_j in [0, 1], per row, on ``scale · direction``.
    held : ndarray of bool, shape (R, N)
        The samples held at ±L.
    cut : bool
        Whether any row's step is not the line search's own (a sample held, or s_j < 1).
    moves : bool
        Whether any row's step is not zero.
    """

    direction: np.ndarray
    factors: np.ndarray
    held: np.ndarray
    cut: bool
    moves: bool

    def step(self, scale: float) -> np.ndarray:
        """The step sent at the line search's ``scale`` (at most the one the factors were taken at):
        s_j · (scale · direction_j), computed in this order (module doc: it keeps the limit exactly)."""
        return self.factors[:, None] * (scale * self.direction)

    def flags(self, non_finite: bool) -> list[float]:
        """What the rows held contribute to the step's max-consensus: [not finite, cut, moves]."""
        return [float(non_finite), float(self.cut), float(self.moves)]


def limited_step(u, du, scale: float, limit: float | None) -> LimitedStep:
    """The step ``scale · du`` from ``u`` (both ``(R, N)``, ``du`` finite) cut to ``|u| <= limit`` (module doc).

    Examples
    --------
    >>> s = limited_step(np.array([[10.0, 0.0, 6.0]]), np.array([[1.0, 4.0, -1.0]]), 1.0, 10.0)
    >>> s.held.tolist(), s.factors.tolist(), (np.array([[10.0, 0.0, 6.0]]) + s.step(1.0)).tolist()
    ([[True, False, False]], [1.0], [[10.0, 4.0, 5.0]])
    """
    u = np.asarray(u, dtype=float)
    du = np.asarray(du, dtype=float)
    if limit is None:
        return LimitedStep(du, np.ones(u.shape[0]), np.zeros(u.shape, dtype=bool), False, bool(np.any(scale * du)))
    held = pushing_at_limit(u, du, limit)
    direction = np.where(held, 0.0, du)
    step = scale * direction
    factors = largest_steps(u, step, limit)
    free = np.any(step != 0, axis=1)
    cut = bool(held.any() or np.any(factors[free] < 1.0))
    return LimitedStep(direction, factors, held, cut, bool(np.any(free & (factors > 0))))


def largest_steps(u, du, limit: float) -> np.ndarray:
    """``(R,)``: per row j, the largest s_j in [0, 1] with |u_j(t) + s_j du_j(t)| <= ``limit`` at every t.

    Parameters
    ----------
    u : ndarray, shape (R, N)
        The inputs the step starts from (within the box; a row beyond it gets 0 where its step does not
        lead back inside).
    du : ndarray, shape (R, N)
        The step, finite.
    limit : float
        L > 0.

    Notes
    -----
    Where du_j(t) > 0 the bound reached is +L, at s = (L − u_j(t)) / du_j(t); where du_j(t) < 0 it is −L, at
    s = (L + u_j(t)) / |du_j(t)|; s_j is the least of these and 1.  In floating point u_j + s_j du_j may
    round past L by an ulp: s_j is then the largest factor below it that fits in floating point (by
    bisection), so that the input sent keeps |u| <= L exactly.

    Examples
    --------
    >>> largest_steps(np.array([[0.0, 5.0]]), np.array([[2.0, 10.0]]), 10.0)
    array([0.5])
    """
    u = np.asarray(u, dtype=float)
    d = np.asarray(du, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        room = np.where(d > 0, limit - u, limit + u)        # distance to the bound the step heads for
        ratio = np.where(d != 0, room / np.abs(d), np.inf)
    s = np.clip(np.min(ratio, axis=1, initial=np.inf), 0.0, 1.0)

    def fits(j, x):
        return bool(np.all(np.abs(u[j] + x * d[j]) <= limit))

    past = np.any(np.abs(u + s[:, None] * d) > limit, axis=1) & (s > 0)
    for j in np.flatnonzero(past):
        # rounded past the limit: the largest s that fits in floating point, by bisection on [0, s_j]
        # (fl(u + fl(s d)) is monotone in s, so the s that fit are an interval from 0)
        lo, hi = 0.0, float(s[j])
        for _ in range(64):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if fits(j, mid) else (lo, mid)
        s[j] = lo
    return s


def pushing_at_limit(u, du, limit: float) -> np.ndarray:
    """``(R, N)`` bool: the samples whose input ``u`` sits at ±``limit`` (within :data:`AT_LIMIT` of it) and
    whose step ``du`` pushes it further out.

    Examples
    --------
    >>> pushing_at_limit(np.array([[10.0, 10.0, 3.0]]), np.array([[1.0, -1.0, 1.0]]), 10.0)
    array([[ True, False, False]])
    """
    u = np.asarray(u, dtype=float)
    d = np.asarray(du, dtype=float)
    edge = limit * (1.0 - AT_LIMIT)
    return ((u >= edge) & (d > 0)) | ((u <= -edge) & (d < 0))


def input_violation(guard, shared, u) -> str | None:
    """Why ``u`` ``(R, N)`` may not be sent (the input limit), for any agent: the rows held, or another agent's.

    ``guard`` is the run's Safeguards, ``shared`` the :class:`~.shared.SharedNumbers` of the rows held.
    """
    detail = guard.input_violation(u)
    if guard.input_limit is None:    # nothing to check, here or at any agent
        return detail
    if shared.max([float(detail is not None)])[0] and detail is None:
        detail = f"an input of another agent exceeds input_limit {guard.input_limit:g}"
    return detail
