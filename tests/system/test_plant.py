"""The plant boundary: identification and learning see the plant only through trials."""

import numpy as np

from masilc import ILCProblem, MultiAgentSystem, NoiseFreePlant, Plant, TrialFunctionPlant, run
from masilc import IdentificationSpec, RunOptions


def make_opaque(sim):
    """A plant exposing only n_agents, horizon and run_trials; anything else raises.

    The simulator is hidden in a closure; every attribute name asked for is
    recorded, and every trial it runs is counted.
    """
    log = {"trials": 0, "batches": 0, "asked": []}
    M, N = sim.n_agents, sim.horizon

    def run_batch(inputs):
        inputs = np.array(inputs, dtype=float, copy=True)
        log["trials"] += inputs.shape[0]
        log["batches"] += 1
        return sim.run_trials(inputs)

    class OpaquePlant:
        __slots__ = ()

        @property
        def n_agents(self):
            return M

        @property
        def horizon(self):
            return N

        def run_trials(self, inputs):
            return run_batch(inputs)

        def __getattr__(self, name):
            log["asked"].append(name)
            raise AttributeError(f"opaque plant: no attribute {name!r}")

    return OpaquePlant(), log


def _same_history(h, ref, exact=True):
    cmp = np.testing.assert_array_equal if exact else (
        lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-13))
    for name in ("reference", "inputs", "outputs", "consensus", "error_max"):
        cmp(getattr(h, name), getattr(ref, name))
    for name in ("iocp", "lifted", "experiments", "base_outputs", "delta"):
        cmp(getattr(h.identification, name), getattr(ref.identification, name))
    assert h.learning_trials == ref.learning_trials
    assert h.identification.trials == ref.identification.trials


def test_opaque_plant_gives_identical_run(ex1):
    problem = ILCProblem(ex1.reference, ex1.topology, ex1.u0)
    direct = run(MultiAgentSystem(ex1.agents, ex1.N), problem, options=RunOptions(iterations=40))
    plant, log = make_opaque(MultiAgentSystem(ex1.agents, ex1.N))
    assert isinstance(plant, Plant) and not isinstance(plant, NoiseFreePlant)
    log["asked"].clear()
    h = run(plant, problem, options=RunOptions(iterations=40))
    _same_history(h, direct, exact=True)
    assert h.analysis == direct.analysis
    assert h.true_outputs is None and direct.true_outputs is not None
    # trials the plant received: (N + 1) identification trials and K = 40 learning trials
    assert log["trials"] == (ex1.N + 1) + 40
    assert log["trials"] == h.identification_trials + h.learning_trials
    # nothing beyond the protocol was asked for (only the probes of its optional parts:
    # NoiseFreePlant, and a plant that reports the inputs it applied)
    assert set(log["asked"]) <= {"noise_free_outputs", "applied_inputs"}
    assert h.error_max[40].max() < 5e-3


def test_trial_function_plant_gives_same_run(ex1):
    problem = ILCProblem(ex1.reference, ex1.topology, ex1.u0)
    direct = run(MultiAgentSystem(ex1.agents, ex1.N), problem,
                 identification=IdentificationSpec(delta=0.5, repeats=2), options=RunOptions(iterations=15))
    hidden = MultiAgentSystem(ex1.agents, ex1.N)
    count = [0]

    def trial(u):
        assert u.shape == (ex1.M, ex1.N)
        count[0] += 1
        return hidden.run_trials(u[None])[0]

    plant = TrialFunctionPlant(trial, ex1.M, ex1.N)
    h = run(plant, problem, identification=IdentificationSpec(delta=0.5, repeats=2),
            options=RunOptions(iterations=15))
    _same_history(h, direct, exact=False)
    assert count[0] == 2 * (ex1.N + 1) + 15
    assert h.true_outputs is None


def test_trial_function_plant_cannot_modify_callers_inputs():
    seen = []

    def trial(u):
        seen.append(u)
        u[...] = 99.0            # a careless user function
        return np.zeros_like(u)

    plant = TrialFunctionPlant(trial, 1, 3)
    U = np.ones((2, 1, 3))
    plant.run_trials(U)
    np.testing.assert_array_equal(U, 1.0)
    assert len(seen) == 2
