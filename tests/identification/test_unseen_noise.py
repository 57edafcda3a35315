"""Identification that cannot see its own noise (class 6).

The noise is estimated from the pre-perturbation outputs that every N-step experiment repeats
(identification/diagnostics.py); it is compared here with the true noise of the simulator, and an
estimate whose sign the data cannot support is refused with numbers, also for Q = 1.
"""

import warnings

import numpy as np
import pytest

import masilc
from masilc import ConvergenceWarning, IdentificationError
from masilc.identification.diagnostics import Z_REFUSE, NoiseProbe, diagnose

from conftest import pair_scenario
from harden_counts import record

TOPO = masilc.Topology([[0.0, 0.0], [-0.5, 0.5]], [0.8, 0.0])


def setting(N, std, seed=1):
    agents = [masilc.LTVAgent([[0.5]], [1.0], [1.0]), masilc.LTVAgent([[0.2]], [0.8], [1.25])]   # IOCP +1
    plant = masilc.MultiAgentSystem(agents, horizon=N, noise=masilc.GaussianNoise(std), rng=seed)
    return plant, masilc.ILCProblem(np.sin(np.arange(1, N + 1) / 5), TOPO, 0.0)


@pytest.mark.parametrize("std", [1e-3, 0.1, 1.0])
def test_noise_estimate_from_one_experiment_matches_the_simulator(std):
    """Q = 1 gives no variance over experiments, but the pre-perturbation samples show the noise."""
    plant, problem = setting(60, std)
    ident = masilc.identify(plant, problem.u0, delta=50.0 * std / 1e-3 if std < 1 else 60.0, repeats=1)
    est = np.array(ident.diagnostics["noise_std"])
    # N(N-1)/2 = 1770 differences per agent, correlated through the shared base trial: ~10 % spread
    ok = bool(np.all(np.abs(est / std - 1) < 0.25)) and ident.diagnostics["samples"] == 60 * 59 // 2
    record("6 identification noise", 1, ok)
    assert ok, (est, std)


def test_noise_probe_sees_exactly_the_pre_perturbation_noise():
    """Written from the definition: outputs before the perturbed step differ from the base only by noise."""
    rng = np.random.default_rng(0)
    M, N = 2, 5
    probe = NoiseProbe(M)
    base = rng.normal(size=(M, N))
    total, count = np.zeros(M), 0
    for s in range(N):
        y = rng.normal(size=(M, N))
        probe.add(s, y, base)
        total += ((y[:, :s] - base[:, :s]) ** 2).sum(axis=1)
        count += s
    np.testing.assert_allclose(probe.noise_std(), np.sqrt(total / (2 * count)))
    assert NoiseProbe(1).noise_std() is None
    record("6 identification noise", 1, 1)


def test_the_issue_case_is_refused_with_numbers():
    """Q = 1, noise std 5 against an IOCP of +1: refused before any learning trial, with the numbers."""
    outcomes = []
    for seed in range(6):
        plant, problem = setting(40, 5.0, seed)
        try:
            masilc.run(plant, problem, identification=masilc.IdentificationSpec(repeats=1),
                       options=masilc.RunOptions(iterations=5))
            outcomes.append((False, "ran"))
        except IdentificationError as exc:
            msg = str(exc)
            outcomes.append(("standard error" in msg and "noise std" in msg and "Q = 1" in msg, msg))
    record("6 identification noise", len(outcomes), sum(o[0] for o in outcomes))
    assert all(o[0] for o in outcomes), outcomes


def test_cli_refuses_the_issue_case(tmp_path, capsys):
    from harden_cli import judge

    p = tmp_path / "noisy.toml"
    p.write_text(pair_scenario("noisy", 30, 5, 'expr = "sin(t/5)"', """
[noise]
kind = "gaussian"
std = 5.0
seed = 2
[identification]
delta = 1.0
repeats = 1
"""))
    ok, detail = judge(["run", p, "--out", tmp_path / "out"], capsys, watch=tmp_path, expect="standard error")
    record("6 identification noise", 1, ok)
    assert ok, detail


def test_enough_delta_or_repeats_is_accepted_and_reported():
    outcomes = []
    for delta, Q in ((60.0, 1), (30.0, 10)):
        plant, problem = setting(30, 5.0)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ConvergenceWarning)
            h = masilc.run(plant, problem, identification=masilc.IdentificationSpec(delta=delta, repeats=Q),
                           options=masilc.RunOptions(iterations=3))
        d = h.identification.diagnostics
        outcomes.append(d["min_z"] >= Z_REFUSE and all(abs(s / 5.0 - 1) < 0.3 for s in d["noise_std"]))
    record("6 identification noise", len(outcomes), sum(outcomes))
    assert all(outcomes)


def test_a_weak_estimate_warns_and_bounds_the_rate():
    """Between the refuse and warn thresholds: a warning with the numbers and a rate bound above rho(I - P)."""
    iocp = np.full((2, 4), 1.0)
    P = TOPO.P
    with pytest.warns(ConvergenceWarning, match="carry little information"):
        d = diagnose(iocp, np.full((2, 4), 1.0), 1, np.array([0.25, 0.1]), 6, P=P)
    # z = 1 / (0.25 sqrt 2) = 2.83; r in 1 -+ 0.71: rho(I - 1.71 P) = max |1 - 1.71 * eig(P)|
    eig = np.linalg.eigvals(P)
    z = np.sqrt(8.0)
    expected = max(np.max(np.abs(1 - r * eig)) for r in (1 - 2 / z, 1 + 2 / z))
    ok = abs(d["min_z"] - z) < 1e-12 and abs(d["rate_bound"] - expected) < 1e-9 and not d["informative"]
    with pytest.raises(IdentificationError, match="cannot support the sign"):
        diagnose(iocp, np.full((2, 4), 1.0), 1, np.array([1.0, 0.1]), 6)
    record("6 identification noise", 2, ok + 1)
    assert ok, d


def test_huge_outputs_say_overflow_not_zero_iocp():
    class Huge:
        n_agents, horizon = 2, 4

        def run_trials(self, inputs):
            return 1.5e308 * np.sign(inputs.sum(axis=2, keepdims=True) - 0.5 + 1e-9) * np.ones_like(inputs)

    problem = masilc.ILCProblem(np.ones(4), TOPO, 0.0)
    try:
        masilc.run(Huge(), problem, options=masilc.RunOptions(iterations=2))
        ok, msg = False, "ran"
    except masilc.MasilcError as exc:
        msg = str(exc)
        ok = "overflow" in msg and "zero or near zero" not in msg
    record("9 messages", 1, ok)
    assert ok, msg


def _figure(text, name):
    import re
    return float(re.search(rf"{name} >= ([0-9.eE+-]+)", text).group(1))


def test_a_refusal_names_the_delta_and_repeats_that_would_identify_the_plant():
    """The δ and Q the refusal names give |IOCP|/se >= Z_WARN on the IOCP the mean over t estimates (Theorem 3)."""
    g, chi, delta, N = 0.05, np.array([0.02, 0.01]), 0.5, 40
    iocp = np.full((2, N), g)
    iocp[0, 7] = 1e-4                                   # one estimate the noise pushed to zero
    with pytest.raises(IdentificationError, match="too noisy to identify it at every t") as info:
        diagnose(iocp, np.full((2, N), delta), 1, chi, 6)
    text = str(info.value)
    d, q = _figure(text, "delta"), _figure(text, "repeats Q")
    # the mean over t of agent 1's estimates is its IOCP up to that one sample; with δ or Q as named, a plant of IOCP
    # g everywhere is identified at about the warning threshold (the figures are printed to 3 digits)
    m = float(np.mean(iocp[0]))
    z_delta = diagnose(np.full((2, N), m), np.full((2, N), d), 1, chi, 6, warn=False)["min_z"]
    z_q = diagnose(np.full((2, N), m), np.full((2, N), delta), int(q), chi, 6, warn=False)["min_z"]
    assert abs(z_delta / 4.0 - 1) < 5e-3 and 4.0 <= z_q < 4.0 * np.sqrt(q / (q - 1)), (z_delta, z_q, text)


def test_a_refusal_within_the_noise_says_the_iocp_is_not_identifiable():
    """Estimates of pure noise: the mean over t is within the noise too, and the named δ is a lower bound."""
    rng = np.random.default_rng(3)
    chi, delta, N = np.array([0.05, 0.05]), 0.5, 60
    se = chi[0] * np.sqrt(2.0) / delta
    iocp = se * rng.standard_normal((2, N))
    with pytest.raises(IdentificationError, match="not identifiable at this signal-to-noise ratio") as info:
        diagnose(iocp, np.full((2, N), delta), 1, chi, 6)
    j = int(str(info.value).split("agent ")[1].split(",")[0]) - 1
    bound = abs(float(np.mean(iocp[j]))) + 2 * se / np.sqrt(N)
    assert abs(_figure(str(info.value), "delta") / (delta * 4.0 * se / bound) - 1) < 5e-3
