"""masilc: distributed data-driven iterative learning control of multi-agent systems.

The method is that of "Distributed data-driven iterative learning control
for multi-agent systems with unknown input-output coupled parameters":
identify each agent's IOCPs c_j(t+1) b_j(t) from trials (Theorems 1 and 3),
then learn with the reciprocal IOCP as gain (eqs. 3.14 and 4.16).
"""

import sys as _sys

if _sys.argv and _sys.argv[0].replace("\\", "/").rsplit("/", 1)[-1] in ("masilc", "masilc.exe"):
    from masilc._text import quiet_startup_interrupts  # the masilc command: no traceback while importing

    quiet_startup_interrupts()

from typing import TYPE_CHECKING

from masilc._lazy import lazy_names

# The public names are imported on first use (PEP 562), so that ``import masilc``
# and ``masilc --version`` stay fast; ``from masilc import X`` works as usual.
_LAZY = {
    "masilc.system.agents": ("LTVAgent",),
    "masilc.system.nonlinear": ("NonlinearAgent",),
    "masilc.running.campaign": ("Campaign",),
    "masilc.analysis.convergence": ("ConvergenceAnalysis", "analyze", "asymptotic_rate", "lifted_error_map", "monotonic_norm", "predict_errors"),
    "masilc.errors": ("AssumptionError", "ConvergenceWarning", "IdentificationError", "MasilcError"),
    "masilc.running.history": ("History",),
    "masilc.identification.nstep": ("IdentificationPlan", "estimate_iocp", "identify", "plan_identification"),
    "masilc.identification.model": ("IdentificationResult",),
    "masilc.laws.base": ("Law", "Schedule", "available_laws", "law_from_dict", "make_law"),
    "masilc.laws.reciprocal": ("ReciprocalIOCPLaw", "agent_consensus_error", "agent_update", "consensus_error"),
    "masilc.system.noise": ("GaussianNoise", "NoiseModel", "NoNoise", "TruncatedGaussianNoise", "UniformNoise", "make_noise"),
    "masilc.system.plant": ("NoiseFreePlant", "Plant", "TrialFunctionPlant", "run_trials"),
    "masilc.running.runner": ("run",),
    "masilc.running.options": ("RunOptions",),
    "masilc.identification.spec": ("IdentificationSpec",),
    "masilc.problem": ("ILCProblem", "Safeguards"),
    "masilc.running.supervision": ("Supervision",),
    "masilc.system.simulator": ("MultiAgentSystem",),
    "masilc.system.topology": ("Topology",),
}
_WHERE = {name: module for module, names in _LAZY.items() for name in names}

if TYPE_CHECKING:
    from masilc.system.agents import LTVAgent
    from masilc.system.nonlinear import NonlinearAgent
    from masilc.running.campaign import Campaign
    from masilc.analysis.convergence import ConvergenceAnalysis, analyze, asymptotic_rate, lifted_error_map, monotonic_norm, predict_errors
    from masilc.errors import AssumptionError, ConvergenceWarning, IdentificationError, MasilcError
    from masilc.running.history import History
    from masilc.identification.nstep import IdentificationPlan, estimate_iocp, identify, plan_identification
    from masilc.identification.model import IdentificationResult
    from masilc.laws.base import Law, Schedule, available_laws, law_from_dict, make_law
    from masilc.laws.reciprocal import ReciprocalIOCPLaw, agent_consensus_error, agent_update, consensus_error
    from masilc.system.noise import GaussianNoise, NoiseModel, NoNoise, TruncatedGaussianNoise, UniformNoise, make_noise
    from masilc.system.plant import NoiseFreePlant, Plant, TrialFunctionPlant, run_trials
    from masilc.running.runner import run
    from masilc.running.options import RunOptions
    from masilc.identification.spec import IdentificationSpec
    from masilc.problem import ILCProblem, Safeguards
    from masilc.running.supervision import Supervision
    from masilc.system.simulator import MultiAgentSystem
    from masilc.system.topology import Topology

__getattr__, __dir__ = lazy_names(__name__, _WHERE)


from masilc._version import __version__  # noqa: E402

__all__ = [
    "LTVAgent", "NonlinearAgent", "MultiAgentSystem", "Topology", "ILCProblem", "run", "History", "Safeguards", "Supervision", "Campaign",
    "RunOptions", "IdentificationSpec",
    "identify", "plan_identification", "estimate_iocp", "IdentificationPlan", "IdentificationResult",
    "Law", "Schedule", "make_law", "law_from_dict", "available_laws",
    "ReciprocalIOCPLaw", "consensus_error", "agent_consensus_error", "agent_update",
    "ConvergenceAnalysis", "analyze", "asymptotic_rate", "lifted_error_map", "monotonic_norm", "predict_errors",
    "NoiseModel", "NoNoise", "GaussianNoise", "UniformNoise", "TruncatedGaussianNoise", "make_noise",
    "Plant", "NoiseFreePlant", "TrialFunctionPlant", "run_trials",
    "MasilcError", "AssumptionError", "IdentificationError", "ConvergenceWarning",
    "__version__",
]
