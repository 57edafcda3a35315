"""The options of one run: :class:`RunOptions`.

What :func:`masilc.run` and :class:`masilc.Campaign` do with the trials
they get (how many iterations, when to stop early, what to compute, keep
and stream), apart from what the run is made of (problem, plant, law,
identification, safeguards, network, supervision).  The options are
validated where they are made, so a bad one is refused, with its field
named, before any trial.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

import numpy as np

from masilc._validation import describe, finite_real, json_data, positive_int
from masilc.errors import MasilcError
from masilc.running.store import check_keep

__all__ = ["RunOptions"]


@dataclass(frozen=True)
class RunOptions:
    """The options of a run (:func:`masilc.run`, :class:`masilc.Campaign`).

    Parameters
    ----------
    iterations : int
        K >= 0 learning updates at most (each one plant trial, after the
        identification and iteration 0).
    tolerance : float, optional
        Stop early once max_{j,t} |e_{j,k}(t)| (measured) <= tolerance.
    analysis : bool
        Compute the convergence figures (Theorem 2, eq. 3.20) from the identified data.
    metadata : dict, optional
        Extra JSON-able facts stored in the history (a copy is kept).
    keep : "all", "last", "none" or int
        Which iterations' full signals the history keeps (summaries are
        always kept; :mod:`masilc.running.store`).
    stream : path, optional
        A new folder to stream every iteration's signals to as the run goes.
    allow_large : bool
        Run even if the estimated peak memory (:mod:`masilc.running.budget`)
        exceeds what this machine has (:func:`masilc.run` only).
    retries : int
        Further attempts at a failed trial (:meth:`masilc.Campaign.run_batch`).

    Examples
    --------
    >>> RunOptions(iterations=30, tolerance=1e-6).iterations
    30
    >>> RunOptions(keep="some")
    Traceback (most recent call last):
    ...
    masilc.errors.MasilcError: options.keep: expected 'all', 'last', 'none' or an integer k >= 1 (every k-th iteration), got 'some'
    """

    iterations: int = 40
    tolerance: float | None = None
    analysis: bool = True
    metadata: dict = field(default_factory=dict)
    keep: object = "all"
    stream: object = None
    allow_large: bool = False
    retries: int = 0

    def __post_init__(self):
        set_ = object.__setattr__
        set_(self, "iterations", positive_int(self.iterations, "options.iterations K", minimum=0))
        if self.tolerance is not None:
            set_(self, "tolerance", finite_real(self.tolerance, "options.tolerance", nonnegative=True))
        for name in ("analysis", "allow_large"):
            value = getattr(self, name)
            if not isinstance(value, (bool, np.bool_)):
                raise MasilcError(f"options.{name}: expected True or False, got {describe(value)}")
            set_(self, name, bool(value))
        metadata = {} if self.metadata is None else self.metadata
        if not isinstance(metadata, dict):
            raise MasilcError(f"options.metadata: expected a dict, got {describe(metadata)}")
        json_data(metadata, "options.metadata")
        set_(self, "metadata", dict(metadata))
        try:
            set_(self, "keep", check_keep(self.keep))
        except MasilcError as exc:
            raise MasilcError(f"options.{exc}") from None
        if self.stream is not None and not isinstance(self.stream, (str, os.PathLike)):
            raise MasilcError(f"options.stream: expected a folder path, got {describe(self.stream)}")
        set_(self, "retries", positive_int(self.retries, "options.retries", minimum=0))
