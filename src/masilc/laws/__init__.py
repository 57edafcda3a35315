"""Distributed learning laws: Δu_j = K_j ξ_j, each agent with its own data.

One module per family: :mod:`~masilc.laws.base` (the protocol, gain
schedules, the registry), :mod:`~masilc.laws.linear` (shared machinery of
the linear laws), :mod:`~masilc.laws.reciprocal` (the paper's law, eqs.
3.14, 4.16, with a gain), :mod:`~masilc.laws.pd` (P- and PD-type with a
zero-phase Q-filter), :mod:`~masilc.laws.optimal` (gradient and
norm-optimal), :mod:`~masilc.laws.constrained` (projection onto the input
limit), :mod:`~masilc.laws.momentum` (heavy-ball acceleration),
:mod:`~masilc.laws.polynomial` (step sizes from the spectrum of P),
:mod:`~masilc.laws.recommend` (gains and laws chosen from data),
:mod:`~masilc.laws.averaged` (iterate averaging under noise),
:mod:`~masilc.laws.gated` (the noise-aware first step),
:mod:`~masilc.laws.noise` (the noise-aware choice) and
:mod:`~masilc.laws.auto` (the law ``auto``).
"""

from masilc.laws.base import Law, Schedule, available_laws, law_class, law_from_dict, make_law, register_law
from masilc.laws.reciprocal import ReciprocalIOCPLaw
from masilc.laws.pd import PDTypeLaw, PTypeLaw
from masilc.laws.optimal import GradientLaw, NormOptimalLaw
from masilc.laws.constrained import ConstrainedLaw
from masilc.laws.momentum import MomentumLaw
from masilc.laws.polynomial import PolynomialLaw
from masilc.laws.averaged import AveragedLaw
from masilc.laws.gated import GatedLaw
from masilc.laws.auto import AutoLaw
from masilc.laws.recommend import recommend
from masilc.laws.adaptive import AdaptiveLaw  # noqa: E402  (registers "adaptive")

__all__ = ["Law", "Schedule", "available_laws", "law_class", "law_from_dict", "make_law", "register_law",
           "ReciprocalIOCPLaw", "PTypeLaw", "PDTypeLaw", "GradientLaw", "NormOptimalLaw", "ConstrainedLaw",
           "MomentumLaw", "PolynomialLaw", "AveragedLaw", "GatedLaw", "AutoLaw", "recommend"]
