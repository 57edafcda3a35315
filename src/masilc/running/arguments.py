"""Checks of :func:`masilc.run`'s and :class:`masilc.Campaign`'s arguments, at the door.

Each failure is a :class:`~masilc.errors.MasilcError` that names the
argument, raised before any trial is run or any file is written.
"""

from __future__ import annotations

from masilc._validation import describe
from masilc.errors import MasilcError
from masilc.identification.model import IdentificationResult
from masilc.identification.spec import IdentificationSpec
from masilc.laws.base import NEEDS
from masilc.running.options import RunOptions

__all__ = ["check_plant", "check_callback", "check_law", "identification_spec", "run_options"]


def check_plant(plant) -> None:
    """``plant`` has ``n_agents``, ``horizon`` (positive integers) and a callable ``run_trials``."""
    if plant is None:
        raise MasilcError("plant: expected a plant (n_agents, horizon, run_trials), got None")
    for attr in ("n_agents", "horizon"):
        try:
            value = getattr(plant, attr)
        except Exception as exc:  # a property of the user's plant that raises
            raise MasilcError(f"plant: reading plant.{attr} failed ({type(exc).__name__}: {exc})") from None
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise MasilcError(f"plant: plant.{attr} must be a positive integer, got {describe(value)} "
                              f"(a {type(plant).__name__} is not a plant)")
    if not callable(getattr(plant, "run_trials", None)):
        raise MasilcError(f"plant: a {type(plant).__name__} has no run_trials(inputs) method")


def check_callback(callback) -> None:
    if callback is not None and not callable(callback):
        raise MasilcError(f"callback: expected a callable callback(k, error_max), got {describe(callback)}")


def check_law(law) -> None:
    """A law object follows the protocol of :mod:`masilc.laws.base`: ``name``, ``needs``, callable ``init`` and ``step``."""
    if law is None:
        return
    missing = [m for m in ("init", "step") if not callable(getattr(law, m, None))]
    if missing or isinstance(law, (str, type)):
        raise MasilcError(f"law: {describe(law) if isinstance(law, str) else 'a ' + type(law).__name__} is not a "
                          f"learning law object (no callable {' or '.join(missing) or 'init'}; "
                          "see masilc.laws.make_law)")
    name = getattr(law, "name", None)
    if not isinstance(name, str) or not name:
        raise MasilcError(f"law: a {type(law).__name__} has no name (a string naming the law)")
    needs = getattr(law, "needs", "iocp")
    if needs not in NEEDS:
        raise MasilcError(f"law: {name!r} needs {needs!r}; expected one of {', '.join(NEEDS)}")


def identification_spec(identification) -> IdentificationSpec | None:
    """The spec a run identifies with: ``identification`` itself, the default spec (the paper's
    N-step design, δ = 1, Q = 1) for None, or None for an identified model to reuse."""
    if identification is None:
        return IdentificationSpec()
    if isinstance(identification, IdentificationSpec):
        return identification
    if isinstance(identification, IdentificationResult):
        return None
    raise MasilcError("identification: expected an IdentificationSpec (how to identify) or an "
                      f"IdentificationResult (a model to reuse), got {describe(identification)}")


def run_options(options) -> RunOptions:
    """``options``, or the default :class:`~masilc.running.options.RunOptions` for None."""
    if options is None:
        return RunOptions()
    if not isinstance(options, RunOptions):
        raise MasilcError(f"options: expected a RunOptions, got {describe(options)}")
    return options
