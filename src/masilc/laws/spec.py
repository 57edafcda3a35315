"""The ``[law]`` table of a scenario file.

::

    [law]
    kind = "paper"         # paper | p-type | pd-type | gradient | norm-optimal | constrained | momentum | polynomial
                           # | averaged | gated | max-norm | auto
    gain = 1.0             # γ > 0 (paper, p-type, pd-type, gradient, norm-optimal)
    schedule = "constant"  # "constant" | "decreasing" | [K numbers >= 0], one per learning update
    k0 = 30.0              # decreasing: γ_k = γ / (1 + k/k0)^power
    power = 1.0
    weight = 0.01          # norm-optimal: r >= 0; max-norm: r >= 0 of the l1 term (default 1e-4)
    filter_pole = 0.0      # p-type, pd-type: zero-phase Q-filter pole in [0, 1)
    d_gain = 0.5           # pd-type: D gain relative to the P gain
    base = "norm-optimal"  # constrained, momentum, polynomial, averaged, gated: the inner law (its keys here)
    limit = 20.0           # constrained, max-norm, auto: input limit U (default: [safety] input_limit)
    momentum = 0.3         # momentum: μ in [0, 1)
    max_period = 12        # polynomial: longest period (trials) of steps 1/λ_i(P); beyond it Chebyshev nodes
    cluster = 1e-3         # polynomial: eigenvalues of P closer than cluster·ρ(P) share a step
    start = 30             # averaged: first averaged iterate s; final = n (default: iterations)
    level = 1e-3           # gated: false-alarm probability α in (0, 1); noise_std = χ̂ (default: identified)
    tolerance = 1e-3       # auto: target max |e| (default: the scenario's tolerance)
    families = ["paper", "norm-optimal"]   # auto: the families to choose from (default: all but max-norm)
    validate = true        # auto: the first learning trial validates the model; a large error re-chooses

Without a ``[law]`` table the paper's law runs (γ = 1, eq. 3.14).  Keys
that the chosen kind does not use are refused, so a typo never runs
silently with a default; every number is checked with the scenario's own
validators, and a law that needs identified data with ``[identification]
method = "none"`` is refused here, before any trial.
"""

from __future__ import annotations

from typing import Callable

from masilc.errors import MasilcError
from masilc.laws.base import NEEDS, Law, Schedule, make_law

__all__ = ["parse_law", "LAW_KEYS"]

_LINEAR = {"gain", "schedule", "k0", "power"}
#: Keys each kind accepts (besides ``kind``).
LAW_KEYS = {
    "paper": _LINEAR,
    "p-type": _LINEAR | {"filter_pole"},
    "pd-type": _LINEAR | {"filter_pole", "d_gain"},
    "gradient": _LINEAR,
    "norm-optimal": _LINEAR | {"weight"},
    "constrained": {"base", "limit"},
    "momentum": {"base", "momentum"},
    "polynomial": {"base", "max_period", "cluster"},
    "averaged": {"base", "start", "final"},
    "gated": {"base", "level", "noise_std"},
    "max-norm": _LINEAR | {"weight", "limit"},
    "auto": {"tolerance", "limit", "families", "validate"},
}
_WRAPPERS = {"constrained", "momentum", "polynomial", "averaged", "gated"}


def parse_law(table, *, iterations: int, tolerance: float | None, error: Callable[[str, str], Exception],
              number: Callable, identification_method: str = "n-step") -> Law:
    """Validate a ``[law]`` table and build the law.

    Parameters
    ----------
    table : dict or None
        The table as tomllib gives it (None: the paper's law).
    iterations : int
        K of the scenario: a list schedule must have K values; ``auto`` plans for K.
    tolerance : float or None
        The scenario's tolerance (``auto``'s default).
    error : callable
        ``error(field, message)`` returns the exception to raise (it names the file).
    number : callable
        The scenario reader's ``number(value, field, positive=..., nonnegative=...)``.
    identification_method : str
        ``[identification] method``; "none" identifies nothing.
    """
    if table is None:
        table = {}
    if not isinstance(table, dict):
        raise error("law", "expected a table")
    kind = table.get("kind", "paper")
    if not isinstance(kind, str) or kind not in LAW_KEYS:
        raise error("law.kind", f"unknown law kind {kind!r} (expected one of {', '.join(LAW_KEYS)})")
    keys = set(table) - {"kind"}
    if kind in _WRAPPERS:
        base_kind = table.get("base", "norm-optimal")
        if not isinstance(base_kind, str) or base_kind not in LAW_KEYS or base_kind in _WRAPPERS | {"auto"}:
            raise error("law.base", f"expected an unconstrained linear law kind, got {base_kind!r}")
        allowed = LAW_KEYS[kind] | LAW_KEYS[base_kind]
    else:
        base_kind, allowed = None, LAW_KEYS[kind]
    unknown = sorted(keys - allowed)
    if unknown:
        raise error(f"law.{unknown[0]}", f"unknown key (allowed: {', '.join(sorted(allowed | {'kind'}))}) for law kind "
                    f"{kind!r}" + (f" with base {base_kind!r}" if base_kind else ""))
    if kind == "auto":
        law = _auto(table, iterations, tolerance, error, number)
    elif base_kind is not None:
        base = _linear(base_kind, table, iterations, error, number)
        params = {"base": base}
        if "limit" in table:
            params["limit"] = number(table["limit"], "law.limit", positive=True)
        if "momentum" in table:
            mu = number(table["momentum"], "law.momentum", nonnegative=True)
            if mu >= 1:
                raise error("law.momentum", f"must be in [0, 1), got {mu}")
            params["momentum"] = mu
        if "max_period" in table:
            period = table["max_period"]
            if isinstance(period, bool) or not isinstance(period, int) or period < 1:
                raise error("law.max_period", f"expected an integer >= 1, got {period!r}")
            params["max_period"] = period
        if "cluster" in table:
            params["cluster"] = number(table["cluster"], "law.cluster", nonnegative=True)
        params.update(_noise_wrapper(kind, table, iterations, error, number))
        law = _make(kind, error, **params)
    else:
        law = _linear(kind, table, iterations, error, number)
    needs = law.needs
    if identification_method == "none" and needs != "none":
        raise error("law.kind", f"law {kind!r} needs the identified "
                    f"{'IOCPs' if needs == 'iocp' else 'lifted matrices'}, but [identification] method = \"none\" "
                    "identifies nothing; use a model-free law (p-type, pd-type) or identify")
    assert needs in NEEDS
    return law


def _noise_wrapper(kind, table, iterations, error, number) -> dict:
    """The keys of ``averaged`` (start, final: default the scenario's iterations) and ``gated`` (level, noise_std)."""
    params = {}
    if kind == "averaged":
        for key, default in (("start", 0), ("final", max(int(iterations), 1))):
            value = table.get(key, default)
            if isinstance(value, bool) or not isinstance(value, int) or value < (1 if key == "final" else 0):
                raise error(f"law.{key}", f"expected an integer >= {1 if key == 'final' else 0}, got {value!r}")
            params[key] = value
        if params["start"] > params["final"]:
            raise error("law.start", f"start = {params['start']} is after final = {params['final']}")
    if kind == "gated":
        if "level" in table:
            level = number(table["level"], "law.level", positive=True)
            if level >= 1:
                raise error("law.level", f"must be in (0, 1), got {level}")
            params["level"] = level
        if "noise_std" in table:
            params["noise_std"] = number(table["noise_std"], "law.noise_std", nonnegative=True)
    return params


def _make(kind, error, **params) -> Law:
    try:
        return make_law(kind, **params)
    except MasilcError as exc:
        raise error("law", str(exc)) from None


def _linear(kind, table, iterations, error, number) -> Law:
    params = {}
    if "gain" in table:
        params["gain"] = number(table["gain"], "law.gain", positive=True)
    for key in ("weight", "d_gain"):
        if key in table:
            params[key] = number(table[key], f"law.{key}", nonnegative=True)
    if "filter_pole" in table:
        a = number(table["filter_pole"], "law.filter_pole", nonnegative=True)
        if a >= 1:
            raise error("law.filter_pole", f"must be in [0, 1), got {a}")
        params["filter_pole"] = a
    if "limit" in table and "limit" in LAW_KEYS[kind]:
        params["limit"] = number(table["limit"], "law.limit", positive=True)
    params["schedule"] = _schedule(table, iterations, error, number)
    return _make(kind, error, **params)


def _schedule(table, iterations, error, number) -> Schedule:
    sched = table.get("schedule", "constant")
    if isinstance(sched, list):
        for key in ("k0", "power"):
            if key in table:
                raise error(f"law.{key}", "only used with schedule = \"decreasing\"")
        values = tuple(number(v, f"law.schedule[{i}]", nonnegative=True) for i, v in enumerate(sched))
        if len(values) != iterations:
            raise error("law.schedule", f"expected {iterations} values (one per learning update, iterations = "
                                        f"{iterations}), got {len(values)}")
        return Schedule("list", values=values)
    if sched not in ("constant", "decreasing"):
        raise error("law.schedule", f"expected \"constant\", \"decreasing\" or a list of {iterations} numbers, "
                                    f"got {sched!r}")
    if sched == "constant":
        for key in ("k0", "power"):
            if key in table:
                raise error(f"law.{key}", "only used with schedule = \"decreasing\"")
        return Schedule()
    k0 = number(table.get("k0", 30.0), "law.k0", positive=True)
    power = number(table.get("power", 1.0), "law.power", positive=True)
    return Schedule("decreasing", k0=k0, power=power)


def _auto(table, iterations, tolerance, error, number) -> Law:
    params = {"iterations": max(int(iterations), 1)}
    tol = table.get("tolerance", tolerance)
    if tol is not None:
        params["tolerance"] = number(tol, "law.tolerance", positive=True)
    if "limit" in table:
        params["limit"] = number(table["limit"], "law.limit", positive=True)
    if "families" in table:
        fams = table["families"]
        if not isinstance(fams, list) or not all(isinstance(x, str) for x in fams):
            raise error("law.families", "expected a list of law family names")
        params["families"] = tuple(fams)
    if "validate" in table:
        if not isinstance(table["validate"], bool):
            raise error("law.validate", f"expected true or false, got {table['validate']!r}")
        params["validate"] = table["validate"]
    return _make("auto", error, **params)
