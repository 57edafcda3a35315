"""Identification of the IOCPs from input-output trials.

:mod:`masilc.identification.nstep` is the paper's N-step method
(Theorems 1 and 3, Remark 4).
"""

from typing import TYPE_CHECKING

from masilc._lazy import lazy_names

# The names of nstep are imported on first use (PEP 562), so that reading an
# [identification] table (masilc.identification.spec) does not import the method.
_NSTEP = ("IdentificationPlan", "IdentificationResult", "estimate_iocp", "identify", "plan_identification")
_SUBMODULES = ("auto", "banded", "comb", "design", "diagnostics", "nstep", "online", "result", "session", "spec")

if TYPE_CHECKING:
    from masilc.identification.nstep import (IdentificationPlan, IdentificationResult, estimate_iocp, identify,
                                             plan_identification)

__getattr__, __dir__ = lazy_names(__name__, dict.fromkeys(_NSTEP, "masilc.identification.nstep"), _SUBMODULES)


__all__ = ["IdentificationPlan", "IdentificationResult", "plan_identification", "estimate_iocp", "identify"]
