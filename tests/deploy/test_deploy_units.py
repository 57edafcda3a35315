"""Deployed runtime, in one process: messages, endpoints, the per-agent law path, bad input."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from conftest import SMALL_SCENARIO, write_scenario

pytest.importorskip("zenoh")   # masilc[deploy], in the test extra

from masilc.cli import main  # noqa: E402
from masilc.deploy import wire
from masilc.deploy.endpoints import parse_endpoint
from masilc.deploy.local import DISTRIBUTED, SimulatedAgentPlant, agent_law_state, agent_view, check_distributed
from masilc.errors import MasilcError
from masilc.experiment import experiment
from masilc.identification.design import NStepDesign
from masilc.laws.base import make_law
from masilc.laws.reciprocal import consensus_error
from masilc.problem import ILCProblem
from masilc.scenario import builtin_scenario_path, load_scenario
from masilc.system.network import FaultyNetwork
from masilc.system.topology import Topology


# -- messages ------------------------------------------------------------------

def test_message_round_trip_and_refusals():
    values = np.array([1.5, -2.0, 3e-300])
    msg = wire.Message("run-1", 7, 2, "output", values)
    data = wire.encode(msg)
    back = wire.decode(data, "masilc/run-1/7/2")
    assert (back.run, back.k, back.agent, back.kind) == ("run-1", 7, 2, "output")
    assert np.array_equal(back.values, values)
    with pytest.raises(wire.WireError, match="sent under"):
        wire.decode(data, "masilc/run-1/7/3")          # a key that is not the header's sender
    with pytest.raises(wire.WireError, match="magic"):
        wire.decode(b"hello")
    with pytest.raises(wire.WireError, match="payload"):
        wire.decode(data[:-1])
    nan = wire.encode(wire.Message("run-1", 0, 0, "output", np.array([np.nan])))
    with pytest.raises(wire.WireError, match="non-finite"):
        wire.decode(nan)
    forged = data.replace(b'"k":7', b'"k":true')
    with pytest.raises(wire.WireError, match="wrong type"):
        wire.decode(forged)
    stop = wire.decode(wire.encode(wire.Message("r", 3, 1, "stop", np.zeros(0))), "masilc/r/stop/1")
    assert stop.kind == "stop" and stop.values.size == 0


@pytest.mark.parametrize("text, ok", [("tcp/127.0.0.1:7447", True), ("tls/robot-2.lab:7447", True),
                                      ("udp/[::1]:80", True), ("unixsock-stream/tmp/s", True),
                                      ("tcp/127.0.0.1:abc", False), ("tcp/127.0.0.1", False),
                                      ("http/1.2.3.4:80", False), ("127.0.0.1:7447", False),
                                      ("tcp/[zz]:1", False), ("tcp/127.0.0.1:70000", False)])
def test_endpoints(text, ok):
    if ok:
        assert parse_endpoint(text) == text
    else:
        with pytest.raises(MasilcError, match="--listen"):
            parse_endpoint(text)


def test_run_id_must_fit_one_key_chunk():
    assert wire.check_run_id("ex1_run-3.b") == "ex1_run-3.b"
    for bad in ("", "a/b", "a*", "x" * 65, "run id"):
        with pytest.raises(MasilcError, match="--run-id"):
            wire.check_run_id(bad)


# -- what one agent holds ----------------------------------------------------------

@pytest.mark.parametrize("kind, params", [("paper", {}), ("p-type", {"gain": 0.5}), ("pd-type", {"gain": 0.5}),
                                          ("gradient", {}), ("norm-optimal", {"weight": 0.01}),
                                          ("constrained", {"limit": 20.0}), ("momentum", {"momentum": 0.3}),
                                          ("averaged", {"start": 3, "final": 8}), ("polynomial", {})])
def test_one_agent_law_equals_the_vectorised_law_bit_for_bit(kind, params):
    """A deployed agent initialises its law on a one-agent problem from its own identification and
    runs agent_step; the centralised run initialises on all agents and runs step.  Same bits."""
    assert kind in DISTRIBUTED
    s = load_scenario(builtin_scenario_path("example1"))
    plant, problem, M = s.plant(), s.problem(), s.n_agents
    law = make_law(kind, **params)
    lifted = "full" if law.needs == "lifted" else "none"
    design = NStepDesign(delta=s.delta, repeats=1)
    everyone = design.session(problem.u0, lifted=lifted)
    Y = plant.run_trials(everyone.pending())
    everyone.record(Y)
    state = law.init(problem, everyone.result())
    agents = []
    for j in range(M):
        own = design.session(problem.u0[j][None], lifted=lifted)
        own.record(Y[:, j:j + 1])
        alone = ILCProblem(s.reference, Topology([[0.0]], [1.0]), problem.u0[j][None])
        agents.append(agent_law_state(law, alone, problem, own.result()))
    u = problem.u0.copy()
    for k in range(8):
        y = plant.run_trials(u[None])[0]
        xi = consensus_error(y, s.reference, s.topology)
        u_next, state = law.step(state, k, u, y, xi)
        mine = np.empty_like(u)
        for j in range(M):
            mine[j], agents[j] = law.agent_step(agents[j], k, u[j], y[j], xi[j])
        assert np.array_equal(mine, u_next), f"{kind}: iteration {k}"
        u = u_next
    assert not np.array_equal(u, problem.u0)   # it did learn


def test_row_of_the_network_model_is_the_centralised_consensus_bit_for_bit():
    """ξ_j from agent j's own output and its in-neighbours' only (the other rows NaN, y_d only if
    pinned) equals row j of the centralised consensus error, bit for bit."""
    s = load_scenario(builtin_scenario_path("example1"))
    rng = np.random.default_rng(4)
    y = rng.normal(size=(4, 80))
    xi = consensus_error(y, s.reference, s.topology)
    for j in range(4):
        view = agent_view(experiment(s, supervision=False), j)    # unsupervised: y_d at the pinned agents only
        assert (view.reference is None) == (s.topology.pinning[j] == 0)
        Y = np.full_like(y, np.nan)
        Y[[j, *view.senders]] = y[[j, *view.senders]]
        net = FaultyNetwork(s.topology, packet_loss=0.0, seed=0)
        mine, record = net.consensus(0, Y, view.reference, rows=[j])
        assert np.array_equal(mine[j], xi[j]) and record["lost"] == []


def test_network_model_handles_a_missed_message_as_a_drawn_loss(tmp_path):
    topo = Topology([[0.0, 0.0], [-0.5, 0.5]], [0.8, 0.0])
    y = np.array([[1.0, 2.0], [0.5, 0.25]])
    ref = np.array([1.0, 1.0])
    for policy in ("hold", "drop"):
        net = FaultyNetwork(topo, packet_loss=0.0, policy=policy, seed=0)
        rows, cols = net.links
        assert rows.tolist() == [1] and cols.tolist() == [0]
        net.consensus(0, y, ref)
        later = np.array([[3.0, 3.0], [0.5, 0.25]])
        xi, record = net.consensus(1, later, ref, missed=[True])
        assert record["lost"] == [[1, 0]]
        # hold: agent 2 uses agent 1's output of iteration 0; drop: it has nothing, ξ_2 = 0
        expected = 0.5 * (y[0] - later[1]) if policy == "hold" else np.zeros(2)
        np.testing.assert_allclose(xi[1], expected, rtol=1e-15, atol=0)


def test_simulated_agent_draws_its_row_of_the_centralised_noise():
    s = load_scenario(builtin_scenario_path("example2"))
    plant = s.plant()
    U = np.tile(s.problem().u0, (5, 1, 1)) + np.arange(5)[:, None, None] * 0.01
    Y = np.concatenate([plant.run_trials(U[:2]), plant.run_trials(U[2:])])   # batches as the runner cuts them
    for j in range(s.n_agents):
        mine = SimulatedAgentPlant(s.agents[j], j, s.n_agents, s.horizon, s.noise, s.seed)
        mine.skip(1)
        rows = [mine.run(U[b, j])[0] for b in range(1, 5)]
        assert np.array_equal(np.array(rows), Y[1:, j])


@pytest.mark.parametrize("kind, reason", [("max-norm", "not one of masilc's distributed laws")])
def test_laws_that_cannot_run_distributed_are_refused_with_the_reason(kind, reason, tmp_path, capsys):
    with pytest.raises(MasilcError, match=reason):
        check_distributed(make_law(kind))
    path = write_scenario(tmp_path, SMALL_SCENARIO + f'[law]\nkind = "{kind}"\n')
    assert main(["deploy", path, "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "cannot run distributed" in err and reason in err
    assert not (tmp_path / "out").exists()


def test_a_wrapper_around_a_central_law_is_refused():
    for inner, reason in (("polynomial", "inside another law"), ("gated", "commissioned for it alone")):
        law = dataclasses.replace(make_law("averaged"), base=make_law(inner))
        with pytest.raises(MasilcError, match=reason):
            check_distributed(law)


# -- bad deployment input: one line, exit 2 ------------------------------------------

@pytest.mark.parametrize("extra, message", [
    (["--agent", "3"], "--agent: small has agents 1..2, got 3"),
    (["--agent", "0"], "--agent: small has agents 1..2, got 0"),
    (["--agent", "1", "--plant", "no_such_module_xyz:trial"], "--plant: cannot import 'no_such_module_xyz'"),
    (["--agent", "1", "--plant", "json:no_such_function"], "--plant: 'json' has no function 'no_such_function'"),
    (["--agent", "1", "--plant", "justaname"], "--plant: expected MODULE:FUNCTION"),
    (["--agent", "1", "--listen", "tcp/127.0.0.1:abc"], "--listen: 'tcp/127.0.0.1:abc': expected HOST:PORT"),
    (["--agent", "1", "--connect", "tcp/not a host:1"], "--connect: 'tcp/not a host:1'"),
    (["--agent", "1", "--run-id", "a/b"], "--run-id: expected"),
    (["--agent", "1", "--deadline", "-1"], "--deadline: expected seconds > 0"),
    (["--agent", "1", "--share", "gossip"], "--share: expected one of broadcast, flood, got 'gossip'"),
])
def test_bad_agent_input_is_one_line_and_exit_2(tmp_path, capsys, extra, message):
    path = write_scenario(tmp_path, SMALL_SCENARIO)
    assert main(["agent", path, "--out", str(tmp_path / "a"), *extra]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err, err


ALONE = """
name = "alone"
horizon = 4
iterations = 3
[reference]
values = [1, 1, 1, 1]
[topology]
laplacian = [[0]]
pinning = [1.0]
[[agents]]
A = [[0.5]]
b = [1.0]
c = [1.0]
u0 = 0.0
"""


def test_a_checkpoint_of_another_run_is_refused(tmp_path, capsys):
    """An agent with no neighbours runs alone; its folder then belongs to its run id."""
    path = write_scenario(tmp_path, ALONE)
    out = tmp_path / "a1"
    assert main(["agent", path, "--agent", "1", "--out", str(out), "--run-id", "first",
                 "--listen", "tcp/127.0.0.1:0"]) == 0
    capsys.readouterr()
    assert main(["agent", path, "--agent", "1", "--out", str(out), "--run-id", "second",
                 "--listen", "tcp/127.0.0.1:0"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "holds run 'first', not run 'second'" in err, err
    # the same run again resumes: every trial is in the checkpoint, none is run again
    assert main(["agent", path, "--agent", "1", "--out", str(out), "--run-id", "first",
                 "--listen", "tcp/127.0.0.1:0"]) == 0
    import json
    facts = json.loads((out / "agent.json").read_text())
    # 5 identification trials and 4 measurements (lossless, no deadline: what arrived is not recorded)
    assert facts["resumed_from_record"] == 5 + 4 and facts["plant_trials"] == 5 + 3


def test_a_zenoh_configuration_file_is_read_and_a_bad_one_refused(tmp_path, capsys):
    path = write_scenario(tmp_path, ALONE)
    good = tmp_path / "peer.json5"
    good.write_text('{ mode: "peer", listen: { endpoints: ["tcp/127.0.0.1:0"] }, '
                    'scouting: { multicast: { enabled: false } } }')
    assert main(["agent", path, "--agent", "1", "--out", str(tmp_path / "a"), "--config", str(good)]) == 0
    capsys.readouterr()
    bad = tmp_path / "bad.json5"
    bad.write_text("{ mode: ")
    assert main(["agent", path, "--agent", "1", "--out", str(tmp_path / "b"), "--config", str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--config" in err and "not a valid Zenoh configuration" in err, err
    assert main(["agent", path, "--agent", "1", "--out", str(tmp_path / "c"), "--config", str(tmp_path)]) == 2
    assert "--config" in capsys.readouterr().err


def test_an_endpoint_already_in_use_is_one_line_before_any_trial(tmp_path, capsys):
    import socket

    path = write_scenario(tmp_path, ALONE)
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        assert main(["agent", path, "--agent", "1", "--out", str(tmp_path / "a"),
                     "--listen", f"tcp/127.0.0.1:{port}"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "agent 1: cannot open the Zenoh session" in err, err
    assert not list((tmp_path / "a" / "checkpoint").glob("trial_*"))     # no trial was run


def test_a_shared_message_carries_an_infinite_number_and_no_other_refuses_one():
    """A max-consensus of a prediction miss may carry inf (an agent that predicted no change measured one)."""
    shared = wire.Message("run-1", 3, 1, "shared", np.array([0.5, np.inf, -np.inf]), "2.0")
    back = wire.decode(wire.encode(shared))
    assert np.array_equal(back.values, shared.values)
    for bad in (wire.Message("run-1", 3, 1, "shared", np.array([np.nan]), "2.0"),
                wire.Message("run-1", 3, 1, "output", np.array([1.0, np.inf]))):
        with pytest.raises(wire.WireError, match="non-finite"):
            wire.decode(wire.encode(bad))


@pytest.mark.parametrize("n", [3, 40], ids=["few", "many"])
def test_a_non_finite_number_is_refused_at_any_message_length(n):
    """A payload of a few numbers is checked one by one, a longer one with numpy: the same refusals."""
    for kind, tag, bad, ok in (("output", "", np.inf, None), ("output", "", np.nan, None),
                               ("shared", "2.all", np.nan, -np.inf)):
        values = np.linspace(-1.0, 1.0, n)
        if ok is not None:
            values[0] = ok
            assert np.array_equal(wire.decode(wire.encode(wire.Message("r", 1, 0, kind, values, tag))).values, values)
        values[n // 2] = bad
        with pytest.raises(wire.WireError, match="non-finite"):
            wire.decode(wire.encode(wire.Message("r", 1, 0, kind, values, tag)))


def test_run_wide_numbers_come_from_any_member_of_the_run_and_nothing_else_does():
    """The run-wide key space is the one exception to "in-neighbours only": there a link accepts the numbers
    of every member of the run (not its own, not an index beyond M), under the sender's own key; a flooded
    round is still accepted from neighbours only, and a link that shares by flooding accepts no run-wide one."""
    from masilc.deploy.endpoints import session_config
    from masilc.deploy.launch import free_ports
    from masilc.deploy.transport import AgentLink

    def offer(link, agent, tag):
        msg = wire.Message("run-1", 2, agent, "shared", np.array([1.0, 2.0]), tag)
        link._accept(wire.encode(msg), wire.message_key(msg))

    run_wide, flooding = (AgentLink("run-1", 0, [1], session_config([f"tcp/127.0.0.1:{free_ports(1)[0]}"], []), 5,
                                    receivers=[4], members=members) for members in (5, None))
    try:
        assert wire.message_key(wire.Message("run-1", 2, 3, "shared", np.zeros(1), "7.all")) == "masilc/run-1/all/2.7/3"
        for link in (run_wide, flooding):
            for agent, tag in ((3, "1.all"), (4, "2.all"), (7, "3.all"), (0, "4.all"), (1, "5.0"), (3, "6.0")):
                offer(link, agent, tag)
        # members 3 and 4 (4 an out-neighbour, 3 no neighbour at all); 7 is no member; 0 is the link's own agent,
        # whose run-wide numbers Zenoh delivers back to it: neither accepted nor counted
        assert run_wide.collect_shared(2, "1.all", [3], 0.0) and run_wide.collect_shared(2, "2.all", [4], 0.0)
        assert run_wide.shared_received == 3 and run_wide.ignored["foreign"] == 2
        assert flooding.shared_received == 1 and flooding.ignored["foreign"] == 4
        assert sum(run_wide.ignored.values()) == 2 and sum(flooding.ignored.values()) == 4
        msg = wire.Message("run-1", 2, 3, "shared", np.array([1.0]), "8.all")   # a run-wide tag under a flood key
        run_wide._accept(wire.encode(msg), "masilc/run-1/shared/2.8.all/3")
        assert run_wide.ignored["foreign"] == 3
    finally:
        run_wide.close()
        flooding.close()


def test_a_fail_message_carries_one_line_of_reason_and_nothing_else():
    msg = wire.Message("run-1", 0, 2, "fail", np.zeros(0), why="agent 3: Ĝ's IOCP is zero at t = 0")
    back = wire.decode(wire.encode(msg), "masilc/run-1/fail/2")
    assert (back.kind, back.agent, back.why) == ("fail", 2, msg.why)
    two_lines = wire.encode(msg).replace(b"agent 3: ", b"agent 3:\\n")   # a JSON newline in the reason
    with pytest.raises(wire.WireError, match="reason"):
        wire.decode(two_lines)
    stop = wire.encode(wire.Message("run-1", 0, 2, "stop", np.zeros(0)))
    with pytest.raises(wire.WireError, match="lacks or adds"):
        wire.decode(stop.replace(b'"n":0', b'"n":0,"why":"x"'))
