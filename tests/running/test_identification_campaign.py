"""Identification designs inside Campaign: trial by trial = batch, checkpoint/resume, scenario tables."""

import numpy as np
import pytest

from masilc import Campaign, GaussianNoise, ILCProblem, MasilcError, MultiAgentSystem, run
from masilc import IdentificationSpec, RunOptions
from masilc.cli import main
from masilc.identification.auto import AutoDesign
from masilc.identification.comb import CombDesign, RandomDesign
from masilc.identification.design import NStepDesign, NoDesign

DESIGNS = [CombDesign(6, delta=5.0), RandomDesign(10, bandwidth=5, delta=5.0, seed=3), AutoDesign(delta=5.0),
           NStepDesign(delta=5.0, repeats=1)]


def plant(ex1, seed=4):
    return MultiAgentSystem(ex1.agents, ex1.N, noise=GaussianNoise(0.01), rng=seed)


@pytest.fixture
def problem(ex1):
    return ILCProblem(ex1.reference, ex1.topology, ex1.u0)


def same(h1, h2):
    for name in ("inputs", "outputs", "consensus"):
        np.testing.assert_array_equal(getattr(h1, name), getattr(h2, name))
    np.testing.assert_array_equal(h1.identification.lifted, h2.identification.lifted)
    assert h1.identification.trials == h2.identification.trials
    assert h1.metadata["identification_method"] == h2.metadata["identification_method"]


@pytest.mark.parametrize("design", DESIGNS, ids=lambda d: d.method)
def test_campaign_trial_by_trial_equals_batch_run(ex1, problem, design):
    batch = run(plant(ex1), problem, identification=IdentificationSpec(design=design),
                options=RunOptions(iterations=4))
    camp = Campaign(problem, identification=IdentificationSpec(design=design), options=RunOptions(iterations=4))
    p = plant(ex1)
    while not camp.done:
        camp.record(p.run_trials(camp.next_input()[None])[0])
    same(camp.history(), batch)
    assert camp.trials == batch.identification_trials + batch.learning_trials
    assert batch.identification_trials == design.n_trials(ex1.N) or design.method == "auto"


@pytest.mark.parametrize("design", DESIGNS[:3], ids=lambda d: d.method)
@pytest.mark.parametrize("crash_after", [1, 2, 3, 9])
def test_resume_mid_identification(tmp_path, ex1, problem, design, crash_after):
    reference = run(plant(ex1), problem, identification=IdentificationSpec(design=design),
                    options=RunOptions(iterations=3))
    folder = tmp_path / "c"
    camp = Campaign(problem, checkpoint=folder, identification=IdentificationSpec(design=design),
                    options=RunOptions(iterations=3))
    p = plant(ex1)
    for _ in range(crash_after):
        camp.record(p.run_trials(camp.next_input()[None])[0])
    del camp                                 # crash
    camp = Campaign.resume(folder)
    assert camp.trials == crash_after
    while not camp.done:
        camp.record(p.run_trials(camp.next_input()[None])[0])
    same(camp.history(), reference)


def test_auto_identification_is_cheaper_than_nstep_on_example1(ex1, problem):
    hist = run(MultiAgentSystem(ex1.agents, ex1.N), problem,
               identification=IdentificationSpec(design=AutoDesign(delta=1.0)), options=RunOptions(iterations=1))
    assert hist.identification_trials < ex1.N + 1
    assert hist.identification.details["design"] == "comb"


def test_method_none_needs_a_model_free_law(problem):
    with pytest.raises(MasilcError, match="needs the identified"):
        Campaign(problem, identification=IdentificationSpec(design=NoDesign()), options=RunOptions(iterations=3))


def test_identification_envelope_is_checked_before_any_trial(problem):
    from masilc import Safeguards

    with pytest.raises(MasilcError, match="would send"):
        Campaign(problem, safeguards=Safeguards(input_limit=5.0),
                 identification=IdentificationSpec(design=RandomDesign(4, delta=5.0)))


BASE = """
name = "t"
horizon = 6
iterations = 2
[reference]
values = [1, 1, 1, 1, 1, 1]
[topology]
laplacian = [[0.0]]
pinning = [1.0]
[[agents]]
A = [[0.5]]
b = [1.0]
c = [1.0]
"""


@pytest.mark.parametrize("table, message", [
    ('method = "bogus"', "identification.method: expected one of"),
    ('method = "comb"', "identification.spacing: required"),
    ('method = "comb"\nspacing = 7', "identification.spacing: must be <= N = 6"),
    ('method = "comb"\nspacing = 0', "identification.spacing: must be >= 1"),
    ('method = "comb"\nspacing = 2\ntrials = 3', "identification.trials: not a parameter of method 'comb'"),
    ('method = "random"\ntrials = 2\nbandwidth = 3', "identification.bandwidth: must be <="),
    ('method = "random"', "identification.trials: required"),
    ('method = "none"\ndelta = 2.0', "identification.delta: method 'none'"),
    ('refine = "newton"', "identification.refine: expected one of"),
    ('forgetting = 1.5', "identification.forgetting: must be in"),
    ('refine = "rls"\nforgetting = 0', "identification.forgetting: must be > 0"),
    ('refine = "broyden"\nforgetting = nan', "identification.forgetting: "),
    ('refine = "broyden"\nforgetting = "slow"', "identification.forgetting: "),
    ('forgetting = 0.9', "identification.forgetting: applies to a refinement"),
    ('method = "auto"\nrepeats = 3', "identification.repeats: not a parameter of method 'auto'"),
    ('delta = -1', "identification.delta: must be > 0"),
])
def test_bad_identification_tables_exit_2_with_one_line(tmp_path, capsys, table, message):
    path = tmp_path / "s.toml"
    path.write_text(BASE + "[identification]\n" + table + "\n")
    assert main(["check", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err and "Traceback" not in err


@pytest.mark.parametrize("table, method", [('method = "comb"\nspacing = 2', "comb"),
                                           ('method = "auto"', "auto"),
                                           ('method = "random"\ntrials = 4\nbandwidth = 2', "random")])
def test_good_identification_tables_run(tmp_path, capsys, table, method):
    path = tmp_path / "s.toml"
    path.write_text(BASE + "[identification]\n" + table + "\n")
    assert main(["run", str(path), "--out", str(tmp_path / "out")]) == 0
    import json

    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["identification_method"] == method
    assert summary["identification_trials"] <= 7   # auto: a 3-lag probe window is too short here -> N-step
