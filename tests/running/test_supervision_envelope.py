"""The supervisor's safety envelope (masilc.running.supervision): the trust region on the predicted tracking error.

The target: the true max|e| of every supervised trial stays within
(1 + envelope) x the initial one (noise-free plants here, so the noise band
is 0), also where the law left alone grows without bound; legitimate
learning (packet loss) is not slowed down.
"""

import numpy as np
import pytest

from masilc import ILCProblem, LTVAgent, MasilcError, MultiAgentSystem, RunOptions, Topology, run
from masilc.laws.base import make_law
from masilc.running.campaign import Campaign
from masilc.running.supervision import Supervision, agent_trust, prediction_spread

from conftest import assert_resume_is_exact


M, N = 4, 30
PATH_L = np.array([[0.5, -0.5, 0, 0], [-0.5, 1, -0.5, 0], [0, -0.5, 1, -0.5], [0, 0, -0.5, 0.5]])


def nmp_agents():
    """y(t+1) = a1 y(t) − 0.5 y(t−1) + u(t) + b1 u(t−1); agents 1 and 3 have b1 = −1.6, a zero at 1.6
    (non-minimum-phase), agents 2 and 4 b1 = 0.4."""
    out = []
    for j in range(M):
        b1 = -1.6 if j % 2 == 0 else 0.4
        out.append(LTVAgent(A=[[1.2 - 0.05 * j, -0.5, b1], [1, 0, 0], [0, 0, 0]], b=[1.0, 0, 1], c=[1, 0, 0]))
    return out


@pytest.fixture(scope="module")
def nmp_problem():
    t = np.arange(1, N + 1)
    return ILCProblem(np.sin(np.pi * t / 15), Topology(PATH_L, [0.5, 0, 0, 0.5]), 0.0)


# ------------------------------------------------------------------ the per-agent pieces, against analytic values

def test_agent_trust_is_the_largest_step_within_the_bound():
    e, g = np.array([1.0, 0.5]), np.array([1.0, -0.5])
    # U(s) = max(|1 − s|, 0.5 + 0.5 s): the whole step fits a bound of 1
    assert agent_trust(e, g, 0.0, 1.0) == 1.0
    # with a margin of 0.5: U(s) = max(1 − s/2, 0.5 + s) <= 1 for s <= 1/2
    assert agent_trust(e, g, 0.5, 1.0) == pytest.approx(0.5, abs=1e-9)
    # the anchor itself beyond the bound 0.8 (U(0) = 1): feasible s in [0.2, 0.6]; the grid takes 1/2
    assert agent_trust(e, g, 0.0, 0.8) == 0.5
    # nothing fits: the agent holds its input
    assert agent_trust(e, g, 0.0, 0.1) == 0.0
    # a model error c = 0.5 measured at an amplitude 4 times smaller than the step's:
    # U(s) = max(|1 − s|, 0.5 + 0.5 s) + 0.5 max(s, 4 s²) <= 1 up to the root of 0.5 + 0.5 s + 2 s² = 1 (s > 1/3)
    s = agent_trust(e, g, 0.0, 1.0, model_error=0.5, ratio=4.0)
    assert s == pytest.approx((-0.5 + np.sqrt(0.25 + 4.0)) / 4.0, abs=1e-9)


def test_prediction_spread_bounds_the_n_step_models_error():
    """(Ĝ − G)Δu of an N-step identification (columns (y_s − y_0)/δ, one shared base trial), sampled: its std at
    every t stays within the spread and is not far below it."""
    rng = np.random.default_rng(0)
    n, sigma, delta, draws = 12, 0.05, 0.5, 4000
    G = np.tril(rng.normal(size=(n, n)))
    du = np.abs(rng.normal(size=n)) + 0.5            # one sign: the shared base trial's noise adds up
    base = rng.normal(size=(draws, n)) * sigma       # ω_0(t)
    cols = rng.normal(size=(draws, n, n)) * sigma    # ω_s(t) of perturbation trial s (index [draw, s, t])
    E = (np.swapaxes(cols, 1, 2) - base[:, :, None]) / delta   # E[t, s] = (ω_s(t) − ω_0(t)) / δ
    E = np.tril(E)                                    # a causal model: entries s <= t
    err = np.einsum("kts,s->kt", E, du)
    spread = prediction_spread(np.full(n, np.sqrt(2.0) * sigma / delta), du)
    std = err.std(axis=0)
    assert np.all(std <= 1.05 * spread) and np.all(std >= 0.6 * spread)
    # the independent-entries part alone would understate it
    assert np.any(std > 1.2 * np.sqrt(np.cumsum((np.sqrt(2.0) * sigma / delta * du) ** 2)))


# ------------------------------------------------------------------ behaviour

def test_nonminimum_phase_growth_is_held_within_the_envelope(nmp_problem):
    """The paper's law on non-minimum-phase agents grows by orders of magnitude; supervised, no trial's true
    max|e| passes 1.05 x the initial one (noise-free: the band is 0), and the error still falls."""
    plain = run(MultiAgentSystem(nmp_agents(), N), nmp_problem, law=make_law("paper"), supervision=False,
                options=RunOptions(iterations=30, analysis=False))
    e = plain.true_error_max.max(axis=1)
    assert e.max() > 1e3 * e[0]
    plant = MultiAgentSystem(nmp_agents(), N)
    hist = run(plant, nmp_problem, law=make_law("paper"), options=RunOptions(iterations=30, analysis=False))
    e = hist.true_error_max.max(axis=1)
    assert np.all(e <= (1 + Supervision().envelope) * e[0] * (1 + 1e-9))
    assert e[-1] < 0.7 * e[0] and hist.metadata["stop_reason"] == "completed"
    sup = hist.metadata["supervision"]
    assert sup["shortened_steps"] > 0 and any(d["action"] == "trust" for d in sup["decisions"])
    assert sup["envelope"] == pytest.approx(1.05 * e[0])
    assert np.all(np.isfinite(hist.inputs))


def stiffening_agents():
    """y(t+1) = a y(t) + u + 2 u|u| (an actuator whose gain 1 + 4|u| grows with the input), a = 0.5..0.8."""
    from masilc.system.nonlinear import NonlinearAgent

    def f(t, x, u, p):
        return [p["a"] * x[0] + u + 2.0 * u * np.abs(u)]

    return [NonlinearAgent(f, lambda t, x, p: x[0], [0.0], params={"a": 0.5 + 0.1 * j}) for j in range(M)]


@pytest.mark.parametrize("law", ["paper", "norm-optimal"])
def test_an_actuator_that_stiffens_is_held_within_the_envelope(nmp_problem, law):
    """Identified with δ = 0.05 at u0 = 0 the actuator's gain is 1; the input the task needs (|u| ~ 0.5) meets a
    gain of 3.  Unwatched, the law overflows the plant; supervised, no trial passes the envelope and it learns."""
    from masilc import IdentificationSpec

    ident = IdentificationSpec(delta=0.05)
    with pytest.raises(MasilcError, match="non-finite|inf"), np.errstate(over="ignore", invalid="ignore"):
        run(MultiAgentSystem(stiffening_agents(), N), nmp_problem, law=make_law(law), identification=ident,
            supervision=False, options=RunOptions(iterations=30, analysis=False))
    hist = run(MultiAgentSystem(stiffening_agents(), N), nmp_problem, law=make_law(law), identification=ident,
               options=RunOptions(iterations=30, analysis=False))
    e = hist.true_error_max.max(axis=1)
    assert np.all(e <= (1 + Supervision().envelope) * e[0] * (1 + 1e-9))
    assert e[-1] < 0.3 * e[0] and np.all(np.isfinite(hist.inputs))


def test_a_tighter_envelope_is_kept_too(nmp_problem):
    hist = run(MultiAgentSystem(nmp_agents(), N), nmp_problem, law=make_law("paper"),
               supervision={"envelope": 0.0}, options=RunOptions(iterations=20, analysis=False))
    e = hist.true_error_max.max(axis=1)
    assert np.all(e <= e[0] * (1 + 1e-9))
    # an agent whose step fits learns; one at the envelope whose step would raise some sample above it holds
    final = hist.true_error_max[-1]
    assert final.min() < 0.6 * e[0] and np.any(final == hist.true_error_max[0])


def test_resume_mid_trust_region_is_exact(tmp_path, nmp_problem):
    sim = MultiAgentSystem(nmp_agents(), N)
    law = make_law("paper")
    a, _ = assert_resume_is_exact(lambda folder: Campaign(nmp_problem, law=law, checkpoint=folder,
                                                          options=RunOptions(iterations=20, analysis=False)),
                                  lambda i, u: sim.run_trials(u[None])[0], tmp_path, N + 1 + 7)
    assert a.metadata["supervision"]["shortened_steps"] > 0


def test_packet_loss_learns_as_fast_as_unwatched():
    """A legitimate transient: lost packets make the law step on stale ξ.  The envelope predicts e from the
    inputs actually sent, which lost packets do not touch: the supervised run ends where the unwatched one does."""
    from masilc.experiment import experiment
    from masilc.scenario import builtin_scenario_path, load_scenario

    sc = load_scenario(builtin_scenario_path("example1_packet_loss"))
    watched = experiment(sc).run(analysis=False)
    plain = experiment(sc, supervision=False).run(analysis=False)
    e, p = watched.true_error_max.max(axis=1), plain.true_error_max.max(axis=1)
    assert watched.learning_trials == plain.learning_trials
    assert e[-1] <= 1.5 * p[-1] and e[-1] < 1e-3 * e[0]
    assert e.max() <= 1.05 * e[0]


# ------------------------------------------------------------------ settings



def test_envelope_settings_round_trip():
    s = Supervision(envelope=0.1, model_error=1.0)
    assert Supervision.from_dict(s.to_dict()) == s
    with pytest.raises(MasilcError, match="supervision envelope"):
        Supervision(envelope=float("nan"))


def test_trust_factors_of_many_rows_are_each_rows_largest_step():
    """Every row at once: each s_j is what the definition of agent_trust asks, checked on U_j written out here."""
    from masilc.running.supervision.envelope import trust_factors

    rng = np.random.default_rng(5)
    R, N = 300, 20
    e = rng.normal(0.0, 1.0, (R, N))
    g = rng.normal(0.0, 1.0, (R, N)) * 10.0 ** rng.uniform(-1, 1, (R, 1))
    m = np.abs(rng.normal(0.0, 0.1, (R, N)))
    c, r = np.abs(rng.normal(0.0, 0.3, R)), rng.uniform(0.0, 4.0, R)
    now = np.abs(e).max(axis=1)
    bound = now * rng.uniform(0.7, 1.5, R)       # some anchors within the bound, some beyond
    s = trust_factors(e, g, m, bound, c, r)

    def U(j, x):
        return np.max(np.abs(e[j] - x * g[j]) + x * m[j]) + c[j] * x + c[j] * max(0.0, r[j] * x * x - x)

    kinds = set()
    for j in range(R):
        if U(j, 1.0) <= bound[j]:
            assert s[j] == 1.0
            kinds.add("whole")
        elif U(j, 0.0) <= bound[j]:
            assert U(j, s[j]) <= bound[j] and U(j, s[j] + 1e-9) > bound[j]
            kinds.add("bisected")
        else:
            fitting = [2.0 ** -i for i in range(1, 7) if U(j, 2.0 ** -i) <= bound[j]]
            assert s[j] == (fitting[0] if fitting else 0.0)
            kinds.add("halved" if fitting else "held")
    assert {"whole", "bisected"} <= kinds
