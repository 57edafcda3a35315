"""Choosing a learning law from the identified data: the layer above :mod:`masilc.laws`.

:mod:`~masilc.tuning.recommendation` scores the law families over their
gains on the identified model (:func:`recommend`);
:mod:`~masilc.tuning.noise_choice` scores noise-aware variants of the
choice under simulated measurement noise; :mod:`~masilc.tuning.auto_law`
is the law ``auto`` (the choice, then run); :mod:`~masilc.tuning.prediction`
is the text of ``masilc check --predict``.  These modules import
:mod:`masilc.analysis` and :mod:`masilc.laws`; neither imports them.
"""

from typing import TYPE_CHECKING

from masilc._lazy import lazy_names

# Imported on first use (PEP 562): a scenario whose law is not ``auto`` loads none of it.
_LAZY = {
    "masilc.tuning.recommendation": ("FAMILIES", "Candidate", "FamilyRecommendation", "Recommendation", "recommend"),
    "masilc.tuning.auto_law": ("AutoLaw", "AutoState"),
    "masilc.tuning.noise_choice": ("NoiseChoice", "noise_aware"),
    "masilc.tuning.prediction": ("prediction_lines",),
}
_WHERE = {name: module for module, names in _LAZY.items() for name in names}
_SUBMODULES = tuple(m.rsplit(".", 1)[1] for m in _LAZY)

if TYPE_CHECKING:
    from masilc.tuning.auto_law import AutoLaw, AutoState
    from masilc.tuning.noise_choice import NoiseChoice, noise_aware
    from masilc.tuning.prediction import prediction_lines
    from masilc.tuning.recommendation import FAMILIES, Candidate, FamilyRecommendation, Recommendation, recommend

__getattr__, __dir__ = lazy_names(__name__, _WHERE, _SUBMODULES)

__all__ = sorted(_WHERE)
