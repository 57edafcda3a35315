"""The masilc command line, in-process through main() and as the installed executable."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg

from masilc import History
from masilc.cli import main
from masilc.scenario import builtin_scenario_path, builtin_scenarios

from conftest import MINIMAL
from conftest import write_toml as write


@pytest.mark.parametrize("name", builtin_scenarios())
def test_every_shipped_scenario_runs(tmp_path, capsys, name):
    out = tmp_path / name
    assert main(["run", str(builtin_scenario_path(name)), "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    M, N, K = summary["agents"], summary["horizon"], summary["iterations"]
    assert (M, N) == (4, {"example1": 80, "example2": 80, "example3": 20, "robot_arms": 100}.get(name, 80))
    if name in ("example1_saturating", "robot_arms"):   # nonlinear agents: stopped by tolerance or safety
        assert K <= {"example1_saturating": 200, "robot_arms": 50}[name]
    else:
        assert K == {"example1": 40, "example2": 40, "example3": 60}.get(name, 80)  # the fault scenarios: K = 80
    for key in ("name", "rho", "spectral_radius", "asymptotic_rate", "monotonic_norm", "identification_trials",
                "iocp", "error_max", "true_error_max", "final_error_max"):
        assert key in summary, key
    assert abs(summary["rho"] - 0.9428) < 5e-5
    Q = summary["repeats"]
    assert summary["identification_trials"] == Q * (N + 1)
    assert np.array(summary["iocp"]).shape == (M, N)
    assert np.array(summary["error_max"]).shape == (K + 1, M)
    assert ("iocp_variance" in summary) == (Q > 1)
    hist = History.load(out / "history.npz")
    np.testing.assert_allclose(summary["error_max"], hist.error_max)
    np.testing.assert_allclose(summary["final_error_max"], hist.error_max[-1])
    for png in ("tracking_error.png", "outputs.png", "iocp.png"):
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not [p for p in out.iterdir() if p.name.endswith(".tmp")]
    assert "final max |e|" in capsys.readouterr().out


def test_run_options_override_the_file(tmp_path):
    assert main(["run", "example2", "--out", str(tmp_path / "a"), "--iterations", "3", "--seed", "7"]) == 0
    assert main(["run", "example2", "--out", str(tmp_path / "b"), "--iterations", "3", "--seed", "7"]) == 0
    assert main(["run", "example2", "--out", str(tmp_path / "c"), "--iterations", "3", "--seed", "8"]) == 0
    a, b, c = (json.loads((tmp_path / x / "summary.json").read_text()) for x in "abc")
    assert a["iterations"] == 3 and len(a["error_max"]) == 4
    assert a["error_max"] == b["error_max"]          # same seed, same numbers
    assert a["error_max"] != c["error_max"]


def test_example1_summary_meets_the_paper(tmp_path):
    assert main(["run", "example1", "--out", str(tmp_path)]) == 0
    s = json.loads((tmp_path / "summary.json").read_text())
    e = np.array(s["error_max"])
    assert np.all((e[0] > 1.1) & (e[0] < 1.3))
    assert e[40].max() < 5e-3
    assert s["monotone"] is True and s["paper_condition"] is True


def test_check_prints_the_figures(capsys):
    assert main(["check", str(builtin_scenario_path("example1"))]) == 0
    out = capsys.readouterr().out
    assert "M = 4" in out and "N = 80" in out
    assert "rho = ||I - P||_2 = 0.9428" in out
    assert "spectral radius of I - P = 0.8863" in out
    assert "Assumption 1 (leader reaches every agent): holds" in out
    assert "paper's condition rho < 1: holds" in out


def test_check_unreachable_agent_exits_2(tmp_path, capsys):
    bad = write(tmp_path, MINIMAL.replace("laplacian = [[0.5, -0.5], [-0.5, 0.5]]",
                                          "laplacian = [[0.0, 0.0], [0.0, 0.0]]"))
    assert main(["check", str(bad)]) == 2
    cap = capsys.readouterr()
    assert "violated, unreachable agent(s) 2" in cap.out
    assert cap.err.count("\n") == 1 and "agent(s) 2" in cap.err


@pytest.mark.parametrize("old, new, field", [
    ("horizon = 5", "horizon = -2", "horizon"),
    ("b = [1]", "b = [1, 1]", "agents[0].b"),
    ('values = [1, 2, 3, 4, 5]', 'expr = "__import__(\'os\').system(\'id\')"', "reference.expr"),
    ("iterations = 3", "iterations = 3\nunknown_key = 2", "unknown_key"),
])
@pytest.mark.parametrize("command", ["check", "run"])
def test_bad_file_exit_2_one_line_naming_the_field(tmp_path, capsys, old, new, field, command):
    bad = write(tmp_path, MINIMAL.replace(old, new))
    args = [command, str(bad)] + (["--out", str(tmp_path / "out")] if command == "run" else [])
    assert main(args) == 2
    err = capsys.readouterr().err
    assert err.startswith("masilc: error: ") and err.count("\n") == 1
    assert field in err and "Traceback" not in err
    assert not (tmp_path / "out" / "summary.json").exists()


def test_identified_zero_iocp_exit_2(tmp_path, capsys):
    # b(2) = 0, so c(3) b(2) = 0 violates Assumption 2.
    bad = write(tmp_path, MINIMAL.replace("b = [1]", 'b = ["tanh(1e6*(t - 2)**2)"]'))
    assert main(["run", str(bad), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "t = 2" in err and "Assumption 2" in err
    assert not (tmp_path / "out").exists() or not (tmp_path / "out" / "summary.json").exists()


def test_bad_arguments_exit_2(tmp_path, capsys):
    assert main(["run", "example1", "--out", str(tmp_path), "--iterations", "-1"]) == 2
    assert "--iterations" in capsys.readouterr().err
    f = tmp_path / "file"
    f.write_text("x")
    assert main(["run", "example1", "--out", str(f)]) == 2
    assert "not a directory" in capsys.readouterr().err
    assert main(["check", str(tmp_path / "nope.toml")]) == 2
    assert "no such file" in capsys.readouterr().err
    assert main(["run"]) == 2
    assert main(["frobnicate"]) == 2


def test_help_and_version(capsys):
    for args in (["--help"], ["run", "--help"], ["check", "--help"], ["reproduce", "--help"], ["--version"]):
        assert main(args) == 0
    assert "masilc 0.1.0" in capsys.readouterr().out


def test_summary_is_written_atomically(tmp_path, monkeypatch):
    """A crash while writing leaves neither a partial summary.json nor temporary files."""
    import masilc.results as results

    def exploding_write(data, path):
        raise OSError(28, "No space left on device", str(path))

    monkeypatch.setattr(results, "write_json", exploding_write)
    assert main(["run", "example1", "--out", str(tmp_path), "--iterations", "1"]) == 2
    assert not (tmp_path / "summary.json").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]


def test_atomic_write_keeps_old_file_on_failure(tmp_path):
    from masilc._io import atomic_write

    target = tmp_path / "summary.json"
    target.write_text("old")

    def half(fh):
        fh.write(b"{\"partial\": ")
        raise RuntimeError("interrupted")

    with pytest.raises(RuntimeError):
        atomic_write(target, half)
    assert target.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["summary.json"]


def test_reproduce_writes_every_figure(reproduced):
    out, report = reproduced
    for n in range(2, 11):
        figs = [f for f in report["figures"] if f.startswith(f"fig{n:02d}_")]
        assert len(figs) == 1, n
        assert (out / figs[0]).read_bytes()[:4] == b"\x89PNG"
    text = (out / "report.md").read_text()
    assert "| claim of the paper | paper | measured | verdict |" in text
    assert "not borne out" in text and "Why Example 3 does not converge" in text


def test_reproduce_rho_against_an_independent_computation(reproduced):
    _, report = reproduced
    L = np.array([[0.4, -0.4, 0, 0], [-0.2, 0.7, -0.5, 0], [0, -0.2, 0.7, -0.5], [0, 0, -0.2, 0.2]])
    P = L + np.diag([0.2, 0, 0, 0.2])
    rho = np.sqrt(np.max(np.linalg.eigvalsh((np.eye(4) - P).T @ (np.eye(4) - P))))
    assert report["numbers"]["example1"]["rho"] == pytest.approx(rho, abs=1e-12)
    assert round(rho, 4) == 0.9428


def test_reproduce_variance_matches_theorem3(reproduced):
    _, report = reproduced
    for ex, std in (("example2", 0.01), ("example3", 0.02)):
        for d, row in report["numbers"][ex]["by_delta"].items():
            theory = 2 * std**2 / float(d) ** 2
            assert row["theory_variance"] == pytest.approx(theory)
            # eq. 5.6 averaged over t: N*Q squared Gaussians -> relative sd sqrt(2/(N Q))
            n = len(row["variance"])
            assert abs(np.mean(row["variance"]) / theory - 1) < 5 * np.sqrt(2 / (n * 100))


def test_reproduce_zoh_against_expm(reproduced):
    out, report = reproduced
    wn, zeta, k, Ts = 15.0994, 1.1002, 106.3128, 0.05
    Ac = np.array([[0, 1, 0], [0, 0, 1], [0, -wn**2, -2 * zeta * wn]])
    Bc = np.array([0, 0, k * wn**2])
    aug = np.zeros((4, 4))
    aug[:3, :3], aug[:3, 3] = Ac, Bc
    E = scipy.linalg.expm(aug * Ts)
    hist = History.load(out / "example3" / "history.npz")
    # the identified IOCP of every UAV is c b = E[0, 3] (within noise: Q = 100, delta = 10, std 0.02)
    se = np.sqrt(2 * 0.02**2 / (100 * 10.0**2))
    assert np.all(np.abs(hist.identification.iocp - E[0, 3]) < 6 * se)
    claim = [c for c in report["claims"] if c["claim"].startswith("Eq. 5.10")][0]
    assert claim["verdict"] == "agrees"


def test_reproduce_example1_claims(reproduced):
    _, report = reproduced
    n1 = report["numbers"]["example1"]
    assert max(n1["error_max_iteration_40"]) < 5e-3
    assert all(1.1 < e < 1.3 for e in n1["error_max_iteration_0"])
    assert n1["iocp_max_abs_error"] < 1e-12


def test_installed_executable():
    exe = Path(sys.executable).with_name("masilc")
    assert exe.exists(), f"{exe} not installed"
    res = subprocess.run([str(exe), "--version"], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0 and res.stdout.strip() == "masilc 0.1.0"
    res = subprocess.run([str(exe), "check", "example3"], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0 and "N = 20" in res.stdout
    res = subprocess.run([str(exe), "check", "/nonexistent.toml"], capture_output=True, text=True, timeout=120,
                         env={**os.environ, "PYTHONWARNINGS": "ignore"})
    assert res.returncode == 2 and "Traceback" not in res.stderr and "no such file" in res.stderr


def test_reproduce_example3_prediction_matches_the_plant(reproduced):
    """Two paths to the same fact: e_k = T^k e_0 from identified data, and the learning loop on the plant."""
    _, report = reproduced
    n3 = report["numbers"]["example3"]
    assert n3["analysis"]["monotonic_norm"] > 1 > n3["analysis"]["asymptotic_rate"]
    assert n3["predicted_below_1e-3_iteration"] == n3["noise_free_run_below_1e-3_iteration"]
    assert n3["predicted_peak_iteration"] == n3["noise_free_run_peak_iteration"]
    assert n3["noise_free_run_final"] < 1e-6
    verdict = [c for c in report["claims"] if c["claim"].startswith("Example 3: after 60")][0]["verdict"]
    assert verdict == ("agrees" if n3["approaches_reference"] else "not borne out")


def test_check_predict_matches_the_run(tmp_path, capsys):
    """check --predict (lifted-model recursion) and run (trials on the plant) agree on Example 1."""
    import re

    assert main(["check", "example1", "--predict"]) == 0
    out = capsys.readouterr().out
    assert "||T||_2 = 0.9518 (monotone)" in out
    predicted = float(re.search(r", (\S+) at k = 40", out).group(1))
    assert main(["run", "example1", "--out", str(tmp_path)]) == 0
    final = max(json.loads((tmp_path / "summary.json").read_text())["final_error_max"])
    assert predicted == pytest.approx(final, rel=1e-3)


def test_check_predict_names_a_blow_up_instead_of_printing_inf(capsys):
    """Example 3's paper law passes 1e6 x the initial error within a few iterations of the model:
    check says where the forecast on the model alone stopped, with the finite value there, and prints no inf."""
    import re

    from masilc.analysis.forecast import BLOW_UP

    assert main(["check", "example3", "--predict"]) == 0
    out = capsys.readouterr().out
    line = next(s for s in out.splitlines() if s.strip().startswith("on the model alone"))
    assert "inf" not in line and "the forecast stops there" in line
    first, at, k = re.search(r"max \|e\| (\S+) at k = 0, (\S+) at k = (\d+):", line).groups()
    band = next(s for s in out.splitlines() if s.strip().startswith("forecast of the true max |e|"))
    # the band runs the law as the run does, supervised: it does not blow up, and says so in finite numbers
    assert "inf" not in band and float(re.search(r"median (\S+),", band).group(1)) < float(first)
    assert float(at) > BLOW_UP * float(first) and 0 < int(k) < 60
