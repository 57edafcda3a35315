"""How a run identifies its model: :class:`IdentificationSpec`, and the ``[identification]`` table.

The spec is the one identification argument of :func:`masilc.run` and
:class:`masilc.Campaign`; a scenario file gives one with its table::

    [identification]
    method = "n-step"      # "n-step" (the paper's, default) | "comb" | "random" | "none" | "auto"
    delta = 10.0           # δ > 0, a number or N numbers: the maximum allowable control deviation
    repeats = 1            # Q (n-step, comb, random)
    spacing = 8            # comb: L, 1 <= L <= N (L + 1 trials per experiment)
    trials = 12            # random: R perturbed trials;  bandwidth = w <= R;  seed = 0
    refine = "none"        # "none" | "rls" | "broyden": refine the model from the learning trials
    forgetting = 1.0       # in (0, 1]: below 1, trial k - i weighs forgetting^i (a plant that drifts)

``auto`` takes only ``delta`` (the allowed deviation; it decides the
rest from what it measures) and ``refine`` (default: auto decides).
Keys that are not parameters of the chosen method are refused, so a typo
never runs silently with a default.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from masilc._validation import describe, finite_real, positive_int
from masilc.errors import MasilcError
from masilc.identification.comb import CombDesign, RandomDesign
from masilc.identification.design import DESIGNS, NStepDesign, NoDesign
from masilc.identification.model import DEFAULT_BATCH_MEMORY, DEFAULT_MEMORY, lifted_kept

__all__ = ["IdentificationSpec", "parse_identification", "REFINE"]

#: Online refinement modes.
REFINE = ("none", "rls", "broyden")

_KEYS = {
    "n-step": {"repeats"},
    "comb": {"spacing", "repeats"},
    "random": {"trials", "bandwidth", "repeats", "seed"},
    "none": set(),
    "auto": set(),
}
_COMMON = {"method", "delta", "refine", "forgetting"}


@dataclass(frozen=True)
class IdentificationSpec:
    """How a run identifies its model: the design, the refinement and the memory it may use.

    The one identification argument of :func:`masilc.run` and
    :class:`masilc.Campaign` (a validated ``[identification]`` table is one,
    :func:`parse_identification`).  Without a ``design``, the paper's
    N-step design (eq. 3.6, Theorem 3; Remark 4) with ``delta`` and ``repeats``.

    Parameters
    ----------
    design : object, optional
        A design of :mod:`masilc.identification.design` (NStepDesign,
        CombDesign, RandomDesign, NoDesign or AutoDesign, or one of the same
        protocol: ``method`` and ``session(u0)``); give ``delta`` and
        ``repeats`` to the design itself, not beside it.
    delta : float or array_like, optional
        δ of the N-step design when no ``design`` is given (default 1.0):
        a number, N numbers or an (M, N) array, every value > 0.
    repeats : int, optional
        Q of the N-step design when no ``design`` is given (default 1).
    refine : {"none", "rls", "broyden"} or None
        Refine the model from the learning trials (the law is wrapped in
        :class:`~masilc.laws.adaptive.AdaptiveLaw` by the run); None lets
        the design ``auto`` decide.
    forgetting : float
        Forgetting factor λ of the refinement, in (0, 1]: below 1 the refinement weighs trial k − i by
        λ^i with a bounded covariance (stabilised forgetting, :mod:`masilc.identification.online`).
    lifted : "auto", "full", "none" or int
        How much of the identified Ĝ_j (eq. 3.1) to keep when the law or the
        analysis uses it ("auto": all of it if it fits ``memory``/2, else a band
        of that lag).
    memory : int
        Bytes the retained estimate may take (default 1 GiB).
    batch_memory : int
        Bytes for one batch of identification trials (default 256 MiB).

    Attributes
    ----------
    delta : float or ndarray, or None
        The design's δ (None for ``none``).
    repeats : int
        The design's Q (1 for designs without repeats).

    Examples
    --------
    >>> IdentificationSpec(delta=0.5, repeats=3).design
    NStepDesign(delta=0.5, repeats=3)
    >>> IdentificationSpec(memory=0)
    Traceback (most recent call last):
    ...
    masilc.errors.MasilcError: identification.memory: must be >= 1, got 0
    """

    design: object = None
    delta: object = None
    repeats: int | None = None
    refine: str | None = "none"
    forgetting: float = 1.0
    lifted: object = "auto"
    memory: int = DEFAULT_MEMORY
    batch_memory: int = DEFAULT_BATCH_MEMORY

    def __post_init__(self):
        design = self.design
        if design is None:
            delta = 1.0 if self.delta is None else self.delta
            design = NStepDesign(delta=delta, repeats=1 if self.repeats is None else self.repeats)
        else:
            method = getattr(design, "method", None)
            if not isinstance(method, str) or not callable(getattr(design, "session", None)):
                raise MasilcError("identification.design: expected a design (a method name and a session(u0); "
                                  f"masilc.identification.design), got {describe(design)}")
            for name in ("delta", "repeats"):
                if getattr(self, name) is not None:
                    raise MasilcError(f"identification.{name}: given beside a design; give it to the design "
                                      f"({type(design).__name__}) instead")
        object.__setattr__(self, "design", design)
        object.__setattr__(self, "delta", getattr(design, "delta", None))
        object.__setattr__(self, "repeats", int(getattr(design, "repeats", 1)))
        if self.refine is not None and (not isinstance(self.refine, str) or self.refine not in REFINE):
            raise MasilcError(f"identification.refine: expected one of {', '.join(REFINE)} or None, "
                              f"got {describe(self.refine)}")
        if self.method == "none" and self.refine not in (None, "none"):
            raise MasilcError("identification.refine: method 'none' has no model to refine")
        forgetting = finite_real(self.forgetting, "identification.forgetting", positive=True)
        if forgetting > 1:
            raise MasilcError(f"identification.forgetting: must be in (0, 1], got {forgetting}")
        object.__setattr__(self, "forgetting", forgetting)
        try:
            lifted_kept(self.lifted, 1, 2, DEFAULT_MEMORY)
        except MasilcError as exc:
            raise MasilcError(f"identification.{exc}") from None
        for name in ("memory", "batch_memory"):
            object.__setattr__(self, name, positive_int(getattr(self, name), f"identification.{name}",
                                                           minimum=1, maximum=2**62))

    @property
    def method(self) -> str:
        """The design's method (``design.method``): "n-step", "comb", "random", "none", "auto" for masilc's own."""
        return self.design.method


def parse_identification(table: dict, horizon: int, error: Callable[[str, str], Exception], *,
                         number: Callable, integer: Callable) -> IdentificationSpec:
    """Validate an ``[identification]`` table (a dict as tomllib gives it).

    Parameters
    ----------
    table : dict
    horizon : int
        N.
    error : callable
        ``error(field, message)`` returns the exception to raise (it names the file).
    number, integer : callable
        The scenario reader's validators ``number(value, field, positive=...)`` and
        ``integer(value, field, minimum)``.
    """
    if not isinstance(table, dict):
        raise error("identification", "expected a table")
    method = table.get("method", "n-step")
    if not isinstance(method, str) or method not in DESIGNS:
        raise error("identification.method", f"expected one of {', '.join(DESIGNS)}, got {method!r}")
    allowed = _COMMON | _KEYS[method]
    unknown = sorted(set(table) - allowed)
    if unknown:
        other = [m for m, keys in _KEYS.items() if unknown[0] in keys]
        if other:
            raise error(f"identification.{unknown[0]}",
                        f"not a parameter of method {method!r} (it is one of method {other[0]!r})")
        raise error(f"identification.{unknown[0]}", f"unknown key (allowed: {', '.join(sorted(allowed))})")
    if method == "none" and "delta" in table:
        raise error("identification.delta", "method 'none' runs no identification trial; remove delta")
    delta = table.get("delta", 1.0)
    field = "identification.delta"
    if isinstance(delta, list):
        if len(delta) != horizon:
            raise error(field, f"expected {horizon} numbers, got {len(delta)}")
        delta = np.array([number(v, f"{field}[{i}]") for i, v in enumerate(delta)], dtype=float)
        if np.any(delta <= 0):
            raise error(field, f"every value must be > 0, got {delta[delta <= 0][0]}")
    else:
        delta = np.full(horizon, number(delta, field, positive=True))
    repeats = integer(table.get("repeats", 1), "identification.repeats", 1)
    refine = table.get("refine", None if method == "auto" else "none")
    if refine is not None and (not isinstance(refine, str) or refine not in REFINE):
        raise error("identification.refine", f"expected one of {', '.join(REFINE)}, got {refine!r}")
    if method == "none" and refine not in (None, "none"):
        raise error("identification.refine", "method 'none' has no model to refine")
    forgetting = number(table.get("forgetting", 1.0), "identification.forgetting", positive=True)
    if forgetting > 1:
        raise error("identification.forgetting", f"must be in (0, 1], got {forgetting}")
    if forgetting < 1 and refine == "none":
        raise error("identification.forgetting", "applies to a refinement from the learning trials (refine = "
                    "\"rls\" or \"broyden\"); with refine = \"none\" there is nothing to forget")
    if method == "n-step":
        design = NStepDesign(delta=delta, repeats=repeats)
    elif method == "comb":
        if "spacing" not in table:
            raise error("identification.spacing", "required for method 'comb' (the comb spacing L)")
        L = integer(table["spacing"], "identification.spacing", 1)
        if L > horizon:
            raise error("identification.spacing", f"must be <= N = {horizon}, got {L}")
        design = CombDesign(spacing=L, delta=delta, repeats=repeats)
    elif method == "random":
        if "trials" not in table:
            raise error("identification.trials", "required for method 'random' (R perturbed trials)")
        R = integer(table["trials"], "identification.trials", 1)
        w = None
        if "bandwidth" in table:
            w = integer(table["bandwidth"], "identification.bandwidth", 1)
            if w > min(R, horizon):
                raise error("identification.bandwidth", f"must be <= min(trials, N) = {min(R, horizon)}, got {w}")
        seed = integer(table.get("seed", 0), "identification.seed", 0)
        design = RandomDesign(trials=R, bandwidth=w, delta=delta, repeats=repeats, seed=seed)
    elif method == "none":
        design = NoDesign()
    else:
        from masilc.identification.auto import AutoDesign   # start-up: the auto design is loaded only for method auto

        design = AutoDesign(delta=delta)
    return IdentificationSpec(design=design, refine=refine, forgetting=forgetting)

