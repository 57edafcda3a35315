"""The [law] table, masilc run/check with a law, checkpoint/resume for every law, auto on a random model."""

import json

import numpy as np
import pytest

from conftest import SMALL_SCENARIO, assert_check_and_run_refuse, write_scenario
from masilc import Campaign, GaussianNoise, History, ILCProblem, LTVAgent, MultiAgentSystem, Safeguards, Topology, run
from masilc import IdentificationSpec, RunOptions
from masilc.cli import main
from masilc.laws import (AveragedLaw, ConstrainedLaw, GatedLaw, GradientLaw, MomentumLaw, NormOptimalLaw,
                         PDTypeLaw, PolynomialLaw, PTypeLaw, ReciprocalIOCPLaw, Schedule)
from masilc.laws.base import law_from_dict
from masilc.laws.constrained import respects_limit
from masilc.scenario import builtin_scenario_path, load_scenario
from masilc.tuning import AutoLaw


@pytest.mark.parametrize("table, message", [
    ('[law]\nkind = "fancy"', "law.kind: unknown law kind 'fancy'"),
    ('[law]\nkind = "paper"\ngain = -1.0', "law.gain: must be > 0, got -1"),
    ('[law]\nkind = "paper"\nschedule = [1.0, 0.5]', "law.schedule: expected 4 values (one per learning update"),
    ('[law]\nkind = "paper"\nschedule = "wild"', "law.schedule: expected \"constant\", \"decreasing\""),
    ('[law]\nkind = "norm-optimal"\nfilter_pole = 0.5', "law.filter_pole: unknown key (allowed: gain, k0, kind, power, schedule, weight) for law kind 'norm-optimal'"),
    ('[law]\nkind = "p-type"\nfilter_pole = 1.5', "law.filter_pole: must be in [0, 1), got 1.5"),
    ('[law]\nkind = "momentum"\nmomentum = 1.0', "law.momentum: must be in [0, 1), got 1.0"),
    ('[law]\nkind = "constrained"\nbase = "auto"', "law.base: expected an unconstrained linear law kind"),
    ('[law]\nkind = "norm-optimal"\n[identification]\nmethod = "none"',
     "law.kind: law 'norm-optimal' needs the identified lifted matrices, but [identification] method = \"none\""),
    ('[law]\nkind = "paper"\n[identification]\nmethod = "none"',
     "law.kind: law 'paper' needs the identified IOCPs, but [identification] method = \"none\""),
    ('[law]\nkind = "auto"\nfamilies = ["paper", "magic"]', "law: law 'auto' families: unknown family 'magic'"),
])
def test_bad_law_tables_give_one_line_and_exit_2(tmp_path, capsys, table, message):
    assert_check_and_run_refuse(tmp_path, capsys, SMALL_SCENARIO + table, message)


def test_law_table_builds_the_law(tmp_path):
    s = load_scenario(write_scenario(tmp_path, SMALL_SCENARIO + '[law]\nkind = "paper"\ngain = 0.5\nschedule = "decreasing"\nk0 = 10\n'))
    assert s.law == ReciprocalIOCPLaw(gain=0.5, schedule=Schedule("decreasing", k0=10.0))
    s = load_scenario(write_scenario(tmp_path, SMALL_SCENARIO + '[law]\nkind = "constrained"\nbase = "p-type"\ngain = 2.0\nlimit = 3\n'))
    assert s.law == ConstrainedLaw(base=PTypeLaw(gain=2.0), limit=3.0)
    s = load_scenario(write_scenario(tmp_path, "tolerance = 1e-3\n" + SMALL_SCENARIO + '[law]\nkind = "auto"\n'))
    assert s.law == AutoLaw(iterations=4, tolerance=1e-3)
    assert load_scenario(write_scenario(tmp_path, SMALL_SCENARIO)).law == ReciprocalIOCPLaw()


def test_model_free_law_runs_without_identification(tmp_path):
    path = write_scenario(tmp_path, SMALL_SCENARIO + '[law]\nkind = "p-type"\ngain = 0.8\n[identification]\nmethod = "none"\n')
    assert main(["run", path, "--out", str(tmp_path / "o")]) == 0
    summary = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert summary["identification_trials"] == 0


def test_run_uses_the_law_table_and_check_predict_says_what_auto_chose(tmp_path, capsys):
    text = builtin_scenario_path("example3").read_text().replace("iterations = 60", "iterations = 30")
    text += '\n[law]\nkind = "auto"\n[safety]\ninput_limit = 20.0\n'
    path = write_scenario(tmp_path, text.replace("repeats = 100", "repeats = 20"))
    assert main(["check", path, "--predict"]) == 0
    out = capsys.readouterr().out
    assert "law auto chose" in out and "because:" in out and "predicted never to exceed the initial" in out
    assert main(["run", path, "--out", str(tmp_path / "r")]) == 0
    summary = json.loads((tmp_path / "r" / "summary.json").read_text())
    assert max(summary["final_error_max"]) < 1.0 < 3.0 < summary["error_max"][0][0]  # from 3.06, the paper law: 1e6
    history = History.load(tmp_path / "r" / "history.npz")
    assert history.metadata["law_params"]["kind"] == "auto"
    choice = history.metadata["law_choice"]
    # under noise the projected law may come wrapped (gate, averaging): the projection is inside
    assert respects_limit(law_from_dict(choice["law"])) and "predicted never to exceed" in choice["reason"]
    assert np.abs(history.inputs).max() <= 20.0


# ------------------------------------------------------------ checkpoint / resume for every law

EVERY_LAW = [
    ReciprocalIOCPLaw(gain=0.8, schedule=Schedule("list", values=(1.0, 0.5, 0.5, 0.3, 0.3, 0.2, 0.2, 0.1))),
    PTypeLaw(gain=0.7, filter_pole=0.3),
    PDTypeLaw(gain=0.6, d_gain=0.2),
    GradientLaw(gain=1.0),
    NormOptimalLaw(weight=0.01, schedule=Schedule("decreasing", k0=3.0)),
    ConstrainedLaw(base=NormOptimalLaw(weight=0.01), limit=2.0),
    MomentumLaw(base=NormOptimalLaw(weight=0.01), momentum=0.3),
    PolynomialLaw(base=NormOptimalLaw(weight=0.01)),
    AutoLaw(iterations=8, families=("paper", "norm-optimal", "constrained", "momentum")),
    AveragedLaw(base=MomentumLaw(base=NormOptimalLaw(weight=0.01), momentum=0.3), start=2, final=6),
    GatedLaw(base=NormOptimalLaw(weight=0.01), noise_std=0.05),
]


@pytest.mark.parametrize("law", EVERY_LAW, ids=lambda l: l.name)
def test_checkpoint_resume_for_every_law(tmp_path, law):
    agents = [LTVAgent([[0.3]], [1.0], [1.0]), LTVAgent([[0.5]], [0.8], [1.2])]
    problem = ILCProblem(np.ones(6), Topology([[0.0, 0.0], [-0.5, 0.5]], [0.8, 0.0]), u0=0.1)
    settings = dict(identification=IdentificationSpec(delta=0.5, repeats=2), options=RunOptions(iterations=8), law=law,
                    safeguards=Safeguards(input_limit=3.0))

    def plant():
        return MultiAgentSystem(agents, 6, noise=GaussianNoise(0.01), rng=9)

    reference = run(plant(), problem, **settings)
    p = plant()
    camp = Campaign(problem, checkpoint=tmp_path / "c", **settings)
    for _ in range(2 * 7 + 3):
        camp.record(p.run_trials(camp.next_input()[None])[0])
    camp.close()
    camp = Campaign.resume(tmp_path / "c")
    assert camp.law == law
    while not camp.done:
        camp.record(p.run_trials(camp.next_input()[None])[0])
    np.testing.assert_array_equal(camp.history().inputs, reference.inputs)
    assert camp.history().metadata["stop_reason"] == reference.metadata["stop_reason"]


# ------------------------------------------------------------ auto on a model it was not written for

def test_auto_on_a_random_ltv_group_on_a_random_digraph_does_not_blow_up():
    rng = np.random.default_rng(2024)
    M, N, n = 4, 15, 2
    agents = []
    for _ in range(M):
        A = np.array([rng.normal(size=(n, n)) * 0.4 + np.diag(rng.uniform(0.3, 0.8, n)) for _ in range(N)])
        A /= np.maximum(1.0, np.abs(np.linalg.eigvals(A)).max(axis=1) / 0.9)[:, None, None]
        b = rng.normal(size=(N, n))
        c = rng.normal(size=(N, n))
        b[:, 0] += 2.0 * np.sign(c[:, 0])  # keep c(t+1) b(t) away from zero (Assumption 2)
        agents.append(LTVAgent(A, b, c))
    adj = (rng.uniform(size=(M, M)) < 0.5) * rng.uniform(0.2, 0.8, (M, M))
    np.fill_diagonal(adj, 0.0)
    for j in range(1, M):  # a directed chain keeps the leader reaching everyone
        adj[j, j - 1] = max(adj[j, j - 1], 0.3)
    topo = Topology.from_adjacency(adj, [0.7] + [0.0] * (M - 1))
    reference = np.sin(np.arange(1, N + 1) / 3.0)
    problem = ILCProblem(reference, topo, u0=0.0)
    plant = MultiAgentSystem(agents, N)
    h = run(plant, problem, law=AutoLaw(iterations=30), options=RunOptions(iterations=30, analysis=False))
    e = h.true_error_max.max(axis=1)
    assert np.all(e <= e[0] * (1 + 1e-9))
    assert e[-1] < 0.5 * e[0]
