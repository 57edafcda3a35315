"""Scenario files: shipped examples parse to the paper's systems; bad files name the field."""

import numpy as np
import pytest

from conftest import MINIMAL
from conftest import write_toml as write

from masilc.scenario import ScenarioError, builtin_scenario_path, builtin_scenarios, load_scenario

def test_builtin_scenarios_are_the_three_examples():
    assert builtin_scenarios() == ["example1", "example1_packet_loss", "example1_saturating", "example1_switching",
                                   "example2", "example2_initial_shift", "example3", "robot_arms"]


def test_example1_matches_the_paper_equations():
    sc = load_scenario(builtin_scenario_path("example1"))
    assert (sc.n_agents, sc.horizon, sc.iterations) == (4, 80, 40)
    t = np.arange(1, 81)
    np.testing.assert_allclose(sc.reference, 1.1 * np.sin(np.pi * t / 20) + 0.25 * np.cos(np.pi * t / 20))
    A, b, c = sc.agents[3].matrices(80)
    np.testing.assert_allclose(A[7, 2, 2], 0.237 - 0.27 * np.exp(-14))
    np.testing.assert_allclose(c[0], [6, 25, 60 + 30 * np.exp(-2)])  # c(1)
    np.testing.assert_allclose(b[5], [0, 0, 0.009])
    np.testing.assert_allclose(sc.u0, 0.1)
    np.testing.assert_allclose(sc.topology.pinning, [0.2, 0, 0, 0.2])


def test_example3_is_the_zoh_uav():
    sc = load_scenario(builtin_scenario_path("example3"))
    assert (sc.n_agents, sc.horizon, sc.iterations) == (4, 20, 60)
    assert sc.noise.std == 0.02
    A, b, _ = sc.agents[0].matrices(1)
    np.testing.assert_allclose(A[0], [[1, 0.0468, 0.0007], [0, 0.8314, 0.0222], [0, -5.0676, 0.0929]], atol=5e-5)
    np.testing.assert_allclose(b[0], [0.3409, 17.9218, 538.753], atol=5e-4)


def test_minimal_file_and_count(tmp_path):
    sc = load_scenario(write(tmp_path, MINIMAL))
    assert sc.n_agents == 2 and sc.repeats == 1 and sc.noise.kind == "none"
    np.testing.assert_array_equal(sc.delta, np.ones(5))


@pytest.mark.parametrize("old, new, match", [
    ('iterations = 3', 'iterations = 3\nbogus = 1', r"bogus: unknown key"),
    ('horizon = 5', 'horizon = 0', r"horizon: must be >= 1"),
    ('horizon = 5', 'horizon = "5"', r"horizon: expected an integer"),
    ('iterations = 3', 'iterations = -1', r"iterations: must be >= 0"),
    ('values = [1, 2, 3, 4, 5]', 'values = [1, 2, 3]', r"reference.values: expected 5 numbers, got 3"),
    ('values = [1, 2, 3, 4, 5]', 'values = [1, 2, 3, 4, 5]\nexpr = "t"', r"reference: give exactly one"),
    ('values = [1, 2, 3, 4, 5]', 'expr = "open(1)"', r"reference.expr.*function 'open' is not allowed"),
    ('pinning = [0.5, 0]', 'pinning = [0.5]', r"topology.pinning: expected 2 numbers"),
    ('pinning = [0.5, 0]', 'pinning = [0, 0]', r"topology: Assumption 1 violated.*agent\(s\) 1, 2"),
    ('laplacian = [[0.5, -0.5], [-0.5, 0.5]]', 'laplacian = [[0.5, -0.5], [-0.5, 0.4]]', r"topology: .*row sums must be zero"),
    ('A = [[0.5]]', 'A = [[0.5, 1]]', r"agents\[0\].A: expected 1 rows|agents\[0\].A: expected 1 columns"),
    ('b = [1]', 'b = [1, 2]', r"agents\[0\].b: expected a list of 1"),
    ('c = [1]', 'c = ["t.tofile(1)"]', r"agents\[0\].c\[0\].*attribute access is not allowed"),
    ('count = 2', 'count = 0', r"agents\[0\].count: must be >= 1"),
    ('count = 2', 'count = 2\ncolour = "red"', r"agents\[0\].colour: unknown key"),
    ('count = 2', 'count = 2\nu0 = [1, 2]', r"agents\[0\].u0: expected 5 numbers"),
    ('count = 2', 'count = 2\nx0 = [1, 2]', r"agents\[0\].x0: expected 1 numbers"),
])
def test_bad_fields_are_named(tmp_path, old, new, match):
    assert old in MINIMAL
    with pytest.raises(ScenarioError, match=match) as info:
        load_scenario(write(tmp_path, MINIMAL.replace(old, new, 1)))
    assert "s.toml" in str(info.value)


@pytest.mark.parametrize("extra, match", [
    ('[noise]\nkind = "pink"', r"noise: noise kind: expected one of"),
    ('[noise]\nkind = "gaussian"', r"noise: noise std: required"),
    ('[noise]\nkind = "gaussian"\nstd = -1.0', r"noise.std: must be >= 0"),
    ('[noise]\nkind = "uniform"\nbound = 0.1\nstd = 0.1', r"noise: noise std: not used"),
    ('[identification]\ndelta = 0', r"identification.delta: must be > 0"),
    ('[identification]\ndelta = [1, 1, -1, 1, 1]', r"identification.delta: every value must be > 0"),
    ('[identification]\nrepeats = 0', r"identification.repeats: must be >= 1"),
    ('[identification]\nQ = 3', r"identification.Q: unknown key"),
])
def test_bad_tables(tmp_path, extra, match):
    with pytest.raises(ScenarioError, match=match):
        load_scenario(write(tmp_path, MINIMAL.replace("[[agents]]", extra + "\n\n[[agents]]")))


def test_continuous_agent_and_its_errors(tmp_path):
    cont = MINIMAL.replace('A = [[0.5]]\nb = [1]\nc = [1]', 'continuous = { A = [[-1]], B = [1], C = [2], dt = 0.1 }')
    sc = load_scenario(write(tmp_path, cont))
    A, b, c = sc.agents[0].matrices(1)
    np.testing.assert_allclose(A[0, 0, 0], np.exp(-0.1))
    np.testing.assert_allclose(b[0, 0], 1 - np.exp(-0.1))      # ZOH of 1/(s+1)
    with pytest.raises(ScenarioError, match=r"continuous.A: .*must not depend on t"):
        load_scenario(write(tmp_path, cont.replace("A = [[-1]]", 'A = [["-t"]]')))
    with pytest.raises(ScenarioError, match=r"continuous.dt: must be > 0"):
        load_scenario(write(tmp_path, cont.replace("dt = 0.1", "dt = 0")))
    both = cont.replace("continuous", 'A = [[1]]\ncontinuous')
    with pytest.raises(ScenarioError, match=r"agents\[0\].A: give either A, b, c or continuous"):
        load_scenario(write(tmp_path, both))


def test_unreadable_and_invalid_toml(tmp_path):
    with pytest.raises(ScenarioError, match="no such file"):
        load_scenario(tmp_path / "missing.toml")
    with pytest.raises(ScenarioError, match="invalid TOML"):
        load_scenario(write(tmp_path, "name = \n"))
    with pytest.raises(ScenarioError, match=r"name: required key is missing"):
        load_scenario(write(tmp_path, MINIMAL.replace('name = "mini"', "")))


def test_adjacency_equals_laplacian(tmp_path):
    adj = MINIMAL.replace("laplacian = [[0.5, -0.5], [-0.5, 0.5]]", "adjacency = [[0, 0.5], [0.5, 0]]")
    a, b = load_scenario(write(tmp_path, adj, "a.toml")), load_scenario(write(tmp_path, MINIMAL, "b.toml"))
    np.testing.assert_array_equal(a.topology.laplacian, b.topology.laplacian)


def test_safety_table(tmp_path):
    sc = load_scenario(write(tmp_path, MINIMAL.replace("[[agents]]", "[safety]\ninput_limit = 3.5\n\n[[agents]]")))
    assert sc.safeguards.input_limit == 3.5 and sc.safeguards.error_limit is None
    with pytest.raises(ScenarioError, match=r"safety.max_input: unknown key"):
        load_scenario(write(tmp_path, MINIMAL.replace("[[agents]]", "[safety]\nmax_input = 3\n\n[[agents]]")))
    with pytest.raises(ScenarioError, match=r"safety.error_limit: must be > 0"):
        load_scenario(write(tmp_path, MINIMAL.replace("[[agents]]", "[safety]\nerror_limit = 0\n\n[[agents]]")))
