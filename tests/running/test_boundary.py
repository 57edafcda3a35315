"""The plant boundary (class 5) and the API's edges (class 8).

A plant that returns anything but real finite floats of the right shape is refused with a
MasilcError naming the trial and the agent; a non-finite input is never sent; bad arguments are
refused at the door with a message naming the argument, before any trial or file.
"""

import json

import numpy as np
import pytest

import masilc
from masilc import (Campaign, ILCProblem, LTVAgent, MasilcError, MultiAgentSystem, Topology, TrialFunctionPlant,
                    run)
from masilc import IdentificationSpec, RunOptions

from harden_counts import record

N = 4
TOPO = Topology([[0.0, 0.0], [-0.5, 0.5]], [0.8, 0.0])
PROBLEM = ILCProblem(np.ones(N), TOPO, u0=0.0)
SIM = MultiAgentSystem([LTVAgent([[0.5]], [1.0], [1.0])] * 2, horizon=N)


def good(u):
    return SIM.run_trials(np.asarray(u)[None])[0]


BAD_OUTPUTS = {
    "string": lambda u: "1.0",
    "dict": lambda u: {"y": good(u)},
    "ragged": lambda u: [list(good(u)[0]), list(good(u)[1][:-1])],
    "complex": lambda u: good(u) + 1e-3j,
    "complex-zero-imag": lambda u: good(u).astype(complex),
    "masked": lambda u: np.ma.masked_array(good(u), mask=np.eye(2, N, dtype=bool)),
    "booleans": lambda u: good(u) > 0,
    "bool-in-list": lambda u: [list(good(u)[0]), [True] + list(good(u)[1][1:])],
    "strings-in-list": lambda u: [list(good(u)[0]), ["0.5"] + list(good(u)[1][1:])],
    "none": lambda u: None,
    "object": lambda u: np.array([[object()] * N] * 2),
    "nan": lambda u: np.where(np.eye(2, N, 1, dtype=bool), np.nan, good(u)),
    "inf": lambda u: np.full((2, N), np.inf),
    "huge-int": lambda u: [[10**400] * N] * 2,
    "wrong-shape": lambda u: good(u)[:, :-1],
    "transposed": lambda u: good(u).T,
    "scalar": lambda u: 1.0,
}


@pytest.mark.parametrize("kind", sorted(BAD_OUTPUTS))
@pytest.mark.parametrize("phase", ["identification", "learning"])
def test_bad_plant_outputs_are_refused_naming_trial_and_agent(kind, phase):
    first_bad = 1 if phase == "identification" else 3 + 2   # identification is N + 1 = 5 trials
    count = {"n": 0}

    def trial(u):
        count["n"] += 1
        return BAD_OUTPUTS[kind](u) if count["n"] - 1 == first_bad else good(u)

    plant = TrialFunctionPlant(trial, n_agents=2, horizon=N)
    try:
        run(plant, PROBLEM, options=RunOptions(iterations=3))
        ok, msg = False, "accepted"
    except MasilcError as exc:
        msg = str(exc)
        ok = f"trial {first_bad}" in msg and "\n" not in msg
        if kind not in ("string", "dict", "none", "wrong-shape", "transposed", "scalar", "ragged", "inf"):
            ok = ok and "agent" in msg
    except Exception as exc:
        ok, msg = False, f"{type(exc).__name__}: {exc}"
    record("5 plant boundary", 1, ok)
    assert ok, msg


@pytest.mark.parametrize("kind", ["complex", "masked", "strings-in-list", "nan", "wrong-shape"])
def test_bad_outputs_through_run_trials_and_campaign(kind):
    outcomes = []
    U = np.zeros((3, 2, N))

    class Plant:
        n_agents, horizon = 2, N

        def run_trials(self, inputs):
            ys = [good(u) for u in inputs]
            ys[2] = BAD_OUTPUTS[kind](inputs[2])
            return ys if kind in ("strings-in-list",) else np.ma.array(ys) if kind == "masked" else \
                np.array(ys, dtype=complex) if kind == "complex" else np.array(ys) if kind != "wrong-shape" else ys

    for call in (lambda: masilc.run_trials(Plant(), U, first_trial=10),
                 lambda: Campaign(PROBLEM, options=RunOptions(iterations=2)).record(Plant().run_trials(U))):
        try:
            call()
            outcomes.append((False, "accepted"))
        except MasilcError as exc:
            outcomes.append(("\n" not in str(exc) and ("trial 12" in str(exc) or "trial 2" in str(exc)
                                                       or "shape" in str(exc)), str(exc)))
        except Exception as exc:
            outcomes.append((False, f"{type(exc).__name__}: {exc}"))
    record("5 plant boundary", len(outcomes), sum(o[0] for o in outcomes))
    assert all(o[0] for o in outcomes), outcomes


def test_non_finite_inputs_are_never_sent():
    """A law that diverges to inf: without input_limit the run stops and nothing non-finite reaches the plant."""
    sent = []

    def trial(u):
        sent.append(np.array(u))
        return 1.7e308 * np.ones((2, N)) if len(sent) > 5 else good(u)   # the update overflows to -inf

    plant = TrialFunctionPlant(trial, n_agents=2, horizon=N)
    outcomes = []
    try:
        h = run(plant, PROBLEM, options=RunOptions(iterations=10))
        # the supervisor (on by default) may stop the divergence first ("diverging")
        outcomes.append(h.metadata["stop_reason"] in ("non_finite_input", "diverging"))
    except MasilcError:
        outcomes.append(True)
    outcomes.append(all(np.all(np.isfinite(u)) for u in sent))
    with pytest.raises(MasilcError, match="non-finite input"):
        TrialFunctionPlant(good, 2, N).run_trials(np.full((1, 2, N), np.inf))
    with pytest.raises(MasilcError, match="non-finite input"):
        masilc.run_trials(SIM, np.full((1, 2, N), -np.inf))
    outcomes += [True, True]
    record("5 plant boundary", len(outcomes), sum(outcomes))
    assert all(outcomes)


def test_diverging_campaign_stops_before_a_non_finite_input():
    camp = Campaign(PROBLEM, options=RunOptions(iterations=20))
    plant_outputs = lambda u: good(u) if camp.phase == "identification" else 1e308 * np.ones((2, N))  # noqa: E731
    while not camp.done:
        u = camp.next_input()
        assert np.all(np.isfinite(u))
        camp.record(plant_outputs(u))
    ok = camp.history().metadata["stop_reason"] in ("non_finite_input", "input_limit", "error_limit", "diverging")
    record("5 plant boundary", 1, ok)
    assert ok, camp.history().metadata


# -- class 8: the API's edges --------------------------------------------------------------------

class NotAPlant:
    pass


class BadLaw:
    name = "bad"


def test_arguments_are_checked_at_the_door(tmp_path):
    afile = tmp_path / "afile"
    afile.write_text("x")
    cases = [
        (lambda: run(None, PROBLEM), "plant"),
        (lambda: run(NotAPlant(), PROBLEM), "plant"),
        (lambda: run(SIM, None), "problem"),
        (lambda: run(SIM, PROBLEM, law=BadLaw()), "law"),
        (lambda: run(SIM, PROBLEM, law="reciprocal"), "law"),
        (lambda: run(SIM, PROBLEM, identification="yes"), "identification"),
        (lambda: run(SIM, PROBLEM, identification=object()), "identification"),
        (lambda: run(SIM, PROBLEM, callback=42), "callback"),
        (lambda: run(SIM, PROBLEM, options=RunOptions(metadata={"x": object()})), "metadata"),
        (lambda: run(SIM, PROBLEM, options=RunOptions(metadata={"x": float("nan")})), "metadata"),
        (lambda: run(SIM, PROBLEM, options=RunOptions(metadata=[1, 2])), "metadata"),
        (lambda: run(SIM, PROBLEM, identification=IdentificationSpec(repeats="3")), "repeats"),
        (lambda: run(SIM, PROBLEM, options=RunOptions(iterations=10**12)), "iterations"),
        (lambda: run(SIM, PROBLEM, options=RunOptions(iterations=-1)), "iterations"),
        (lambda: MultiAgentSystem([LTVAgent([[0.5]], [1.0], [1.0])], horizon=N, rng="abc"), "rng"),
        (lambda: MultiAgentSystem([LTVAgent([[0.5]], [1.0], [1.0])], horizon=N, rng=-1), "rng"),
        (lambda: Campaign(PROBLEM, checkpoint=afile), "not a folder"),
        (lambda: Campaign(PROBLEM, checkpoint=tmp_path / "ck", options=RunOptions(metadata={"f": lambda: 1})),
         "metadata"),
        (lambda: Campaign(None), "problem"),
        (lambda: TrialFunctionPlant("not callable", 2, N), "trial"),
    ]
    outcomes = []
    for call, name in cases:
        try:
            call()
            outcomes.append((False, name, "accepted"))
        except MasilcError as exc:
            outcomes.append((name in str(exc) and "\n" not in str(exc), name, str(exc)))
        except Exception as exc:
            outcomes.append((False, name, f"{type(exc).__name__}: {exc}"))
    assert not (tmp_path / "ck").exists()            # nothing written for a refused campaign
    record("8 api", len(outcomes), sum(o[0] for o in outcomes))
    assert all(o[0] for o in outcomes), [o for o in outcomes if not o[0]]


def test_metadata_is_checked_before_the_run(tmp_path, capsys):
    from masilc.results import write_run_outputs

    calls = []

    def trial(u):
        calls.append(1)
        return good(u)

    with pytest.raises(MasilcError, match="metadata"):
        run(TrialFunctionPlant(trial, 2, N), PROBLEM, options=RunOptions(metadata={"bad": {1, 2}}))
    ok = not calls
    h = run(SIM, PROBLEM, options=RunOptions(iterations=2, metadata={"ok": [1, "a"]}))
    write_run_outputs(h, tmp_path / "out", name="x")
    ok = ok and json.loads((tmp_path / "out" / "summary.json").read_text())["metadata"]["ok"] == [1, "a"]
    record("8 api", 1, ok)
    assert ok
