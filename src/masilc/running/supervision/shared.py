"""What a supervisor's decisions need from the other agents: the shared numbers and their interface.

Per agent j, from its own data only:

* its error measure ``agent_error(ξ_j) = max_t |ξ_j(t)|``;
* its prediction miss ``agent_miss(Ĝ_j, Δu_j, Δy_j, b_j)`` (its own Ĝ_j,
  u_j and y_j);
* its bands (:func:`~.bands.error_band`, :func:`~.bands.prediction_band`: its χ̂_j, its row
  of P and its neighbours' χ̂_i, known once after identification).

The measure is taken on the nominal ξ_j = Σ_i P_ji e_i of the trial (eq.
3.12), from the neighbours' outputs of *this* trial: over a lossy network
(:mod:`masilc.system.network`) the law may learn from what arrived, but a
lost or held output would make the measure lie (a missing leader link
makes ξ_j look small), so the neighbours' outputs are resent before the
decision, which is taken between trials.

Shared along the graph, per trial: **one max-consensus** of two numbers (four with a lifted model),
the error measures (m_k), the agents' measured max_t |e_j(t)| (the
envelope's post-trial check) and, with a lifted model, the predicted
max|ξ̂| and the misses (μ_k) (:meth:`~.supervisor.Supervisor.measure`), which reach every
agent within the graph's diameter of message rounds; once after
identification, the max-consensus of the ξ bands (β) and of the noise
levels χ̂_j (the envelope's band); once after the first learning trial,
E, from the max-consensus of that trial's max|e_j|.  Agent j forms
e_j = y_d − y_j, so the envelope needs y_d at every agent: N numbers,
once, before learning, for each agent that is not pinned.  A deployment
that keeps y_d at the pinned agents alone (the paper's setting, and
``masilc agent``'s) cannot keep the envelope at the others: there the
post-trial check and the trust region can act on the pinned agents' e_j only
and the guarantee elsewhere is the one on ξ.  With the same numbers every
agent takes the same decision (:meth:`~.supervisor.Supervisor.decide`), and applies it
to its own row: the best input u_{best,j}, the step Δu_j and the scale
are per agent.  With a lifted model, the test of a kept trial that
improved less than half of what the model promised, and the
``precheck``, use the predicted max|ξ̂|, ξ̂_j = ξ_{a,j} − Σ_i P_ji Ĝ_i Δu_i:
for it each agent sends its predicted output change Ĝ_j Δu_j to the
neighbours that receive its output (N numbers, the size of the output it
sends anyway), and max_j max_t |ξ̂_j| travels in the trial's (or the
step's) max-consensus; a model-free law needs neither.  A local re-identification needs no extra
message: every agent starts it on the same shared numbers and runs the
design's perturbations on its own input; the scale of its δ is the
min-consensus of the agents' factors (one number, once per
re-identification).

The trust region is local: agent j's ê_j, margin and s_j need only its
own e_{a,j}, Ĝ_j, Δu_j, χ̂_j and ε_j (agents' outputs do not couple,
eq. 2.1), and E.  Before it is sent, each step is checked by **one
max-consensus**: of three bits, whether any agent's step is not finite,
whether any agent's step was cut to the ``input_limit`` (each agent holds
the samples at an active bound and scales the rest of its own step to the
limit, :mod:`.input_guard`), and whether any agent's step moves it at all
(with a limit: whether any that the law would move still can); with a
lifted model, of the precheck's predicted max|ξ̂| for the step; and, with
the envelope, of the trust region's two bits, whether any agent's step
was shortened and whether any still moves (when none does, every agent
takes the same failure action).  None of them depends on another, so
they are computed before one flood; a step the precheck halves is a new
step, whose numbers are shared anew.

A deployed agent answers the same questions as :class:`SharedNumbers` over
the network (:class:`masilc.deploy.shared.AgentShared`).
"""

from __future__ import annotations

import numpy as np

from masilc.running.supervision.bands import error_band
from masilc.system.consensus import apply_P, topology_consensus

__all__ = ["SharedNumbers"]


class SharedNumbers:
    """What a supervisor's decisions need from the agents it does not hold, for one that holds all M.

    A :class:`Supervisor` works on the rows it holds (all M agents in the
    centralised run, one on a deployed agent) and asks this object for what
    involves the others:

    * :meth:`nominal`: the trial's ξ (eq. 3.12) of its rows;
    * :meth:`change`: P x of its rows for a change x of the outputs (the
      predicted P Ĝ Δu of eq. 3.18), which needs the neighbours' x_i;
    * :meth:`noise_bands`: β_j of its rows (:func:`error_band`), which needs
      the neighbours' χ̂_i;
    * :meth:`max`: the maxima over every agent of a few numbers (each agent
      gives its own rows' maxima).

    Holding every agent, all of it is computed at hand.  A deployed agent's
    (:class:`masilc.deploy.shared.AgentShared`) asks its in-neighbours and
    floods the maxima along the graph, and gets the same numbers bit for bit
    (the module doc, "Distributed form").

    Attributes
    ----------
    n_agents : int
        M, the run's agents (not only the rows held).
    rows : tuple of int
        The agents held, in row order (for the texts).
    """

    def __init__(self, problem):
        self.problem = problem
        self.n_agents = problem.n_agents
        self.rows = tuple(range(problem.n_agents))

    def nominal(self, y, xi):
        """ξ of the trial's outputs ``y`` ``(M, N)``, eq. 3.12 (``xi``, what the law received, may have lost links)."""
        return topology_consensus(y, self.problem.reference, self.problem.topology)

    def change(self, x):
        """P x ``(M, N)``, summed in the order of eq. 3.12."""
        return apply_P(x, self.problem.topology)

    def noise_bands(self, noise_std, horizon: int, false_alarm: float) -> np.ndarray:
        """β_j of every agent ``(M,)`` (:func:`error_band`)."""
        return error_band(self.problem.topology.P_sparse, noise_std, horizon, false_alarm)

    def max(self, values) -> list[float]:
        """The maxima over every agent of ``values`` (here already taken over all rows)."""
        return [float(v) for v in values]

