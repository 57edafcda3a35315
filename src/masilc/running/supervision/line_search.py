"""The line search in the trial domain: the factor on the law's step, halved, grown back and restarted.

A worse trial is taken back: the next input is the best input so far plus
half the previous step, at most ``max_halvings`` times in a row.  A trial
that is not worse but delivered less than half the decrease the model
promised is kept, and while no trial improves on the best the step is
halved for the next ones (a trust region, :meth:`LineSearch.narrow`); a
trial that improves, or was predicted, doubles the step back, up to the
law's own (:meth:`LineSearch.grow`).  With an identified Ĝ a step is also
halved before it is sent while the model predicts it worse than the best
trial (the ``precheck``; no trial spent, :meth:`LineSearch.halve_while`).
"""

from __future__ import annotations

__all__ = ["LineSearch"]


class LineSearch:
    """The factor ``scale`` on the law's step and the ``halvings`` in a row since the last progress.

    Parameters
    ----------
    max_halvings : int
        Halvings in a row before the line search is exhausted.

    Examples
    --------
    >>> s = LineSearch(2)
    >>> s.halve(); s.halve(); s.scale, s.exhausted
    (0.25, True)
    >>> s.grow(); s.scale
    0.5
    """

    def __init__(self, max_halvings: int):
        self.max_halvings = int(max_halvings)
        self.scale = 1.0          # the line search's factor on the law's step
        self.halvings = 0         # halvings in a row since the last kept trial

    @property
    def exhausted(self) -> bool:
        """True once ``max_halvings`` halvings in a row are used up."""
        return self.halvings >= self.max_halvings

    def halve(self) -> None:
        """A failed step: half the step, one halving more."""
        self.halvings += 1
        self.scale /= 2.0

    def grow(self) -> None:
        """A trial that improved or was predicted: double the step, up to the law's own."""
        self.scale = min(1.0, 2.0 * self.scale)

    def narrow(self) -> None:
        """A kept trial that delivered less than the model promised: half the step, down to 2^-max_halvings."""
        self.scale = max(self.scale / 2.0, 2.0 ** -self.max_halvings)

    def progress(self) -> None:
        """A trial that improved on the best: the halvings start afresh."""
        self.halvings = 0

    def restart(self) -> None:
        """A new law, model or yardstick: the law's own step, no halvings."""
        self.halvings, self.scale = 0, 1.0

    def halve_while(self, too_far, u, m, candidate, value):
        """From the input ``u`` whose predicted measure is ``m``, halve while ``too_far(m)`` and halvings are
        left; ``candidate(scale)`` gives the input at a scale, ``value(u)`` the predicted measure of an input.
        Returns ``(u, m, halvings taken)``."""
        halved = 0
        while too_far(m) and not self.exhausted:
            self.halve()
            halved += 1
            u = candidate(self.scale)
            m = value(u)
        return u, m, halved
