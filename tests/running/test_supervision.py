"""Supervision of the learning laws (masilc.running.supervision): faults, growth, limits, resume, drift."""

import json
import math

import numpy as np
import pytest

from masilc import ILCProblem, MasilcError, MultiAgentSystem, Safeguards, TrialFunctionPlant, run
from masilc import RunOptions
from masilc.cli import main
from masilc.running.campaign import Campaign
from masilc.running.supervision import (Supervision, agent_miss, error_band, noise_std_of, prediction_band)

from conftest import SMALL_SCENARIO, assert_resume_is_exact, model_free_law, run_model_free, write_scenario


class TrialPlant(TrialFunctionPlant):
    """A plant around ``respond(index, u) -> y``, the index counting every trial it ran."""

    def __init__(self, respond, M, N):
        self.sent = []
        super().__init__(self._trial, M, N)
        self._respond = respond

    def _trial(self, u):
        self.sent.append(np.array(u))
        return self._respond(len(self.sent) - 1, u)


def scaled_trial_plant(sim, fault_trial, factor=3.0):
    """``sim``'s response, secretly multiplied by ``factor`` at one trial."""
    def respond(i, u):
        y = sim.run_trials(u[None])[0]
        return factor * y if i == fault_trial else y
    return TrialPlant(respond, sim.n_agents, sim.horizon)


def measure(P, reference, outputs):
    """max_j,t |ξ| of each trial ``(K+1,)``: ξ = P (y_d − y) computed here from the outputs."""
    e = reference[None, None, :] - outputs
    return np.abs(np.einsum("ij,kjt->kit", P, e)).max(axis=(1, 2))


# ------------------------------------------------------------------ settings

def test_defaults_on_and_an_explicit_off():
    assert Supervision().enabled and not Supervision.off().enabled
    assert Supervision.from_dict(False) == Supervision.off()
    assert Supervision.from_dict(Supervision().to_dict()) == Supervision()


@pytest.mark.parametrize("table, match", [
    ({"rise": -1}, r"supervision rise: must be >= 0"),
    ({"false_alarm": 0.7}, r"supervision false_alarm: must be in \(0, 0.5\)"),
    ({"actions": ["halve", "jump"]}, r"unknown action 'jump'"),
    ({"actions": []}, r"supervision actions: expected a non-empty list"),
    ({"stop_ratio": 1.0}, r"stop_ratio: must be > 1"),
    ({"conservative_gain": 1.5}, r"conservative_gain: must be in \(0, 1\)"),
    ({"gain": 2}, r"supervision.gain: unknown key"),
    ({"enabled": "yes"}, r"supervision enabled: expected true or false"),
])
def test_bad_settings_name_what_is_wrong(table, match):
    with pytest.raises(MasilcError, match=match):
        Supervision.from_dict(table)


# ------------------------------------------------------------------ noise bands

def test_bands_hold_against_simulated_noise():
    """β and b_j bound the noise of max|ξ| and of ‖ω_k − ω_a‖ with probability >= 1 − α (checked by sampling)."""
    rng = np.random.default_rng(0)
    P = np.array([[1.2, 0.0, -0.5], [-1.0, 1.0, 0.0], [0.0, -0.5, 0.5]])
    sigma = np.array([0.1, 0.05, 0.2])
    N, alpha, draws = 30, 0.05, 4000
    beta = error_band(P, sigma, N, alpha).max()
    noise = rng.normal(size=(draws, 3, N)) * sigma[None, :, None]
    over = np.abs(np.einsum("ij,kjt->kit", P, noise)).max(axis=(1, 2)) > beta
    assert over.mean() <= alpha
    b = prediction_band(sigma, N, alpha)
    diff = (rng.normal(size=(draws, 3, N)) - rng.normal(size=(draws, 3, N))) * sigma[None, :, None]
    assert (np.linalg.norm(diff, axis=2) > b[None, :]).any(axis=1).mean() <= alpha
    # and they are not vacuous: half the band is crossed often
    assert (np.abs(np.einsum("ij,kjt->kit", P, noise)).max(axis=(1, 2)) > beta / 2).mean() > 0.2


def test_agent_miss_is_relative_to_the_predicted_change():
    assert agent_miss(np.ones(4), np.ones(4) * 1.5, 0.0) == pytest.approx(0.5)   # ‖0.5·1‖ / ‖1‖
    assert agent_miss(np.ones(4), np.ones(4) * 1.5, 1.0) == 0.0                  # within the band
    assert math.isinf(agent_miss(np.zeros(4), np.ones(4), 0.0))


def test_noise_std_comes_from_the_identification(ex1):
    from masilc.identification import identify
    from masilc.system.noise import GaussianNoise

    plant = MultiAgentSystem(ex1.agents, ex1.N, noise=GaussianNoise(0.05), rng=3)
    chi, source = noise_std_of(identify(plant, ex1.u0), 4)
    assert source == "identification trials"
    np.testing.assert_allclose(chi, 0.05, rtol=0.1)


# ------------------------------------------------------------------ decisions

def test_a_trial_secretly_scaled_by_3_is_taken_back(ex1, ex1_plant):
    problem = ILCProblem(ex1.reference, ex1.topology, ex1.u0)
    fault = ex1.N + 5     # plant trial N + k is learning trial k (k = 0 is the identification's base trial u0)
    plant = scaled_trial_plant(ex1_plant, fault)
    hist = run(plant, problem, options=RunOptions(iterations=10))
    sup = hist.metadata["supervision"]
    rejected = [d for d in sup["decisions"] if d["action"] == "reject"]
    assert [d["k"] for d in rejected] == [5] and rejected[0]["best_k"] == 4
    assert "against best" in rejected[0]["text"] and "step halved to 0.5" in rejected[0]["text"]
    assert rejected[0]["measured"] > 2 * rejected[0]["best"]
    assert sup["rejected_trials"] == 1
    U = hist.inputs
    # k = 6 goes back to k = 4's input with half the step that k = 5 had taken
    np.testing.assert_allclose(U[6] - U[4], 0.5 * (U[5] - U[4]), rtol=1e-12, atol=1e-15)
    # every plant trial is counted: identification, the faulty one and the repeat
    assert len(plant.sent) == hist.identification_trials + hist.learning_trials == ex1.N + 1 + 10
    # unwatched, the law learns from the faulty trial instead
    plain = run(scaled_trial_plant(ex1_plant, fault), problem, supervision=False,
                options=RunOptions(iterations=10))
    assert not np.allclose(plain.inputs[6] - plain.inputs[4], 0.5 * (plain.inputs[5] - plain.inputs[4]))
    assert plain.metadata["supervision"] == {"enabled": False}
    # and where nothing goes wrong, supervision changes nothing
    np.testing.assert_array_equal(run(ex1_plant, problem, options=RunOptions(iterations=10)).inputs,
                                  run(ex1_plant, problem, supervision=False, options=RunOptions(iterations=10)).inputs)


def test_noise_free_growth_is_held_at_or_below_the_initial_error(uav):
    """Example 3's UAVs: the paper's law grows by orders of magnitude; supervised, no trial is worse than u0's."""
    problem = ILCProblem(uav.reference, uav.topology, uav.u0)
    sim = MultiAgentSystem([uav.agent] * 4, uav.N)
    P = uav.topology.P
    plain = run(sim, problem, supervision=False, options=RunOptions(iterations=30, analysis=False))
    grown = measure(P, uav.reference, plain.true_outputs)
    assert grown.max() > 100 * grown[0]
    hist = run(sim, problem, options=RunOptions(iterations=30, analysis=False))
    m = measure(P, uav.reference, hist.true_outputs)
    best = np.minimum.accumulate(m)
    rise, floor = Supervision().rise, Supervision().floor
    assert np.all(m <= (1 + rise) * best + floor * m[0]) and m[-1] < m[0]   # within rise of the best before it
    assert hist.metadata["stop_reason"] == "completed"
    # with rise = 0 no trial is above the initial one (the model is exact: each step is checked before it is sent)
    strict = run(sim, problem, supervision={"rise": 0.0}, options=RunOptions(iterations=30, analysis=False))
    m = measure(P, uav.reference, strict.true_outputs)
    assert np.all(m <= m[0] * (1 + floor)) and m[-1] < 0.5 * m[0]
    e = strict.true_error_max.max(axis=1)
    assert e[-1] < e[0]


def test_a_plant_that_answers_the_wrong_way_is_stopped_or_identified_again(ex1, ex1_plant):
    """After identification the plant's response to input changes flips sign: every step makes things worse."""
    problem = ILCProblem(ex1.reference, ex1.topology, ex1.u0)
    base = ex1_plant.run_trials(np.full((1, 4, ex1.N), ex1.u0))[0]

    def respond(i, u):
        y = ex1_plant.run_trials(u[None])[0]
        return y if i <= ex1.N else 2 * base - y

    plain = run(TrialPlant(respond, 4, ex1.N), problem, supervision=False,
                options=RunOptions(iterations=40, analysis=False))
    assert plain.error_max[-1].max() > 1e3 * plain.error_max[0].max()
    # without re-identification: line search, escalations, then a stop with the reason
    plant = TrialPlant(respond, 4, ex1.N)
    hist = run(plant, problem, supervision={"actions": ["halve", "conservative", "stop"]},
               options=RunOptions(iterations=200, analysis=False))
    meta = hist.metadata
    assert meta["stop_reason"] == "supervision" and hist.iterations < 60
    assert "exhausted" in meta["stop_detail"]
    sup = meta["supervision"]
    assert np.array_equal(hist.inputs[sup["best_iteration"]], hist.inputs[0])   # u0 (or u0 measured again)
    assert any(d["action"] == "escalate" for d in sup["decisions"])
    assert any(d["action"] == "remeasured" for d in sup["decisions"])
    m = measure(ex1.P, ex1.reference, hist.outputs)
    assert m.max() <= Supervision().stop_ratio * m[0]
    assert len(plant.sent) == hist.identification_trials + hist.learning_trials
    # with it (the default): the model identified again around the best input describes the flipped plant
    plant = TrialPlant(respond, 4, ex1.N)
    hist = run(plant, problem, options=RunOptions(iterations=200, analysis=False))
    sup = hist.metadata["supervision"]
    assert sup["reidentifications"] >= 1 and sup["reidentification_trials"] == sup["reidentifications"] * (ex1.N + 1)
    assert hist.error_max[-1].max() < 1e-3 * hist.error_max[0].max()
    assert len(plant.sent) == hist.identification_trials + hist.learning_trials


def test_a_non_finite_update_is_never_sent(ex1, ex1_plant):
    problem = ILCProblem(ex1.reference, ex1.topology, ex1.u0)
    plant = TrialPlant(lambda i, u: ex1_plant.run_trials(u[None])[0], 4, ex1.N)
    blow_up = model_free_law("blow-up-test", lambda k, u, xi: (u + 0.2 * xi) * (np.inf if k == 3 else 1.0))
    hist = run_model_free(plant, problem, blow_up, 10)
    assert hist.metadata["stop_reason"] == "non_finite_input"
    assert all(np.all(np.isfinite(u)) for u in plant.sent) and len(plant.sent) == 4


def test_an_input_beyond_the_limit_is_never_sent(uav):
    problem = ILCProblem(uav.reference, uav.topology, uav.u0)
    sim = MultiAgentSystem([uav.agent] * 4, uav.N)
    plant = TrialPlant(lambda i, u: sim.run_trials(u[None])[0], 4, uav.N)
    hist = run(plant, problem, safeguards=Safeguards(input_limit=1.5), supervision={"precheck": False},
               options=RunOptions(iterations=40, analysis=False))
    assert max(np.abs(u).max() for u in plant.sent) <= 1.5
    assert any(d["action"] == "input" for d in hist.metadata["supervision"]["decisions"])
    assert hist.metadata["stop_reason"] in ("completed", "supervision", "input_limit")
    assert len(plant.sent) == hist.identification_trials + hist.learning_trials


# ------------------------------------------------------------------ checkpoint / resume

@pytest.mark.parametrize("case", ["faults", "flipped"])
def test_resume_mid_supervision_gives_the_same_decisions_and_numbers(tmp_path, ex1, ex1_plant, case):
    """Cut mid-line-search (three faulty trials) or mid-re-identification (a plant that flips after identification)."""
    problem = ILCProblem(ex1.reference, ex1.topology, ex1.u0)
    base = ex1_plant.run_trials(np.full((1, 4, ex1.N), ex1.u0))[0]
    faults = {ex1.N + 3, ex1.N + 4, ex1.N + 9}     # learning trials k = 3, 4 and 9

    def respond(i, u):
        y = ex1_plant.run_trials(u[None])[0]
        if case == "flipped":
            return y if i <= ex1.N else 2 * base - y
        return 3.0 * y if i in faults else y

    K = 14 if case == "faults" else 200   # re-identification needs twice its N + 1 trials left

    def started(hist):
        return [d["k"] for d in hist.metadata["supervision"]["decisions"] if d["action"] == "reidentify"]

    def mid_reidentification(part):
        if case == "flipped":
            assert part.loop.supervisor._session is not None       # cut in the middle of the re-identification

    def cut(whole):
        return ex1.N + 1 + (5 if case == "faults" else started(whole)[0] + 10)

    a, _ = assert_resume_is_exact(lambda folder: Campaign(problem, checkpoint=folder, options=RunOptions(iterations=K)),
                                  respond, tmp_path, cut, at_cut=mid_reidentification)
    assert (case == "flipped") == bool(started(a))
    assert a.metadata["supervision"]["rejected_trials"] >= 2


# ------------------------------------------------------------------ drift

def test_drift_refinement_with_forgetting_and_supervision_keep_the_error_down(ex1):
    """The agents' input gain drifts by 1 % per 10 trials (y = y_free + (1 + 0.001 i)(y(u) − y_free)): RLS
    refinement with (stabilised) forgetting follows it, unwatched (its covariance cannot wind up, as plain
    exponential forgetting's did, which ran away here) and supervised; both stay near their floor."""
    from masilc.laws.adaptive import AdaptiveLaw
    from masilc.laws.base import make_law
    from conftest import ex1_reference

    N, K = 20, 150
    sim = MultiAgentSystem(ex1.agents, N)
    problem = ILCProblem(ex1_reference(N, period=5.0), ex1.topology, ex1.u0)
    free = sim.run_trials(np.zeros((1, 4, N)))[0]

    def plant():
        return TrialPlant(lambda i, u: free + (1.0 + 0.001 * i) * (sim.run_trials(u[None])[0] - free), 4, N)

    law = AdaptiveLaw(base=make_law("paper"), refine="rls", forgetting=0.9)
    alone = run(plant(), problem, law=law, supervision=False, options=RunOptions(iterations=K, analysis=False))
    e = alone.error_max.max(axis=1)
    assert e.max() <= e[0] * (1 + 1e-9) and e[-1] < 0.05 * e[0]
    p = plant()
    hist = run(p, problem, law=law, options=RunOptions(iterations=K, analysis=False))
    e = hist.error_max.max(axis=1)     # the plant has no noise: measured = true
    assert e.max() <= (1 + Supervision().rise) * e[0] and e[-1] < 0.05 * e[0]
    assert hist.metadata["stop_reason"] == "completed"
    assert len(p.sent) == hist.identification_trials + hist.learning_trials


# ------------------------------------------------------------------ scenario table and CLI

def test_scenario_table_reaches_the_run(tmp_path):
    from masilc.scenario import load_scenario

    path = write_scenario(tmp_path, SMALL_SCENARIO + "[supervision]\nmax_halvings = 2\nactions = [\"halve\", \"stop\"]\n")
    sc = load_scenario(path)
    assert sc.supervision == Supervision(max_halvings=2, actions=("halve", "stop"))
    off = load_scenario(write_scenario(tmp_path, SMALL_SCENARIO + "[supervision]\nenabled = false\n"))
    assert not off.supervision.enabled


@pytest.mark.parametrize("table, field", [
    ("enabled = 1", "supervision.enabled"),
    ("max_halvings = -1", "supervision.max_halvings"),
    ("actions = \"halve\"", "supervision.actions"),
    ("actions = [\"halve\", \"retry\"]", "supervision.actions"),
    ("rise = \"big\"", "supervision.rise"),
    ("stop_ratio = 0.5", "supervision.stop_ratio"),
    ("speed = 2", "supervision.speed"),
    ("envelope = -0.1", "supervision.envelope"),
    ("model_error = \"big\"", "supervision.model_error"),
])
def test_bad_supervision_tables_exit_2_with_one_line(tmp_path, capsys, table, field):
    path = write_scenario(tmp_path, SMALL_SCENARIO + "[supervision]\n" + table + "\n")
    assert main(["run", path, "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and field in lines[0] and "Traceback" not in err
    assert not (tmp_path / "out" / "summary.json").exists()


def test_decisions_reach_summary_json(tmp_path):
    path = write_scenario(tmp_path, SMALL_SCENARIO)
    assert main(["run", path, "--out", str(tmp_path / "out")]) == 0
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    sup = summary["metadata"]["supervision"]
    assert sup["enabled"] and sup["settings"] == Supervision().to_dict() and isinstance(sup["decisions"], list)


# ------------------------------------------------------------------ compare table and report

def test_compare_table_shows_what_the_supervisor_did(tmp_path):
    from masilc.compare import compare
    from masilc.laws.base import make_law
    from masilc.scenario import builtin_scenario_path, load_scenario

    sc = load_scenario(builtin_scenario_path("example3"))      # the UAVs, whose error grows under the paper's law
    laws = [("paper", make_law("paper")), ("paper unwatched", make_law("paper"))]
    result = compare(sc, laws, tmp_path, iterations=8, supervision={"paper unwatched": False})
    watched, plain = result["laws"]
    assert plain["taken_back"] is None and plain["supervision"] == "off"
    assert watched["taken_back"] is not None and watched["supervision_decisions"]
    assert watched["peak_ratio"] <= 1 + Supervision().rise < 10 < plain["peak_ratio"]   # true errors, noise-free
    md = (tmp_path / "comparison.md").read_text()
    assert "| taken back |" in md and "- paper, supervision on:" in md
    assert watched["supervision_decisions"][0] in md


def test_run_report_lists_the_decisions(tmp_path, ex1, ex1_plant):
    from masilc.reports.run_page import write_run_report

    problem = ILCProblem(ex1.reference, ex1.topology, ex1.u0)
    hist = run(scaled_trial_plant(ex1_plant, ex1.N + 5), problem,
               options=RunOptions(iterations=8, analysis=False))
    text = hist.metadata["supervision"]["decisions"][0]["text"]
    page = write_run_report(hist, tmp_path / "report.html", name="fault").read_text()
    assert "step halved to 0.5" in text and text.replace("'", "&#x27;") in page


# ------------------------------------------------------------------ the nonlinear example (robot arms)

def test_robot_arms_equal_a_per_step_loop():
    """The batched arms against a plain loop over arms and samples (semi-implicit Euler, module doc)."""
    from masilc.beyond_nonlinear import RobotArms

    arms = RobotArms(12, dt=0.05)
    U = np.random.default_rng(1).normal(size=(2, 4, 12))
    Y = arms.run_trials(U)
    for b in range(2):
        for j in range(4):
            th = w = 0.0
            for t in range(12):
                tau = U[b, j, t] - arms.b[j] * w - arms.c[j] * math.tanh(w / 0.05) - arms.mgl[j] * math.sin(th)
                w += 0.05 * tau / arms.J[j]
                th += 0.05 * w
                assert Y[b, j, t] == pytest.approx(th, rel=1e-12, abs=1e-15)
    with pytest.raises(MasilcError, match="non-finite"):
        arms.run_trials(np.full((1, 4, 12), np.nan))


def test_supervision_holds_the_nonlinear_arms_where_the_unwatched_law_runs_away():
    from masilc.beyond_nonlinear import RobotArms, arms_problem

    N, K = 30, 25
    problem = arms_problem(N)
    plain = run(RobotArms(N), problem, supervision=False, options=RunOptions(iterations=K, analysis=False))
    watched = run(RobotArms(N), problem, options=RunOptions(iterations=K, analysis=False))
    e_plain, e = plain.true_error_max.max(axis=1), watched.true_error_max.max(axis=1)
    assert e_plain.max() > 1e3 * e_plain[0]
    assert np.all(np.isfinite(watched.inputs)) and e.min() < e[0]
    m = measure(problem.topology.P, problem.reference, watched.true_outputs)
    kept = np.minimum.accumulate(m)
    assert m.max() <= Supervision().stop_ratio * m[0] and kept[-1] < m[0]


def test_reidentification_around_the_best_input_is_a_newton_step_on_the_arms():
    """Norm-optimal ILC on the arms: its model (identified at u0 = 0) stops predicting; identified again
    around the best input, the law goes on from there at least as far; every perturbation trial is a counted
    learning trial."""
    from masilc.beyond_nonlinear import RobotArms, arms_problem
    from masilc.laws.base import make_law

    N, K = 20, 150
    problem = arms_problem(N)
    stale = run(RobotArms(N), problem, law=make_law("norm-optimal"),
                supervision={"actions": ["halve", "conservative", "stop"]},
                options=RunOptions(iterations=K, analysis=False))
    arms = RobotArms(N)
    sent = []
    plant = TrialPlant(lambda i, u: sent.append(1) or arms.run_trials(u[None])[0], 4, N)
    hist = run(plant, problem, law=make_law("norm-optimal"), options=RunOptions(iterations=K, analysis=False))
    sup = hist.metadata["supervision"]
    assert sup["reidentifications"] >= 1 and sup["reidentification_trials"] == sup["reidentifications"] * (N + 1)
    assert any("identified around" in d["text"] for d in sup["decisions"])
    e_stale, e = stale.true_error_max.max(axis=1), hist.error_max.max(axis=1)   # the arms have no noise
    assert stale.metadata["supervision"]["reidentifications"] == 0
    assert e.min() <= e_stale.min() and "on the model identified at k =" in sup["law_now"]
    assert len(sent) == hist.identification_trials + hist.learning_trials == (N + 1) + K


def test_a_run_whose_error_keeps_growing_stops_long_before_overflow(ex1, ex1_plant):
    """Every learning trial answers 4 x larger than the last (no limit set): the line search runs out and the
    run stops as diverging, with the reason, at a few times the initial error."""
    problem = ILCProblem(ex1.reference, ex1.topology, ex1.u0)

    def respond(i, u):
        y = ex1_plant.run_trials(u[None])[0]
        return y * 4.0 ** max(0, i - ex1.N)

    plant = TrialPlant(respond, 4, ex1.N)
    hist = run(plant, problem, supervision={"actions": ["halve"], "max_halvings": 2},
               options=RunOptions(iterations=100, analysis=False))
    meta = hist.metadata
    assert meta["stop_reason"] == "diverging" and "past 10 × the initial" in meta["stop_detail"]
    m = measure(ex1.P, ex1.reference, hist.outputs)
    assert hist.iterations <= 6 and m.max() < 1e3 * m[0]
