"""A strictly convex quadratic programme under box constraints, by a primal active-set method.

    minimise  ½ xᵀ H x − bᵀ x    subject to  l <= x <= u,

with H symmetric positive definite ``(n, n)``.  The solution is unique and
satisfies the KKT conditions: with the gradient g = H x − b, every free
x_i (l_i < x_i < u_i) has g_i = 0, every x_i at its lower bound g_i >= 0
and every x_i at its upper bound g_i <= 0.

:func:`box_qp` starts from the unconstrained minimiser H⁻¹b (an inverse
given once serves every call with the same H); when it lies in the
box it is the answer, with no further work.  Otherwise, from its
projection onto the box, the working set W holds the variables fixed at a
bound; each iteration minimises over the free variables with W fixed
(one solve with the free block of H), moves towards that minimiser as far
as the box allows (fixing the variable that blocks the move), and, once
the free minimiser is feasible, releases the bound whose multiplier has
the wrong sign.  Every step lowers the objective, so no working set
repeats and the method ends after finitely many iterations (in practice
a few per active bound).
"""

from __future__ import annotations

import numpy as np

__all__ = ["box_qp", "BoxQPNotConverged"]


class BoxQPNotConverged(RuntimeError):
    """The active-set iterations did not end within their cap (a caller may fall back to another solver)."""


def box_qp(H, b, lower, upper, *, inverse=None, max_iter: int | None = None, tol: float = 1e-12,
           primal_dual: bool = True) -> np.ndarray:
    """The minimiser of ½ xᵀHx − bᵀx on the box lower <= x <= upper (see the module doc).

    Parameters
    ----------
    H : ndarray, shape (n, n)
        Symmetric positive definite.
    b : ndarray, shape (n,)
    lower, upper : ndarray, shape (n,)
        lower <= upper (entries may be ±inf).
    inverse : ndarray, shape (n, n), optional
        H⁻¹, to find the unconstrained minimiser with one product instead of a solve.
    max_iter : int, optional
        Cap on the active-set iterations (default 4 n + 10).
    tol : float
        Relative tolerance of the feasibility and multiplier tests.
    primal_dual : bool
        Try the primal-dual active sets first (False: the primal active-set method alone).

    Returns
    -------
    ndarray, shape (n,)

    Raises
    ------
    BoxQPNotConverged
        If the cap is reached.
    """
    H = np.asarray(H, dtype=float)
    b = np.asarray(b, dtype=float)
    lo = np.asarray(lower, dtype=float)
    hi = np.asarray(upper, dtype=float)
    n = b.shape[0]
    if inverse is not None:
        x = np.asarray(inverse, dtype=float) @ b
    else:
        x = np.linalg.solve(H, b)
    scale = max(float(np.max(np.abs(x))) if n else 0.0, 1e-300)
    slack = tol * scale
    if np.all(x >= lo - slack) and np.all(x <= hi + slack):
        return np.clip(x, lo, hi)
    if primal_dual:
        solved, x = _primal_dual(H, b, lo, hi, x, tol)
        if solved:
            return x
    x = np.clip(x, lo, hi)
    at_lo = x <= lo
    at_hi = (x >= hi) & ~at_lo
    gscale = max(float(np.max(np.abs(b))) if n else 0.0, float(np.max(np.abs(H))) * scale, 1e-300)
    cap = 4 * n + 10 if max_iter is None else int(max_iter)
    for _ in range(cap):
        fixed = at_lo | at_hi
        free = ~fixed
        if np.any(free):
            rhs = b[free] - H[np.ix_(free, fixed)] @ x[fixed]
            target = np.linalg.solve(H[np.ix_(free, free)], rhs)
            xf = x[free]
            step = target - xf
            # the longest move towards the free minimiser that stays in the box
            with np.errstate(divide="ignore", invalid="ignore"):
                to_lo = np.where(step < 0, (lo[free] - xf) / step, np.inf)
                to_hi = np.where(step > 0, (hi[free] - xf) / step, np.inf)
            ratio = np.minimum(to_lo, to_hi)
            alpha = float(np.min(ratio)) if ratio.size else np.inf
            if alpha < 1.0:
                idx = np.flatnonzero(free)
                i = int(np.argmin(ratio))
                x[free] = xf + max(alpha, 0.0) * step
                blocked = idx[i]
                if step[i] < 0:
                    x[blocked], at_lo[blocked] = lo[blocked], True
                else:
                    x[blocked], at_hi[blocked] = hi[blocked], True
                continue
            x[free] = target
        g = H @ x - b
        # a bound whose multiplier has the wrong sign: releasing it lowers the objective
        wrong = np.where(at_lo, -g, 0.0) + np.where(at_hi, g, 0.0)
        i = int(np.argmax(wrong))
        if wrong[i] <= tol * gscale:
            return np.clip(x, lo, hi)
        at_lo[i] = at_hi[i] = False
    raise BoxQPNotConverged(f"box-constrained QP: no solution within {cap} active-set iterations (n = {n})")


def _primal_dual(H, b, lo, hi, x, tol):
    """Primal-dual active sets from the unconstrained minimiser x: (True, solution) or (False, last iterate)."""
    n = b.shape[0]
    lam = np.zeros(n)
    seen = set()
    gslack = tol * max(float(np.abs(b).max()) if n else 0.0, 1e-300)
    for _ in range(n + 2):
        trial = x + lam
        at_lo, at_hi = trial < lo, trial > hi
        key = (at_lo.tobytes(), at_hi.tobytes())
        if key in seen:
            return False, x
        seen.add(key)
        fixed = at_lo | at_hi
        x = np.where(at_lo, lo, np.where(at_hi, hi, x))
        free = ~fixed
        if free.any():
            rows = H[free]     # one copy of the free rows for both (the product keeps its layout, and so its BLAS path)
            x[free] = np.linalg.solve(rows[:, free], b[free] - rows[:, fixed] @ x[fixed])
        lam = np.where(fixed, b - H @ x, 0.0)
        # the KKT point: free variables in the box, multipliers of the right sign
        slack = tol * max(float(np.abs(x).max()), 1e-300)
        xf = x[free]
        if ((xf >= lo[free] - slack).all() and (xf <= hi[free] + slack).all()
                and (lam[at_lo] <= gslack).all() and (lam[at_hi] >= -gslack).all()):
            return True, np.clip(x, lo, hi)
    return False, x
