"""The [faults] table: parsed into a network; every bad table is one line on stderr and exit 2."""

import textwrap

import numpy as np
import pytest

from masilc.cli import main
from masilc.scenario import load_scenario
from masilc.system.network import FaultyNetwork

from conftest import FAULTY_SCENARIO as BASE

GRAPH_A = """
[[faults.switching.graphs]]
laplacian = [[0.0, 0.0, 0.0], [-0.5, 0.5, 0.0], [0.0, 0.0, 0.0]]
pinning = [0.5, 0, 0]
"""
GRAPH_B = """
[[faults.switching.graphs]]
adjacency = [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.5, 0.0]]
pinning = [0.5, 0, 0]
"""


def write(tmp_path, faults, name="f.toml"):
    p = tmp_path / name
    p.write_text(textwrap.dedent(BASE) + textwrap.dedent(faults))
    return p


def test_minimal_table(tmp_path):
    sc = load_scenario(write(tmp_path, "[faults]\npacket_loss = 0.2\npolicy = \"hold\"\nseed = 5\n"))
    net = sc.network()
    assert isinstance(net, FaultyNetwork)
    assert net.seed == 5 and net.policy == "hold"
    np.testing.assert_array_equal(net.link_loss, np.full((3, 3), 0.2))
    np.testing.assert_array_equal(net.leader_loss, [0.2, 0.2, 0.2])
    assert sc.network(seed=9).seed == 9


def test_seed_defaults_to_the_noise_seed_and_no_table_is_a_perfect_network(tmp_path):
    sc = load_scenario(write(tmp_path, "[faults]\ndropout = [0.1, 0, 0.2]\n"))
    assert sc.network().seed == 4
    np.testing.assert_array_equal(sc.network().dropout, [0.1, 0, 0.2])
    assert load_scenario(write(tmp_path, "", "plain.toml")).network() is None


def test_switching_table(tmp_path):
    text = "[faults.switching]\nrule = \"sequence\"\nsequence = [0, 1, 1]\n" + GRAPH_A + GRAPH_B
    net = load_scenario(write(tmp_path, text)).network()
    assert [net.draw(k)["graph"] for k in range(4)] == [0, 1, 1, 0]
    np.testing.assert_array_equal(net.graphs[1].adjacency, [[0, 0, 0], [0, 0, 0], [0, 0.5, 0]])


def test_per_link_probabilities_and_delays(tmp_path):
    text = """
    [faults]
    packet_loss = [[0, 0, 0], [1, 0, 0], [0, 0.5, 0]]
    leader_loss = [0.1, 0, 0]
    policy = "drop"
    renormalise = true
    delay = [[0, 0, 0], [0, 0, 0], [0, 2, 0]]
    """
    net = load_scenario(write(tmp_path, text)).network()
    assert net.link_loss[1, 0] == 1.0 and net.delay[2, 1] == 2 and net.renormalise


BAD = [
    ("[faults]\npacket_loss = 1.2\n", "faults.packet_loss: a probability must lie in [0, 1], got 1.2"),
    ("[faults]\ndropout = -0.5\n", "faults.dropout: a probability must lie in [0, 1], got -0.5"),
    ("[faults]\nleader_loss = [0.1, 2, 0]\n", "faults.leader_loss: a probability must lie in [0, 1], got 2"),
    ("[faults]\npolicy = \"resend\"\n", "faults.policy: expected one of 'hold', 'drop', got 'resend'"),
    ("[faults]\nrenormalise = 1\n", "faults.renormalise: expected true or false"),
    ("[faults]\npacket_loss = [[0, 0], [0, 0]]\n", "faults.packet_loss: expected 3 rows, got 2"),
    ("[faults]\ndelay = 1.5\n", "faults.delay: expected an integer"),
    ("[faults]\nloss = 0.2\n", "faults.loss: unknown key"),
    ("[faults.switching]\nrule = \"cyclic\"\ngraphs = []\n", "faults.switching.graphs: expected one or more"),
    ("[faults.switching]\nrule = \"cyclic\"\n", "faults.switching.graphs: expected one or more"),
    ("[faults.switching]\nrule = \"often\"\n" + GRAPH_A, "faults.switching.rule: expected one of 'cyclic'"),
    ("[faults.switching]\n[[faults.switching.graphs]]\nlaplacian = [[0.5, -0.5], [-0.5, 0.5]]\npinning = [1, 0]\n",
     "faults.switching.graphs[0].laplacian: expected 3 rows, got 2"),
    ("[faults.switching]\n" + GRAPH_A, "faults.switching: Assumption 1 (joint form) violated: over a switching "
                                       "window the leader never reaches agent(s) 3"),
    ("[faults.switching]\nrule = \"sequence\"\nsequence = [0, 0]\n" + GRAPH_A + GRAPH_B,
     "never reaches agent(s) 3 (one pass of the sequence)"),
    ("[faults.switching]\nrule = \"sequence\"\nsequence = [0, 3]\n" + GRAPH_A + GRAPH_B,
     "faults.switching.sequence[1]: graph index 3 out of range 0..1"),
    ("[faults.switching]\nrule = \"random\"\nprobabilities = [0.7, 0.7]\n" + GRAPH_A + GRAPH_B,
     "faults.switching: probabilities must lie in [0, 1] and sum to 1"),
    ("[faults.switching]\nrule = \"cyclic\"\nprobabilities = [0.5, 0.5]\n" + GRAPH_A + GRAPH_B,
     "probabilities are only for rule = \"random\""),
]


@pytest.mark.parametrize("faults, message", BAD, ids=[m[:40] for _, m in BAD])
def test_bad_faults_table_exit_2_one_line(tmp_path, capsys, faults, message):
    path = write(tmp_path, faults)
    assert main(["check", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert message in err, err
    assert str(path) in err
