"""Distributed learning laws: Δu_j = K_j ξ_j, each agent with its own data.

:mod:`masilc.laws.base` defines the law protocol, gain schedules and the
registry of laws by name; :mod:`masilc.laws.linear` the shared machinery
of the linear laws; :mod:`masilc.laws.reciprocal` is the paper's law
(eqs. 3.14, 4.16) with a gain and schedule.
"""

from masilc.laws.base import Law, Schedule, available_laws, law_class, law_from_dict, make_law, register_law
from masilc.laws.reciprocal import ReciprocalIOCPLaw
from masilc.laws.adaptive import AdaptiveLaw  # noqa: E402  (registers "adaptive")

__all__ = ["Law", "Schedule", "available_laws", "law_class", "law_from_dict", "make_law", "register_law",
           "ReciprocalIOCPLaw"]
