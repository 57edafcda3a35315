"""masilc: distributed data-driven iterative learning control of multi-agent systems.

The method is that of "Distributed data-driven iterative learning control
for multi-agent systems with unknown input-output coupled parameters":
identify each agent's IOCPs c_j(t+1) b_j(t) from trials (Theorems 1 and 3),
then learn with the reciprocal IOCP as gain (eqs. 3.14 and 4.16).
"""

from .agents import LTVAgent
from .campaign import Campaign
from .analysis import ConvergenceAnalysis, analyze, asymptotic_rate, lifted_error_map, monotonic_norm, predict_errors
from .errors import AssumptionError, ConvergenceWarning, IdentificationError, MasilcError
from .history import History
from .identification import IdentificationPlan, IdentificationResult, estimate_iocp, identify, plan_identification
from .learning import ReciprocalIOCPLaw, agent_consensus_error, agent_update, consensus_error
from .noise import GaussianNoise, NoiseModel, NoNoise, TruncatedGaussianNoise, UniformNoise, make_noise
from .plant import NoiseFreePlant, Plant, TrialFunctionPlant, run_trials
from .problem import ILCProblem
from .runner import run
from .safety import Safeguards
from .simulator import MultiAgentSystem
from .topology import Topology

__version__ = "0.1.0"

__all__ = [
    "LTVAgent", "MultiAgentSystem", "Topology", "ILCProblem", "run", "History", "Safeguards", "Campaign",
    "identify", "plan_identification", "estimate_iocp", "IdentificationPlan", "IdentificationResult",
    "ReciprocalIOCPLaw", "consensus_error", "agent_consensus_error", "agent_update",
    "ConvergenceAnalysis", "analyze", "asymptotic_rate", "lifted_error_map", "monotonic_norm", "predict_errors",
    "NoiseModel", "NoNoise", "GaussianNoise", "UniformNoise", "TruncatedGaussianNoise", "make_noise",
    "Plant", "NoiseFreePlant", "TrialFunctionPlant", "run_trials",
    "MasilcError", "AssumptionError", "IdentificationError", "ConvergenceWarning",
    "__version__",
]
