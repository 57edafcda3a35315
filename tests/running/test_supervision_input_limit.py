"""The supervisor's input guard (masilc.running.supervision.input_guard): a step is scaled to input_limit, not stopped.

Checked against independent facts: a bisection on each agent's step factor,
the physics of a plant whose reference needs more than the limit allows
(the error floor the limit leaves), and the run left unwatched.
"""

from fractions import Fraction

import numpy as np

from masilc import ILCProblem, MultiAgentSystem, RunOptions, Safeguards, Topology, TrialFunctionPlant, run
from masilc.experiment import experiment
from masilc.running.campaign import Campaign
from masilc.running.supervision.input_guard import largest_steps, limited_step, pushing_at_limit
from masilc.scenario import load_scenario

from conftest import SMALL_SCENARIO, assert_resume_is_exact, model_free_law, run_model_free, write_scenario


def bisected_step(u, du, limit, rounds=200):
    """The largest s in [0, 1] with |u + s du| <= limit at every t, by bisection on the check itself."""
    ok = lambda s: bool(np.all(np.abs(u + s * du) <= limit))   # noqa: E731
    if ok(1.0):
        return 1.0, 1.0
    lo, hi = 0.0, 1.0
    for _ in range(rounds):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if ok(mid) else (lo, mid)
    return lo, hi


def exact_step(u, du, limit):
    """The largest s in [0, 1] with |u + s du| <= limit in exact rational arithmetic (the floats as given)."""
    best = Fraction(1)
    L = Fraction(limit)
    for x, d in zip(u.tolist(), du.tolist()):
        x, d = Fraction(x), Fraction(d)
        if d > 0:
            best = min(best, (L - x) / d)
        elif d < 0:
            best = min(best, (L + x) / -d)
    return float(max(best, Fraction(0)))


def test_the_scaled_step_keeps_the_limit_exactly_and_is_the_largest():
    rng = np.random.default_rng(7)
    R, N, L = 400, 12, 10.0
    u = rng.uniform(-L, L, (R, N))
    u[:40, 3] = L * (1 - 1e-15)                # inputs a rounding away from the limit
    u[40:60, 5] = -L
    du = rng.normal(0.0, 1.0, (R, N)) * 10.0 ** rng.uniform(-3, 3, (R, 1))
    s = largest_steps(u, du, L)
    assert s.shape == (R,) and np.all((0 <= s) & (s <= 1))
    sent = u + s[:, None] * du
    assert np.abs(sent).max() <= L                         # exactly: no sample beyond, not even by an ulp
    for j in range(R):
        lo, hi = bisected_step(u[j], du[j], L)
        # the largest: not below the exact (rational) largest step, not beyond what fits in floating point
        assert exact_step(u[j], du[j], L) * (1 - 1e-12) <= s[j] <= hi, (j, s[j], lo, hi)


def test_every_shorter_step_of_a_limited_step_keeps_the_limit_exactly():
    """The line search's smaller scales and the trust region's factors in [0, 1] on the cut step: never past L."""
    rng = np.random.default_rng(11)
    R, N, L = 300, 16, 1.5
    u = rng.uniform(-L, L, (R, N))
    at = rng.random((R, N)) < 0.2
    u[at] = np.sign(u[at]) * L                                  # samples at the limit, either side
    du = rng.normal(0.0, 1.0, (R, N)) * 10.0 ** rng.uniform(-2, 2, (R, 1))
    lim = limited_step(u, du, 1.0, L)
    pushing = at & (np.sign(du) == np.sign(u))
    assert np.array_equal(lim.held, pushing)                    # held: at the limit and pushed further out
    assert np.all(lim.direction[lim.held] == 0) and np.array_equal(lim.direction[~lim.held], du[~lim.held])
    assert lim.cut and lim.moves
    for scale in (1.0, 0.5, 2.0 ** -5):
        step = lim.step(scale)
        for trust in (1.0, 0.999999999, 0.3, 0.0):
            assert np.abs(u + trust * step).max() <= L
    # the free samples of each row: its factor is the largest that fits (the exact rational step of that part)
    for j in range(0, R, 17):
        free = ~lim.held[j]
        assert exact_step(u[j][free], du[j][free], L) * (1 - 1e-12) <= lim.factors[j] <= 1.0


def test_analytic_steps():
    # the first sample reaches +10 at s = 1/2, the second -10 at s = 3/4: 1/2
    assert largest_steps(np.array([[0.0, 5.0]]), np.array([[20.0, -20.0]]), 10.0)[0] == 0.5
    # a step inside the box is the law's own
    assert largest_steps(np.array([[1.0, -1.0]]), np.array([[2.0, -2.0]]), 10.0)[0] == 1.0
    # an input at the limit, pushed further: no positive step keeps it
    assert largest_steps(np.array([[10.0, 0.0]]), np.array([[1.0, 1.0]]), 10.0)[0] == 0.0
    # ... unless that sample is held (the active bound), which pushing_at_limit finds
    held = pushing_at_limit(np.array([[10.0, 0.0, -10.0]]), np.array([[1.0, 1.0, 1.0]]), 10.0)
    assert held.tolist() == [[True, False, False]]


#: Two agents x(t+1) = 0.3 x(t) + u(t), y = x, reference 1: y(1) = u(0) needs u(0) = 1, beyond the limit 0.9.
LIMITED = SMALL_SCENARIO.replace("iterations = 4", "iterations = 12") + """
[identification]
delta = 0.5
[safety]
input_limit = 0.9
"""


def test_a_run_that_stopped_at_the_limit_now_learns_to_the_floor_the_limit_leaves(tmp_path):
    sc = load_scenario(write_scenario(tmp_path, LIMITED))
    alone = experiment(sc, supervision=False).run()
    assert alone.metadata["stop_reason"] == "input_limit"     # the law's own step passes the limit
    h = experiment(sc).run()
    assert h.metadata["stop_reason"] == "completed"
    assert np.abs(h.inputs).max() <= 0.9
    e = h.true_error_max.max(axis=1)
    # with u(0) <= 0.9 agent 1's y(1) <= 0.9: max|e| cannot go below 0.1; the supervised run gets near it
    assert e[-1] >= 0.1 - 1e-12 and e[-1] < 0.12 and e.max() <= e[0]
    texts = [d["text"] for d in h.metadata["supervision"]["decisions"] if d["action"] == "input"]
    assert texts and all("step scaled to keep |u| <= 0.9" in t for t in texts)
    assert any("held at ±0.9" in t for t in texts)          # u(0) sits at the limit where the law pushes


def test_the_scaled_step_on_a_plant_counts_every_trial_and_resumes_exactly(tmp_path, uav):
    """The UAVs under input_limit 1.5 (their unconstrained inputs go beyond): every trial sent is within the
    limit and counted, and a campaign cut mid-run and resumed takes the same decisions."""
    problem = ILCProblem(uav.reference, uav.topology, uav.u0)
    sim = MultiAgentSystem([uav.agent] * 4, uav.N)
    sent = []

    def respond(u):
        sent.append(np.array(u))
        return sim.run_trials(u[None])[0]

    guard = Safeguards(input_limit=1.5)
    hist = run(TrialFunctionPlant(respond, 4, uav.N), problem, safeguards=guard,
               options=RunOptions(iterations=25, analysis=False))
    assert max(np.abs(u).max() for u in sent) <= 1.5
    assert len(sent) == hist.identification_trials + hist.learning_trials
    assert any(d["action"] == "input" for d in hist.metadata["supervision"]["decisions"])
    assert hist.metadata["stop_reason"] != "input_limit"
    e = hist.error_max.max(axis=1)        # noise-free: measured = true
    assert e[-1] < 0.5 * e[0] and e.max() <= (1 + 0.05) * e[0]

    opts = RunOptions(iterations=25, analysis=False)
    a, _ = assert_resume_is_exact(lambda folder: Campaign(problem, safeguards=guard, checkpoint=folder, options=opts),
                                  lambda i, u: sim.run_trials(u[None])[0], tmp_path, hist.identification_trials + 6)
    assert a.inputs.tobytes() == hist.inputs.tobytes()


def test_a_law_that_pushes_every_input_past_the_limit_stops_when_no_step_helps():
    """Once every sample sits at the limit where the law pushes, no positive step keeps |u| <= L: the run
    stops there with the reason, having sent the inputs at the limit (not beyond)."""
    problem = ILCProblem(np.ones(4), Topology(np.zeros((1, 1)), [1.0]), 0.0)
    plant = TrialFunctionPlant(lambda u: 0.1 * u, 1, 4)
    push = model_free_law("push-test", lambda k, u, xi: u + 1.0)     # pushes every input up: Δu = 1
    h = run_model_free(plant, problem, push, 10, safeguards=Safeguards(input_limit=0.5))
    assert h.metadata["stop_reason"] == "input_limit"
    assert "no positive step keeps |u| <= 0.5" in h.metadata["stop_detail"]
    assert h.inputs.shape[0] == 2 and np.array_equal(h.inputs[1], np.full((1, 4), 0.5))
