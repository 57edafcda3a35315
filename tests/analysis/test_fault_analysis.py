"""Analysis under faults against independent computations and Monte Carlo; masilc check and robustness."""

import json
import textwrap

import numpy as np
import pytest

from masilc import IdentificationSpec, RunOptions, Topology
from masilc.analysis.convergence import lifted_error_map
from masilc.analysis.faults import network_analysis, shift_analysis
from masilc.cli import main
from masilc.scenario import builtin_scenario_path, load_scenario
from masilc.system.network import FaultyNetwork, Switching

from conftest import EX1_L, EX1_S
from conftest import FAULTY_SCENARIO as BASE


def ex1():
    return Topology(EX1_L, EX1_S)


def cut():
    L = EX1_L.copy()
    L[3] = 0.0
    return Topology(L, EX1_S)


def rho(A):
    return np.max(np.abs(np.linalg.eigvals(A)))


def test_periodic_switching_rate_and_the_sufficient_condition():
    a = network_analysis(FaultyNetwork(Switching([ex1(), cut()], "cyclic")))
    I = np.eye(4)
    by_hand = rho((I - cut().P) @ (I - ex1().P)) ** 0.5
    assert a.exact_rate == pytest.approx(by_hand, rel=1e-12)
    assert a.graph_rho == pytest.approx((np.linalg.norm(I - ex1().P, 2), np.linalg.norm(I - cut().P, 2)))
    assert a.sufficient == (max(a.graph_rho) < 1) and a.joint_unreachable == ()
    assert a.mean_rate is None and a.mean_square_rate is None


def test_drop_mean_map_is_the_expected_laplacian_and_mean_square_matches_monte_carlo():
    p = 0.3
    a = network_analysis(FaultyNetwork(ex1(), packet_loss=p, policy="drop"))
    A = ex1().adjacency * (1 - p)
    EP = np.diag(A.sum(axis=1)) - A + np.diag(EX1_S * (1 - p))
    assert a.mean_rate == pytest.approx(rho(np.eye(4) - EP), rel=1e-12)
    # Monte Carlo of e_{k+1} = (I - P_k) e_k with independent link masks, written here
    rng = np.random.default_rng(0)
    R, K = 20000, 40
    e = np.tile([1.0, -0.5, 0.8, 0.3], (R, 1))
    adj = ex1().adjacency
    norms = []
    for k in range(K):
        mask = rng.random((R, 4, 4)) >= p
        Ak = adj[None] * mask
        Sk = EX1_S[None] * (rng.random((R, 4)) >= p)
        xi = (Ak.sum(axis=2) + Sk) * e - np.einsum("rji,ri->rj", Ak, e)
        e = e - xi
        norms.append(np.sqrt((e ** 2).sum(axis=1).mean()))
    empirical = (norms[-1] / norms[-11]) ** 0.1
    assert empirical == pytest.approx(a.mean_square_rate, abs=0.01)
    assert a.mean_square_rate >= a.mean_rate - 1e-12   # Jensen
    assert any("no deterministic guarantee" in n for n in a.notes)


def test_hold_mean_rate_matches_monte_carlo_of_the_network():
    a = network_analysis(FaultyNetwork(ex1(), packet_loss=0.4, policy="hold"))
    R, K = 500, 40
    e0 = np.array([1.0, -0.5, 0.8, 0.3])
    E = np.zeros((R, K + 1, 4))
    for r in range(R):
        net = FaultyNetwork(ex1(), packet_loss=0.4, policy="hold", seed=r)
        e = e0.copy()
        for k in range(K + 1):
            E[r, k] = e
            xi, _ = net.consensus(k, -e[:, None], np.zeros(1))
            e = e - xi[:, 0]
    m = np.abs(E.mean(axis=0)).max(axis=1)
    assert (m[K] / m[K - 15]) ** (1 / 15) == pytest.approx(a.mean_rate, abs=0.01)


def test_dropout_has_no_figure_and_says_so():
    a = network_analysis(FaultyNetwork(ex1(), dropout=0.1))
    assert a.mean_rate is None and a.exact_rate is None
    assert "no convergence figure is computed" in a.notes[0]


def test_shift_floor_matches_a_simulated_recursion():
    rng = np.random.default_rng(1)
    M, N = 2, 3
    G = np.array([np.tril(rng.uniform(0.5, 1.0, (N, N))) for _ in range(M)])
    gains = 0.8 / np.array([np.diag(g) for g in G])
    P = np.array([[0.6, 0.0], [-0.4, 0.7]])
    T = lifted_error_map(G, gains, P)
    O = [rng.normal(size=(N, 2)), rng.normal(size=(N, 1))]
    sa = shift_analysis(T, O, std=0.1, bound=0.1)
    Ob = np.zeros((M * N, 3))
    Ob[:N, :2], Ob[N:, 2:] = O
    # e_{k+1} = T e_k - O (Δ_{k+1} - Δ_k), many independent chains
    R, K = 20000, 200
    d = rng.normal(0, 0.1, (R, 3))
    e = np.zeros((R, M * N))
    for _ in range(K):
        d_new = rng.normal(0, 0.1, (R, 3))
        e = e @ T.T - (d_new - d) @ Ob.T
        d = d_new
    np.testing.assert_allclose(e.std(axis=0).reshape(M, N), sa.std_constant, rtol=0.03)
    np.testing.assert_allclose(sa.std_decreasing, 0.1 * np.sqrt((Ob ** 2).sum(axis=1)).reshape(M, N))
    # bounded shifts: a worst-case-seeking sequence stays under the bound
    d = np.sign(rng.normal(size=(R, 3))) * 0.1
    e = np.zeros((R, M * N))
    worst = 0.0
    for _ in range(K):
        d_new = np.sign(rng.normal(size=(R, 3))) * 0.1
        e = e @ T.T - (d_new - d) @ Ob.T
        d = d_new
        worst = max(worst, np.abs(e).max())
    assert worst <= sa.bound_constant


def test_check_reports_the_joint_condition_and_the_rates(capsys):
    assert main(["check", "example1_switching"]) == 0
    out = capsys.readouterr().out
    I = np.eye(4)
    assert "Assumption 1, joint form (union over one cycle of all graphs): holds" in out
    assert f"exact asymptotic rate {rho((I - cut().P) @ (I - ex1().P)) ** 0.5:.4f}" in out
    assert f"||I - P_s||_2 = {np.linalg.norm(I - ex1().P, 2):.4f}, {np.linalg.norm(I - cut().P, 2):.4f}" in out
    assert main(["check", "example1_packet_loss"]) == 0
    out = capsys.readouterr().out
    net = load_scenario(builtin_scenario_path("example1_packet_loss")).network()
    assert f"converges at rate {network_analysis(net).mean_rate:.4f}" in out
    assert "no deterministic guarantee under random packet loss" in out
    assert main(["check", "example2_initial_shift"]) == 0
    assert "predicted stationary std of e" in capsys.readouterr().out


def test_robustness_command(tmp_path, capsys):
    path = tmp_path / "s.toml"
    path.write_text(textwrap.dedent(BASE) + "\n[faults]\npolicy = \"drop\"\n")
    out = tmp_path / "rb"
    assert main(["robustness", str(path), "--out", str(out), "--laws", "paper",
                 "--faults", "packet_loss=0:0.5,initial_shift=0:0.01", "--iterations", "6"]) == 0
    result = json.loads((out / "robustness.json").read_text())
    assert [(r["fault"], r["level"]) for r in result["rows"]] == [("packet_loss", 0.0), ("packet_loss", 0.5),
                                                                  ("initial_shift", 0.0), ("initial_shift", 0.01)]
    assert (out / "robustness.png").read_bytes()[:4] == b"\x89PNG" and "| 0.5 | paper |" in (out / "robustness.md").read_text()
    # level 0 is the plain run of the scenario
    from masilc import run

    sc = load_scenario(path)
    plain = run(sc.plant(), sc.problem(), identification=IdentificationSpec(delta=sc.delta, repeats=sc.repeats),
                options=RunOptions(iterations=6, analysis=False))
    assert result["rows"][0]["error_max_final_true"] == float(plain.true_error_max[-1].max())
    assert result["rows"][2]["error_max_final_true"] == result["rows"][0]["error_max_final_true"]
    assert result["rows"][1]["error_max_final_true"] != result["rows"][0]["error_max_final_true"]


@pytest.mark.parametrize("faults, message", [
    ("loss", "--faults: unknown fault 'loss'"),
    ("packet_loss=0:2", "--faults: packet_loss: a probability must lie in [0, 1]"),
    ("initial_shift=a", "--faults: initial_shift: levels must be numbers"),
])
def test_robustness_bad_arguments(tmp_path, capsys, faults, message):
    assert main(["robustness", "example1", "--out", str(tmp_path / "x"), "--faults", faults]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err
    assert not (tmp_path / "x").exists()


def test_robustness_records_a_point_whose_run_is_refused_and_goes_on(tmp_path, capsys):
    # shifts of std 0.05 make Example 1's delta = 1, Q = 1 identification unusable: that point is refused
    # by the identification diagnostics, recorded with its error, and the other points still run
    out = tmp_path / "rb"
    assert main(["robustness", "example1", "--out", str(out), "--laws", "paper",
                 "--faults", "initial_shift=0:0.05", "--iterations", "2"]) == 0
    rows = json.loads((out / "robustness.json").read_text())["rows"]
    assert [r["level"] for r in rows] == [0.0, 0.05]
    assert "error" not in rows[0] and rows[0]["error_max_final_true"] > 0
    assert rows[1]["stop_reason"] == "failed" and "standard error" in rows[1]["error"]
    assert rows[1]["error_max_final_true"] is None
    md = (out / "robustness.md").read_text()
    assert "| 0.05 | paper | failed |" in md and "failed: agent" in md
    assert "failed:" in capsys.readouterr().out
