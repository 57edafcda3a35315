"""The nonlinear example of ``masilc reproduce``'s "Beyond the paper": four robot arms.

The paper's agents are linear; real ones are not.  Four single-link robot
arms, each with gravity, viscous and (smoothed) Coulomb friction,

    J_j ω̇ = u − b_j ω − c_j tanh(ω/ε) − m_j g l_j sin θ,      y_j = θ,

integrated by the semi-implicit Euler rule at dt (ω first, then θ with
the new ω, so that θ(t+1) depends on u(t) with gain dt²/J_j: relative
degree one, as eq. 2.1 needs), on Example 1's graph, follow a swing of
the leader y_d(t) = 0.6 (1 − cos(2πt/N)).  The identification and the
laws see them only through trials.

Three runs, each with every plant trial counted (identification
included) and the true (here: measured, the arms are noise-free) error:

* the paper's method as printed (N-step identification, law eq. 3.14),
  unwatched;
* ``auto`` (``method = "auto"`` identification, law ``auto``), unwatched;
* the same ``auto``, supervised (:mod:`masilc.running.supervision`): steps
  taken back, re-identification around the best input when the model
  stops predicting.
"""

from __future__ import annotations

from pathlib import Path
import warnings

import numpy as np

from masilc._validation import finite_inputs
from masilc.compare import comparison_markdown, law_row, write_comparison
from masilc.errors import ConvergenceWarning, MasilcError
from masilc.identification.auto import AutoDesign
from masilc.identification.spec import IdentificationSpec
from masilc.laws.base import make_law
from masilc.problem import ILCProblem
from masilc.running.options import RunOptions
from masilc.running.runner import run
from masilc.system.topology import Topology

__all__ = ["RobotArms", "NONLINEAR", "arms_problem", "nonlinear_example"]

#: Learning iterations, tolerance and time step of the example.
NONLINEAR = {"iterations": 200, "tolerance": 1e-3, "dt": 0.05, "horizon": 60}

#: Example 1's graph (Figure 1): agents 1 and 4 see the leader.
_LAPLACIAN = [[0.4, -0.4, 0, 0], [-0.2, 0.7, -0.5, 0], [0, -0.2, 0.7, -0.5], [0, 0, -0.2, 0.2]]
_PINNING = [0.2, 0.0, 0.0, 0.2]


class RobotArms:
    """M single-link robot arms as a plant (module doc), all trials of a batch at once.

    Parameters
    ----------
    horizon : int
        N samples per trial.
    dt : float
        Time step (s).
    inertia, viscous, coulomb, gravity : sequences of M floats
        J_j (kg m²), b_j (N m s), c_j (N m) and m_j g l_j (N m).
    smoothing : float
        ε (rad/s) of the Coulomb term c_j tanh(ω/ε).

    Examples
    --------
    >>> arms = RobotArms(5)
    >>> arms.run_trials(np.zeros((1, 4, 5))).shape
    (1, 4, 5)
    """

    def __init__(self, horizon: int, dt: float = 0.05, inertia=(0.5, 0.6, 0.7, 0.8), viscous=(0.2, 0.25, 0.3, 0.2),
                 coulomb=(0.1, 0.15, 0.1, 0.05), gravity=(2.0, 2.5, 3.0, 2.2), smoothing: float = 0.05):
        self.J, self.b, self.c, self.mgl = (np.asarray(v, dtype=float) for v in (inertia, viscous, coulomb, gravity))
        if not (self.J.shape == self.b.shape == self.c.shape == self.mgl.shape) or self.J.ndim != 1:
            raise MasilcError("RobotArms: inertia, viscous, coulomb and gravity need one value per arm")
        if np.any(self.J <= 0):
            raise MasilcError("RobotArms: every inertia must be > 0")
        self._N, self.dt, self.eps = int(horizon), float(dt), float(smoothing)

    @property
    def n_agents(self) -> int:
        return self.J.size

    @property
    def horizon(self) -> int:
        return self._N

    def run_trials(self, inputs) -> np.ndarray:
        """Joint angles θ_j(1..N) ``(B, M, N)`` for torques u_j(0..N−1) ``(B, M, N)``, from rest at θ = 0."""
        U = np.asarray(inputs, dtype=float)
        if U.ndim != 3 or U.shape[1:] != (self.n_agents, self.horizon):
            raise MasilcError(f"RobotArms: inputs of shape (B, {self.n_agents}, {self.horizon}) expected, "
                              f"got {U.shape}")
        finite_inputs(U)
        B = U.shape[0]
        theta = np.zeros((B, self.n_agents))
        omega = np.zeros((B, self.n_agents))
        Y = np.empty_like(U)
        for t in range(self.horizon):
            torque = U[:, :, t] - self.b * omega - self.c * np.tanh(omega / self.eps) - self.mgl * np.sin(theta)
            omega = omega + self.dt * torque / self.J
            theta = theta + self.dt * omega
            Y[:, :, t] = theta
        return Y

    def noise_free_outputs(self, inputs) -> np.ndarray:
        """The same outputs: the arms have no measurement noise."""
        return self.run_trials(inputs)


def arms_problem(horizon: int = NONLINEAR["horizon"]) -> ILCProblem:
    """The example's problem: y_d(t) = 0.6 (1 − cos(2πt/N)), Example 1's graph, u0 = 0."""
    t = np.arange(1, horizon + 1)
    reference = 0.6 * (1.0 - np.cos(2.0 * np.pi * t / horizon))
    return ILCProblem(reference, Topology(_LAPLACIAN, _PINNING), 0.0)


def nonlinear_example(out_dir, *, progress=None, iterations: int | None = None) -> tuple[list[str], dict, list[str]]:
    """Run the three laws on the arms; write ``out_dir/beyond_robot_arms/``; return (markdown lines, numbers, figures)."""
    K = NONLINEAR["iterations"] if iterations is None else int(iterations)
    tol = NONLINEAR["tolerance"]
    N = NONLINEAR["horizon"]
    problem = arms_problem(N)
    runs = [("paper (n-step, eq. 3.14), unwatched", make_law("paper"), None, False),
            ("auto, unwatched", make_law("auto", iterations=K, tolerance=tol), AutoDesign(delta=1.0), False),
            ("auto, supervised", make_law("auto", iterations=K, tolerance=tol), AutoDesign(delta=1.0), True)]
    rows = []
    for name, law, design, watched in runs:
        if progress is not None:
            progress(name)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ConvergenceWarning)
            hist = run(RobotArms(N, NONLINEAR["dt"]), problem, law=law, supervision=watched,
                       identification=IdentificationSpec(design=design),
                       options=RunOptions(iterations=K, analysis=False, metadata={"scenario": "robot_arms"}))
        choice = hist.metadata.get("law_choice")
        if isinstance(choice, dict):   # what auto chose, as the comparison table words it
            hist.metadata["law_choice"] = choice.get("reason")
        rows.append(law_row(name, hist, tol))
    title = f"robot_arms: four nonlinear arms (gravity, friction), {K} learning iterations"
    result = {"scenario": "robot_arms", "title": title, "source": "masilc.beyond_nonlinear", "seed": "none, noise-free",
              "iterations": K, "tolerance": tol, "safeguards": {"input_limit": None, "error_limit": None},
              "laws": rows}
    folder = Path(out_dir) / "beyond_robot_arms"
    write_comparison(result, folder)
    numbers = {k: v for k, v in result.items()}
    numbers["laws"] = [{k: v for k, v in r.items() if k != "curve"} for r in rows]
    table = comparison_markdown(result).splitlines()
    lines = ["##" + table[0], "",
             "Four single-link robot arms with gravity, viscous and Coulomb friction (`masilc.beyond_nonlinear`), "
             "on Example 1's graph: the paper's method as printed, `auto` unwatched, and `auto` supervised "
             "(steps taken back, the model identified again around the best input when it stops predicting; "
             "those trials are counted as learning trials)."] + table[1:-2]
    lines += ["Figure: `beyond_robot_arms/comparison.png`.", ""]
    return lines, numbers, ["beyond_robot_arms/comparison.png"]
