"""A small program that uses masilc's public API with full type annotations.

``mypy --strict`` must accept it (tests/test_packaging_typing.py): the
public names it uses carry type hints, and the package ships ``py.typed``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

import masilc


def build_problem(n: int) -> tuple[masilc.MultiAgentSystem, masilc.ILCProblem]:
    agents = [masilc.LTVAgent(A=[[0.5, 0.1], [0.0, 0.3]], b=[0.0, 1.0], c=[1.0, float(k)]) for k in (1, 2)]
    plant = masilc.MultiAgentSystem(agents, horizon=n, noise=masilc.GaussianNoise(0.001), rng=3)
    topology = masilc.Topology.from_adjacency([[0.0, 0.0], [0.8, 0.0]], pinning=[0.8, 0.0])
    t: NDArray[np.float64] = np.arange(1, n + 1, dtype=float)
    problem = masilc.ILCProblem(reference=np.sin(np.pi * t / n), topology=topology, u0=0.0)
    return plant, problem


def learn(n: int = 20, iterations: int = 10) -> float:
    plant, problem = build_problem(n)
    history: masilc.History = masilc.run(plant, problem,
                                         identification=masilc.IdentificationSpec(delta=1.0, repeats=2),
                                         options=masilc.RunOptions(iterations=iterations))
    analysis: masilc.ConvergenceAnalysis | None = history.analysis
    if analysis is not None and not analysis.converges:
        raise masilc.MasilcError("learning does not converge")
    ident: masilc.IdentificationResult = history.identification
    gains: NDArray[np.float64] = 1.0 / ident.iocp
    rate: float = masilc.asymptotic_rate(ident.lifted, gains, problem.topology.P)
    norm: float = masilc.monotonic_norm(ident.lifted, gains, problem.topology.P)
    e0: NDArray[np.float64] = history.errors[0]
    pred: NDArray[np.float64] = masilc.predict_errors(ident.lifted, gains, problem.topology.P, e0, iterations)
    worst: NDArray[np.float64] = history.error_max[-1]
    print(f"rate {rate:.3f}, ||T||_2 {norm:.3f}, predicted {float(np.abs(pred[-1]).max()):.3g}")
    return float(worst.max())


def from_model() -> masilc.LTVAgent:
    from scipy import signal  # type: ignore[import-untyped]  # (or install scipy-stubs)

    return masilc.LTVAgent.from_statespace(signal.dlti([1.0], [1.0, -0.5], dt=0.1))


def campaign(path: str) -> masilc.History:
    plant, problem = build_problem(10)
    camp = masilc.Campaign(problem, checkpoint=path, safeguards=masilc.Safeguards(input_limit=50.0),
                           identification=masilc.IdentificationSpec(delta=1.0),
                           options=masilc.RunOptions(iterations=3))
    while not camp.done:
        u: NDArray[np.float64] = camp.next_input()
        camp.record(plant.run_trials(u[None])[0])
    return camp.history()


if __name__ == "__main__":
    import sys
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        h = campaign(f"{tmp}/camp")
    print(learn(), from_model().state_size, h.iterations)
    sys.exit(0 if h.iterations == 3 else 1)
