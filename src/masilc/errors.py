"""Exception types of masilc.

Every error that masilc raises for bad input or for a violated assumption
of the method is a :class:`MasilcError`, a subclass of :class:`ValueError`,
so callers can catch either.
"""

from __future__ import annotations

__all__ = ["MasilcError", "AssumptionError", "IdentificationError", "ConvergenceWarning", "FigureWarning"]


class MasilcError(ValueError):
    """Bad input to masilc: a wrong shape, a non-finite value, a bad option."""


class AssumptionError(MasilcError):
    """A standing assumption of the method does not hold (e.g. Assumption 1)."""


class IdentificationError(AssumptionError):
    """Identified IOCPs that violate Assumption 2 (zero, near zero, or sign changes).

    The learning gain of eqs. 3.14/4.16 is the reciprocal of the identified
    IOCP, so such an estimate would make the gain blow up.
    """


class ConvergenceWarning(UserWarning):
    """Learning will not behave as the paper's condition suggests (e.g. not monotone)."""


class FigureWarning(UserWarning):
    """A figure could not be drawn; the results it would show are written all the same."""
