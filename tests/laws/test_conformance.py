"""Every registered law keeps the law protocol (laws/base.py), checked the same way for each.

Like scikit-learn's estimator checks: one small plant with an exactly known
lifted G (eq. 3.1), and for every name in the registry

* the parameters round-trip through ``to_dict`` / ``law_from_dict``;
* ``init`` refuses a model that does not fit the problem with a MasilcError;
* ``step`` is a function of its arguments: the same call twice gives the same
  input (nothing is kept outside the returned state);
* the per-agent path (``agent_state``, ``agent_step``: agent j's own data and
  its row of ξ) gives the vectorised inputs bit for bit, over several trials,
  each side carrying its own returned state.
"""

from __future__ import annotations

import numpy as np
import pytest

from masilc import ILCProblem, LTVAgent, MultiAgentSystem, Topology
from masilc.errors import MasilcError
from masilc.identification.model import IdentificationResult
from masilc.laws.base import available_laws, law_from_dict, make_law
from masilc.laws.reciprocal import consensus_error

M, N, TRIALS = 3, 8, 6

#: Parameters a law cannot do without (a constrained law needs its limit); every other law is built as shipped.
REQUIRED = {"constrained": {"limit": 2.0}}


def law_of(kind):
    return make_law(kind, **REQUIRED.get(kind, {}))


def lifted_of(A, b, c, n):
    """G with G[t, s] = c A^(t-s) b for t >= s (eq. 3.1 of an LTI agent), by explicit powers."""
    G = np.zeros((n, n))
    for t in range(n):
        for s in range(t + 1):
            G[t, s] = c @ np.linalg.matrix_power(A, t - s) @ b
    return G


@pytest.fixture(scope="module")
def case():
    mats = [(np.array([[0.5, 0.1], [0.0, 0.3]]), np.array([1.0, 0.5]), np.array([1.0, 0.2])),
            (np.array([[0.2]]), np.array([0.8]), np.array([1.5])),
            (np.array([[0.6, -0.2], [0.1, 0.4]]), np.array([0.3, 1.0]), np.array([0.9, 0.7]))]
    plant = MultiAgentSystem([LTVAgent(A, b, c) for A, b, c in mats], N)
    topology = Topology([[0.0, 0.0, 0.0], [-0.5, 0.5, 0.0], [-0.2, -0.3, 0.5]], [0.7, 0.0, 0.0])
    problem = ILCProblem(np.sin(np.arange(1, N + 1) / 2.0), topology, 0.1)
    G = np.stack([lifted_of(A, b, c, N) for A, b, c in mats])
    y0 = plant.run_trials(problem.u0[None])
    model = IdentificationResult(iocp=np.einsum("jtt->jt", G), variance=None, experiments=None, lifted=G,
                                 base_outputs=y0, delta=np.ones((M, N)), repeats=1, trials=0)
    return plant, problem, model


@pytest.mark.parametrize("kind", available_laws())
def test_parameters_round_trip(kind):
    law = law_of(kind)
    assert law_from_dict(law.to_dict()) == law
    assert law.to_dict()["kind"] == kind


#: The laws that read a model (a model-free law ignores it, so has none to refuse).
MODEL_BASED = [kind for kind in available_laws() if law_of(kind).needs != "none"]


@pytest.mark.parametrize("kind", MODEL_BASED)
def test_init_refuses_a_model_of_another_size(kind, case):
    _, problem, model = case
    law = law_of(kind)
    small = IdentificationResult(iocp=model.iocp[:2], variance=None, experiments=None, lifted=model.lifted[:2],
                                 base_outputs=model.base_outputs[:, :2], delta=model.delta[:2], repeats=1, trials=0)
    with pytest.raises(MasilcError):
        law.init(problem, small)


def _trials(law, plant, problem, model):
    """(k, u, y, xi, state) of each learning trial, the law's own inputs fed back."""
    state = law.init(problem, model)
    u = problem.u0.copy()
    for k in range(TRIALS):
        y = plant.run_trials(u[None])[0]
        xi = consensus_error(y, problem.reference, problem.topology)
        yield k, u, y, xi, state
        u, state = law.step(state, k, u, y, xi)


@pytest.mark.parametrize("kind", available_laws())
def test_step_is_a_function_of_its_arguments(kind, case):
    plant, problem, model = case
    law = law_of(kind)
    for k, u, y, xi, state in _trials(law, plant, problem, model):
        first, _ = law.step(state, k, u.copy(), y.copy(), xi.copy())
        again, _ = law.step(state, k, u.copy(), y.copy(), xi.copy())
        assert np.array_equal(first, again), f"law {kind!r}, trial {k}"


@pytest.mark.parametrize("kind", available_laws())
def test_per_agent_path_equals_the_vectorised_one_bit_for_bit(kind, case):
    plant, problem, model = case
    law = law_of(kind)
    agents = None
    moved = False
    for k, u, y, xi, state in _trials(law, plant, problem, model):
        if agents is None:
            agents = [law.agent_state(state, j) for j in range(M)]
        u_next, _ = law.step(state, k, u, y, xi)
        rows = []
        for j in range(M):
            row, agents[j] = law.agent_step(agents[j], k, u[j].copy(), y[j].copy(), xi[j].copy())
            rows.append(row)
        assert np.array_equal(np.stack(rows), u_next), f"law {kind!r}, trial {k}"
        moved = moved or not np.array_equal(u_next, u)
    assert moved, f"law {kind!r} never changed the input: the comparison saw no update"


#: The laws that wrap another (a ``base`` field).
WRAPPERS = [kind for kind in available_laws() if "base" in law_of(kind).to_dict()]


@pytest.mark.parametrize("kind", WRAPPERS)
def test_a_wrapper_refuses_what_its_base_cannot_serve(kind):
    short = make_law("paper", schedule={"kind": "list", "values": [1.0, 0.5]})
    law = make_law(kind, base=short.to_dict(), **REQUIRED.get(kind, {}))
    law.check_updates(2)
    with pytest.raises(MasilcError, match="2 values for 3 learning updates"):
        law.check_updates(3)
