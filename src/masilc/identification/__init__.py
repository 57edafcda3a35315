"""Identification of the IOCPs from input-output trials.

:mod:`masilc.identification.model` holds the identified model (the result
types, the lifted band, memory sizing); :mod:`masilc.identification.nstep`
is the paper's N-step method (Theorems 1 and 3, Remark 4); the other
designs stand beside it.
"""

from typing import TYPE_CHECKING

from masilc._lazy import lazy_names

# The names of nstep are imported on first use (PEP 562), so that reading an
# [identification] table (masilc.identification.spec) does not import the method.
_NSTEP = ("IdentificationPlan", "estimate_iocp", "identify", "plan_identification")
_SUBMODULES = ("auto", "banded", "comb", "design", "diagnostics", "model", "nstep", "online", "session", "spec")

if TYPE_CHECKING:
    from masilc.identification.model import IdentificationResult
    from masilc.identification.nstep import IdentificationPlan, estimate_iocp, identify, plan_identification

__getattr__, __dir__ = lazy_names(__name__, {**dict.fromkeys(_NSTEP, "masilc.identification.nstep"),
                                             "IdentificationResult": "masilc.identification.model"}, _SUBMODULES)


__all__ = ["IdentificationPlan", "IdentificationResult", "plan_identification", "estimate_iocp", "identify"]
