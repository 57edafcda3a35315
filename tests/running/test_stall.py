"""A design that is not done but plans no trial (class 10): reported, never a loop.

``horizon = 1`` with ``method = "auto"``: the two probe trials are the whole
N-step design, so auto must finish after them (it used to wait for trials it
never planned, and the campaign never left identification).
"""

import numpy as np
import pytest

from conftest import SMALL_SCENARIO, write_scenario
from harden_counts import record
from masilc.cli import main
from masilc import IdentificationSpec, RunOptions
from masilc.errors import MasilcError
from masilc.identification.auto import AutoDesign
from masilc.identification.design import run_design
from masilc.running.campaign import Campaign
from masilc.problem import ILCProblem
from masilc.system.agents import LTVAgent
from masilc.system.simulator import MultiAgentSystem
from masilc.system.topology import Topology

#: SMALL_SCENARIO cut to one sample and three iterations, c = 1.5, identified by auto.
ONE_SAMPLE = (SMALL_SCENARIO.replace("horizon = 6", "horizon = 1").replace("iterations = 4", "iterations = 3")
              .replace("values = [1, 1, 1, 1, 1, 1]", "values = [1]").replace("c = [1.0]", "c = [1.5]")
              + '[identification]\nmethod = "auto"\n')

TOPO = Topology([[0.0, 0.0], [-0.5, 0.5]], [0.8, 0.0])


def _plant(N, c=1.5):
    return MultiAgentSystem([LTVAgent([[0.3]], [1.0], [c])] * 2, horizon=N)


def test_auto_with_one_sample_finishes_after_its_probe():
    plant = _plant(1)
    session = AutoDesign(delta=1.0).session(np.zeros((2, 1)))
    assert session.pending().shape == (2, 2, 1)
    session.record(plant.run_trials(session.pending()))
    assert session.done and session.pending_count() == 0   # nothing planned, so it must be done
    res = session.result()
    assert res.trials == 2
    # N = 1: the IOCP is c(1) b(0) = 1.5 for both agents, measured exactly without noise
    np.testing.assert_allclose(res.iocp, [[1.5], [1.5]], rtol=1e-12)
    assert res.details["design"] == "n-step"


def test_campaign_with_one_sample_learns_and_next_input_never_raises_indexerror():
    plant = _plant(1)
    camp = Campaign(ILCProblem(np.ones(1), TOPO, u0=0.0),
                    identification=IdentificationSpec(design=AutoDesign(delta=1.0)),
                    options=RunOptions(iterations=3, analysis=False))
    trials = 0
    while not camp.done and trials < 50:
        camp.record(plant.run_trials(camp.next_input()[None])[0])
        trials += 1
    assert camp.done and trials == 2 + 3
    hist = camp.history()
    assert hist.identification_trials == 2
    # paper's law with exact IOCPs and N = 1: e_{k+1} = (I - P) e_k exactly
    e = np.ones(2)
    for _ in range(3):
        e = (np.eye(2) - TOPO.P) @ e
    np.testing.assert_allclose(hist.errors[-1][:, 0], e, rtol=1e-9)
    record("10 stalled designs", 2, 2)


def test_cli_run_and_check_with_one_sample(tmp_path, capsys):
    import threading

    path = write_scenario(tmp_path, ONE_SAMPLE)
    result = {}
    worker = threading.Thread(target=lambda: result.setdefault("rc", main(["run", path, "--out", str(tmp_path / "o")])),
                              daemon=True)   # a loop without end must fail the test, not hang it
    worker.start()
    worker.join(120)
    assert result.get("rc") == 0
    assert "2 identification + 3 learning trials" in capsys.readouterr().out
    assert main(["check", "--predict", path]) == 0
    out = capsys.readouterr().out
    line = [ln for ln in out.splitlines() if ln.startswith("identification auto")][0]
    assert "n-step, 2 plant trials (N + 1" in line and "instead of" not in line
    record("10 stalled designs", 2, 2)


class _StalledSession:
    """A session that is neither done nor planning a trial (a defective design)."""

    done = False
    trials = 0

    def pending_count(self):
        return 0

    def pending(self):
        return np.empty((0, 2, 4))

    def envelope(self):
        return np.zeros((2, 4))


class _StalledDesign:
    method = "stalled"

    def session(self, u0, **_):
        return _StalledSession()


def test_a_stalled_design_is_reported_not_looped():
    outcomes = []
    with pytest.raises(MasilcError, match="design 'stalled' is not done but plans no further trial"):
        run_design(_StalledDesign(), _plant(4), np.zeros((2, 4)))
    outcomes.append(True)
    camp = Campaign(ILCProblem(np.ones(4), TOPO, u0=0.0),
                    identification=IdentificationSpec(design=_StalledDesign()),
                    options=RunOptions(iterations=2, analysis=False))
    with pytest.raises(MasilcError, match="design 'stalled' is not done but plans no further trial"):
        camp.pending_inputs()
    outcomes.append(True)
    record("10 stalled designs", len(outcomes), sum(outcomes))
