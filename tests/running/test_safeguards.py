"""Safeguards: no trial beyond the input limit is ever sent; diverging runs stop."""

import numpy as np
import pytest

from masilc import ConvergenceWarning, ILCProblem, MasilcError, MultiAgentSystem, Safeguards, TrialFunctionPlant, run
from masilc import IdentificationSpec, RunOptions


def recording_plant(sim):
    sent = []

    def trial(u):
        sent.append(np.abs(u).max())
        return sim.run_trials(u[None])[0]

    return TrialFunctionPlant(trial, sim.n_agents, sim.horizon), sent


@pytest.fixture
def uav_problem(uav, ex1):
    return ILCProblem(uav.reference, ex1.topology, uav.u0)


def test_identification_beyond_the_input_limit_sends_nothing(uav, uav_problem):
    plant, sent = recording_plant(MultiAgentSystem([uav.agent] * 4, uav.N))
    with pytest.raises(MasilcError, match=r"identification: u0 \+ delta would send input 10.03 .* input_limit 5"):
        run(plant, uav_problem, safeguards=Safeguards(input_limit=5.0),
            identification=IdentificationSpec(delta=10.0))
    assert sent == []


def test_input_limit_stops_before_sending(uav, uav_problem):
    """On the UAVs of Example 3 the inputs grow fast; none beyond the limit reaches the plant."""
    limit = 100.0
    plant, sent = recording_plant(MultiAgentSystem([uav.agent] * 4, uav.N))
    with pytest.warns(ConvergenceWarning, match="not be monotone"):
        hist = run(plant, uav_problem, safeguards=Safeguards(input_limit=limit), supervision=False,
                   options=RunOptions(iterations=60))
    assert hist.metadata["stop_reason"] == "input_limit"
    assert "exceeds input_limit 100" in hist.metadata["stop_detail"]
    assert max(sent) <= limit
    assert np.abs(hist.inputs).max() <= limit
    assert 0 < hist.iterations < 60
    assert len(sent) == hist.identification_trials + hist.learning_trials
    # the update that was refused really exceeds the limit: recompute it from the last row
    unguarded = run(MultiAgentSystem([uav.agent] * 4, uav.N), uav_problem, supervision=False,
                    options=RunOptions(iterations=hist.iterations + 1, analysis=False))
    np.testing.assert_allclose(unguarded.inputs[: hist.iterations + 1], hist.inputs)
    assert np.abs(unguarded.inputs[hist.iterations + 1]).max() > limit


def test_error_limit_stops_a_diverging_run(uav, uav_problem):
    hist = run(MultiAgentSystem([uav.agent] * 4, uav.N), uav_problem, safeguards=Safeguards(error_limit=10.0),
               supervision=False, options=RunOptions(iterations=60, analysis=False))
    e = hist.error_max.max(axis=1)
    assert hist.metadata["stop_reason"] == "error_limit"
    assert e[-1] > 10.0 and np.all(e[:-1] <= 10.0)


def test_safeguards_leave_a_converging_run_alone(ex1, ex1_plant):
    problem = ILCProblem(ex1.reference, ex1.topology, ex1.u0)
    free = run(ex1_plant, problem, options=RunOptions(iterations=40))
    guarded = run(ex1_plant, problem, safeguards=Safeguards(input_limit=1e3, error_limit=10.0),
                  options=RunOptions(iterations=40))
    np.testing.assert_array_equal(free.inputs, guarded.inputs)
    assert guarded.metadata["stop_reason"] == "completed" and free.metadata["stop_reason"] == "completed"


def test_tolerance_is_a_stop_reason(ex1, ex1_plant):
    hist = run(ex1_plant, ILCProblem(ex1.reference, ex1.topology, ex1.u0),
               options=RunOptions(iterations=100, tolerance=1e-2))
    assert hist.metadata["stop_reason"] == "tolerance"
    assert hist.error_max[-1].max() <= 1e-2 < hist.error_max[-2].max()


@pytest.mark.parametrize("kwargs, match", [
    ({"input_limit": 0}, r"input_limit: must be > 0"),
    ({"error_limit": -1.0}, r"error_limit: must be > 0"),
    ({"input_limit": float("inf")}, r"input_limit: must be finite"),
    ({"error_limit": "big"}, r"error_limit: expected a number"),
])
def test_bad_safeguards(kwargs, match):
    with pytest.raises(MasilcError, match=match):
        Safeguards(**kwargs)


def test_run_refuses_a_non_safeguards_object(ex1, ex1_plant):
    with pytest.raises(MasilcError, match="safeguards: expected a Safeguards"):
        run(ex1_plant, ILCProblem(ex1.reference, ex1.topology, ex1.u0), safeguards={"input_limit": 1})
