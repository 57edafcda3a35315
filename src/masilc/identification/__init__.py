"""Identification of the IOCPs from input-output trials.

:mod:`masilc.identification.nstep` is the paper's N-step method
(Theorems 1 and 3, Remark 4).
"""

from masilc.identification.nstep import (
    IdentificationPlan,
    IdentificationResult,
    estimate_iocp,
    identify,
    plan_identification,
)

__all__ = ["IdentificationPlan", "IdentificationResult", "plan_identification", "estimate_iocp", "identify"]
