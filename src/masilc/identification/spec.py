"""The ``[identification]`` table of a scenario file.

::

    [identification]
    method = "n-step"      # "n-step" (the paper's, default) | "comb" | "random" | "none" | "auto"
    delta = 10.0           # δ > 0, a number or N numbers: the maximum allowable control deviation
    repeats = 1            # Q (n-step, comb, random)
    spacing = 8            # comb: L, 1 <= L <= N (L + 1 trials per experiment)
    trials = 12            # random: R perturbed trials;  bandwidth = w <= R;  seed = 0
    refine = "none"        # "none" | "rls" | "broyden": refine the model from the learning trials
    forgetting = 1.0       # rls: forgetting factor in (0, 1]

``auto`` takes only ``delta`` (the allowed deviation; it decides the
rest from what it measures) and ``refine`` (default: auto decides).
Keys that are not parameters of the chosen method are refused, so a typo
never runs silently with a default.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from masilc.identification.comb import CombDesign, RandomDesign
from masilc.identification.design import DESIGNS, NStepDesign, NoDesign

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
    """A validated ``[identification]`` table.

    Attributes
    ----------
    method : str
    design : object
        The design (NStepDesign, CombDesign, RandomDesign, NoDesign or AutoDesign).
    delta : ndarray, shape (N,)
    repeats : int
    refine : str or None
        "none", "rls", "broyden", or None (auto decides).
    forgetting : float
    """

    method: str
    design: object
    delta: np.ndarray
    repeats: int
    refine: str | None
    forgetting: float = 1.0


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
    if forgetting < 1 and refine == "broyden":
        raise error("identification.forgetting", "applies to refine = 'rls' (a weighted least-squares fit of all trials); the Broyden update fits the last trial only, with no weighted past to forget")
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
        from masilc.identification.auto import AutoDesign

        design = AutoDesign(delta=delta)
    return IdentificationSpec(method=method, design=design, delta=delta, repeats=repeats, refine=refine,
                              forgetting=forgetting)

