"""Distributed learning laws: Δu_j = K_j ξ_j, each agent with its own data.

One module per family: :mod:`~masilc.laws.base` (the protocol, gain
schedules, the registry), :mod:`~masilc.laws.linear` (shared machinery of
the linear laws), :mod:`~masilc.laws.reciprocal` (the paper's law, eqs.
3.14, 4.16, with a gain), :mod:`~masilc.laws.pd` (P- and PD-type with a
zero-phase Q-filter), :mod:`~masilc.laws.optimal` (gradient and
norm-optimal), :mod:`~masilc.laws.constrained` (projection onto the input
limit), :mod:`~masilc.laws.momentum` (heavy-ball acceleration),
:mod:`~masilc.laws.polynomial` (step sizes from the spectrum of P),
:mod:`~masilc.laws.averaged` (iterate averaging under noise),
:mod:`~masilc.laws.gated` (the noise-aware first step),
:mod:`~masilc.laws.maxnorm` (each update minimises the predicted max_t |e|, an LP) and
:mod:`~masilc.laws.adaptive` (a model refined from every trial).
Choosing among them (``recommend`` and the law ``auto``) is the layer
above, :mod:`masilc.tuning`; no module here imports it.
"""

from typing import TYPE_CHECKING

from masilc._lazy import lazy_names
from masilc.laws.base import Law, Schedule, available_laws, law_class, law_from_dict, make_law, register_law

# The law classes are imported on first use (PEP 562): loading a scenario imports only
# the module of its own law; ``from masilc.laws import NormOptimalLaw`` works as usual.
_LAZY = {
    "masilc.laws.reciprocal": ("ReciprocalIOCPLaw",),
    "masilc.laws.pd": ("PTypeLaw", "PDTypeLaw"),
    "masilc.laws.optimal": ("GradientLaw", "NormOptimalLaw"),
    "masilc.laws.constrained": ("ConstrainedLaw",),
    "masilc.laws.momentum": ("MomentumLaw",),
    "masilc.laws.polynomial": ("PolynomialLaw",),
    "masilc.laws.averaged": ("AveragedLaw",),
    "masilc.laws.gated": ("GatedLaw",),
    "masilc.laws.adaptive": ("AdaptiveLaw",),
    "masilc.laws.maxnorm": ("MaxNormLaw",),
}
_WHERE = {name: module for module, names in _LAZY.items() for name in names}
_SUBMODULES = ("base", "linear", "spec", *(m.rsplit(".", 1)[1] for m in _LAZY))

if TYPE_CHECKING:
    from masilc.laws.adaptive import AdaptiveLaw
    from masilc.laws.averaged import AveragedLaw
    from masilc.laws.constrained import ConstrainedLaw
    from masilc.laws.gated import GatedLaw
    from masilc.laws.maxnorm import MaxNormLaw
    from masilc.laws.momentum import MomentumLaw
    from masilc.laws.optimal import GradientLaw, NormOptimalLaw
    from masilc.laws.pd import PDTypeLaw, PTypeLaw
    from masilc.laws.polynomial import PolynomialLaw
    from masilc.laws.reciprocal import ReciprocalIOCPLaw

__getattr__, __dir__ = lazy_names(__name__, _WHERE, _SUBMODULES)


__all__ = ["Law", "Schedule", "available_laws", "law_class", "law_from_dict", "make_law", "register_law",
           "ReciprocalIOCPLaw", "PTypeLaw", "PDTypeLaw", "GradientLaw", "NormOptimalLaw", "ConstrainedLaw",
           "MomentumLaw", "PolynomialLaw", "AveragedLaw", "GatedLaw", "AdaptiveLaw",
           "MaxNormLaw"]
