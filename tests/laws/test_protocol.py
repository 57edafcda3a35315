"""The law protocol: schedules, registry, serialisation, the paper's law with a gain, Campaign with any law."""

import numpy as np
import pytest
from conftest import assert_per_agent_equals_vectorised

from masilc import Campaign, GaussianNoise, ILCProblem, MasilcError, MultiAgentSystem, identify, run
from masilc import IdentificationSpec, RunOptions
from masilc.laws import ReciprocalIOCPLaw, Schedule, available_laws, law_from_dict, make_law


@pytest.fixture
def problem(ex1):
    return ILCProblem(ex1.reference, ex1.topology, ex1.u0)


def test_schedules_follow_their_formulas():
    assert [Schedule().factor(k) for k in (0, 7, 1000)] == [1.0, 1.0, 1.0]
    dec = Schedule("decreasing", k0=30.0, power=0.7)
    for k in (0, 1, 29, 300):
        assert dec.factor(k) == pytest.approx((1.0 + k / 30.0) ** -0.7, rel=1e-15)
    lst = Schedule("list", values=(1.0, 0.5, 0.25))
    assert [lst.factor(k) for k in range(3)] == [1.0, 0.5, 0.25]
    with pytest.raises(MasilcError, match="update k = 3 but the list schedule has 3 values"):
        lst.factor(3)
    with pytest.raises(MasilcError, match="3 values for 4 learning updates"):
        lst.check_updates(4)
    for bad, msg in [(dict(kind="log"), "unknown kind 'log'"), (dict(kind="decreasing", k0=0.0), "k0: must be > 0"),
                     (dict(kind="list", values=(1.0, -1.0)), r"schedule\[1\]: must be >= 0"),
                     (dict(kind="list"), "needs at least one value"),
                     (dict(kind="constant", values=(1.0,)), "only used by a list schedule")]:
        with pytest.raises(MasilcError, match=msg):
            Schedule(**bad)


def test_registry_and_round_trip():
    assert "paper" in available_laws()
    law = make_law("paper", gain=0.5, schedule={"kind": "decreasing", "k0": 10.0, "power": 1.0})
    assert law == ReciprocalIOCPLaw(gain=0.5, schedule=Schedule("decreasing", k0=10.0))
    assert law_from_dict(law.to_dict()) == law
    assert law_from_dict(ReciprocalIOCPLaw().to_dict()) == ReciprocalIOCPLaw()
    assert ReciprocalIOCPLaw.needs == "iocp"
    with pytest.raises(MasilcError, match="unknown kind 'nope'"):
        make_law("nope")
    with pytest.raises(MasilcError, match="unknown parameter 'gian'"):
        make_law("paper", gian=1.0)
    with pytest.raises(MasilcError, match="gain: must be > 0"):
        make_law("paper", gain=-1.0)


def test_paper_law_with_gain_one_is_eq_3_14_and_a_schedule_scales_it(ex1, ex1_plant, problem):
    ident = identify(ex1_plant, ex1.u0)
    g = np.einsum("jtt->jt", ex1.G)  # c(t+1) b(t) from the products of eq. 3.1
    rng = np.random.default_rng(3)
    u, y = rng.normal(size=(4, ex1.N)), rng.normal(size=(4, ex1.N))
    xi = ex1.P @ (ex1.reference[None, :] - y)
    one = ReciprocalIOCPLaw()
    u1, _ = one.step(one.init(problem, ident), 0, u, y, xi)
    np.testing.assert_allclose(u1, u + xi / g, rtol=1e-12)
    law = ReciprocalIOCPLaw(gain=0.8, schedule=Schedule("decreasing", k0=4.0, power=2.0))
    state = law.init(problem, ident)
    for k in (0, 3, 9):
        u_next, state = law.step(state, k, u, y, xi)
        np.testing.assert_allclose(u_next, u + 0.8 / (1 + k / 4.0) ** 2 * xi / g, rtol=1e-12)
        np.testing.assert_allclose(law.operator(state, k), 0.8 / (1 + k / 4.0) ** 2 / g, rtol=1e-12)


def test_paper_law_per_agent_path_equals_vectorised_path(ex1, ex1_plant, problem):
    ident = identify(ex1_plant, ex1.u0)
    law = ReciprocalIOCPLaw(gain=0.7, schedule=Schedule("list", values=(1.0, 0.5, 0.9, 0.2)))
    state = law.init(problem, ident)
    assert_per_agent_equals_vectorised(law, state, ex1_plant, ex1.reference, ex1.topology, ex1.u0, 4,
                                       rtol=1e-11, atol=1e-12)


def _noisy(ex1, seed=2):
    return MultiAgentSystem(ex1.agents, ex1.N, noise=GaussianNoise(0.01), rng=seed)


def test_campaign_checkpoint_resume_with_a_scheduled_law(tmp_path, ex1, problem):
    law = ReciprocalIOCPLaw(gain=0.9, schedule=Schedule("decreasing", k0=3.0))
    settings = dict(identification=IdentificationSpec(delta=5.0, repeats=2), options=RunOptions(iterations=10), law=law)
    reference = run(_noisy(ex1), problem, **settings)
    assert reference.metadata["law_params"] == law.to_dict()
    plant = _noisy(ex1)
    camp = Campaign(problem, checkpoint=tmp_path / "c", **settings)
    for _ in range(2 * 81 + 4):
        camp.record(plant.run_trials(camp.next_input()[None])[0])
    camp.close()                                  # as after a crash
    camp = Campaign.resume(tmp_path / "c")
    assert camp.law == law
    while not camp.done:
        camp.record(plant.run_trials(camp.next_input()[None])[0])
    np.testing.assert_array_equal(camp.history().inputs, reference.inputs)
    np.testing.assert_array_equal(camp.history().outputs, reference.outputs)


def test_campaign_refuses_a_list_schedule_shorter_than_the_run(problem):
    law = ReciprocalIOCPLaw(schedule=Schedule("list", values=(1.0,) * 5))
    with pytest.raises(MasilcError, match="5 values for 6 learning updates"):
        Campaign(problem, law=law, options=RunOptions(iterations=6))
    Campaign(problem, law=law, options=RunOptions(iterations=5))
