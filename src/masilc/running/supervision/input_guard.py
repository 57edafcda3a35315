"""The input guard: no input beyond ``input_limit`` is sent, at any agent.

Each agent checks its own rows (:meth:`~masilc.problem.Safeguards.input_violation`);
whether any agent's input passes the limit is one shared bit (a
max-consensus), so that every agent takes the same decision.
"""

from __future__ import annotations

__all__ = ["input_violation"]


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
