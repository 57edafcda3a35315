"""The fast paths of the design equal the slow ones: batched forecasts, side-by-side refinements, deferred figures.

``forecast_many`` must give each law the numbers ``forecast`` gives it, bit for bit (the choice at the
rounding level of a noise-free model depends on them), and ``recommend`` must choose, score and report
exactly as it does with one forecast per candidate and one family's refinement after another.
"""

from __future__ import annotations

import dataclasses
import importlib

import numpy as np
import pytest

from masilc import ILCProblem, LTVAgent, MultiAgentSystem, RunOptions, Topology, identify, run
from masilc.analysis.forecast import forecast
from masilc.errors import MasilcError
from masilc.laws import PTypeLaw
from masilc.laws.base import Schedule
from masilc.laws.constrained import ConstrainedLaw
from masilc.laws.gated import GatedLaw
from masilc.laws.momentum import MomentumLaw
from masilc.laws.optimal import GradientLaw, NormOptimalLaw
from masilc.laws.pd import PDTypeLaw
from masilc.laws.polynomial import PolynomialLaw
from masilc.laws.reciprocal import ReciprocalIOCPLaw
from masilc.tuning import AutoLaw
from masilc.tuning.batch_forecast import batchable, forecast_many
from masilc.tuning.recommendation import recommend
from masilc._deferred import Deferred, deferred, stored

recommend_module = importlib.import_module("masilc.tuning.recommendation")


@pytest.fixture(scope="module")
def ex1_model(ex1):
    plant = MultiAgentSystem(ex1.agents, ex1.N)
    problem = ILCProblem(ex1.reference, ex1.topology, ex1.u0)
    return problem, identify(plant, ex1.u0, lifted="full")


def _laws():
    laws = []
    for g in (0.3, 1.0, 2.5, 40.0):                      # 40: blows up, the forecast stops early
        laws += [ReciprocalIOCPLaw(gain=g), PTypeLaw(gain=g), PDTypeLaw(gain=g), GradientLaw(gain=g),
                 ReciprocalIOCPLaw(gain=g, schedule=Schedule("decreasing", k0=3.0, power=1.0))]
    for w in (1e-6, 1e-3, 0.1):
        laws += [NormOptimalLaw(weight=w), NormOptimalLaw(weight=w, gain=0.5),
                 PolynomialLaw(base=NormOptimalLaw(weight=w)),
                 MomentumLaw(base=NormOptimalLaw(weight=w, gain=0.8), momentum=0.3),
                 MomentumLaw(base=ReciprocalIOCPLaw(gain=0.7), momentum=0.2)]
    laws += [GatedLaw(base=ReciprocalIOCPLaw(), noise_std=1e-3), ConstrainedLaw(base=NormOptimalLaw(), limit=2.0)]
    return laws


def _assert_same(one, many, laws):
    for law, a, b in zip(laws, one, many, strict=True):
        assert a.law == b.law
        for name in ("error_max", "error_norm", "input_max"):
            assert np.array_equal(getattr(a, name), getattr(b, name), equal_nan=True), (law.describe(), name)


def test_forecast_many_equals_forecast_bit_for_bit(ex1_model):
    problem, model = ex1_model
    laws = _laws()
    shared = {}                                          # one state per operator, as a family's grid shares it

    def state(law):
        if isinstance(law, (ReciprocalIOCPLaw, PTypeLaw, GradientLaw)) and law.schedule.constant:
            key = type(law)
            if key not in shared:
                shared[key] = law.init(problem, model)
            return shared[key]
        return law.init(problem, model, safeguards=None)

    entries = [(law, state(law)) for law in laws]
    assert sum(batchable(law, s) for law, s in entries) == len(laws) - 2       # the gate and the projection run alone
    one = [forecast(law, problem, model, 25, state=s) for law, s in entries]
    many = forecast_many(entries, problem, model, 25)
    _assert_same(one, many, laws)
    assert any(not np.isfinite(f.error_max).all() for f in many)             # a blow-up was among them
    # batches cut by the memory bound give the same numbers
    _assert_same(one, forecast_many(entries, problem, model, 25, max_bytes=1), laws)


def test_forecast_many_with_a_sparse_consensus_product():
    """More agents than the dense-P limit: one sparse product serves every candidate's columns."""
    rng = np.random.default_rng(4)
    M, N = 70, 6
    agents = [LTVAgent(A=[[0.5 + 0.3 * rng.random()]], b=[1.0], c=[0.5 + rng.random()]) for _ in range(M)]
    adjacency = np.diag(np.full(M - 1, 1.0), -1)
    pinning = np.zeros(M)
    pinning[0] = 1.0
    topo = Topology(np.diag(adjacency.sum(axis=1)) - adjacency, pinning)
    problem = ILCProblem(np.sin(np.arange(1, N + 1)), topo, u0=0.0)
    model = identify(MultiAgentSystem(agents, N), 0.0, lifted="full")
    laws = [ReciprocalIOCPLaw(gain=0.5), ReciprocalIOCPLaw(gain=1.0), NormOptimalLaw(weight=1e-3),
            PolynomialLaw(base=NormOptimalLaw(weight=1e-2))]
    entries = [(law, law.init(problem, model)) for law in laws]
    one = [forecast(law, problem, model, 8, state=s) for law, s in entries]
    _assert_same(one, forecast_many(entries, problem, model, 8), laws)


def _slow(monkeypatch):
    """recommend with one forecast per candidate and one family's refinement after another."""
    def one_by_one(entries, problem, model, iterations, *, safeguards=None, max_bytes=None):
        return [forecast(law, problem, model, iterations, safeguards=safeguards, state=s) for law, s in entries]

    def each_alone(sc, jobs):
        out = []
        for job in jobs:
            gen, sent = recommend_module._golden(*job), None
            try:
                while True:
                    asks = gen.send(sent)
                    sent = [sc.candidate(job[0], job[1], float(np.exp(x)), job[2](float(np.exp(x)))) for x in asks]
            except StopIteration as stop:
                out.append(stop.value)
        return out

    monkeypatch.setattr(recommend_module, "forecast_many", one_by_one)
    monkeypatch.setattr(recommend_module, "_refine_all", each_alone)


@pytest.mark.parametrize("kwargs", [dict(iterations=20), dict(iterations=15, tolerance=1e-3, input_limit=3.0)])
def test_recommend_batched_equals_one_forecast_at_a_time(ex1_model, monkeypatch, kwargs):
    problem, model = ex1_model
    fast = recommend(problem, model, **kwargs).to_dict()        # to_dict reads the deferred limits and norms
    _slow(monkeypatch)
    slow = recommend(problem, model, **kwargs).to_dict()
    assert fast == slow
    assert any(f["monotone_limit"] is not None for f in fast["families"])
    assert any(f["fastest"] and f["fastest"]["norm_T"] is not None for f in fast["families"])


def test_deferred_figures_are_computed_once_when_read(ex1_model, monkeypatch):
    problem, model = ex1_model
    calls = []
    limit = recommend_module._monotone_limit

    def counted(*args):
        calls.append(1)
        return limit(*args)

    monkeypatch.setattr(recommend_module, "_monotone_limit", counted)
    rec = recommend(problem, model, iterations=10, families=("paper", "p-type"))
    assert calls == []                                   # a run reads no monotone limit
    first = [f.monotone_limit for f in rec.families]
    assert len(calls) == 2 and [f.monotone_limit for f in rec.families] == first and len(calls) == 2
    # the value read equals the one computed directly on the model
    sc = recommend_module._Scorer(problem, model, 10, None, None, None)
    direct = limit(sc, lambda v: ReciprocalIOCPLaw(gain=v), recommend_module._GAINS, True)
    assert first[0] == direct


def test_a_deferred_field():
    @dataclasses.dataclass(frozen=True)
    class Box:
        name: str
        value: float = deferred()
        after: int = 0

    calls = []
    box = Box("a", Deferred(lambda: calls.append(1) or 2.5))
    assert isinstance(stored(box, "value"), Deferred) and calls == []
    moved = dataclasses.replace(box, name="b", value=stored(box, "value"))
    assert calls == [] and box.value == 2.5 and moved.value == 2.5 and len(calls) == 1   # one function, kept
    assert Box("c", 1.0).value == 1.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        box.value = 3.0
    with pytest.raises(TypeError, match="expected a function"):
        Deferred(3.0)
    with pytest.raises(TypeError):
        Box("d")                                         # the field has no default


def test_a_run_records_its_design_seconds(ex1):
    plant = MultiAgentSystem(ex1.agents, ex1.N)
    problem = ILCProblem(ex1.reference, ex1.topology, ex1.u0)
    auto = run(plant, problem, law=AutoLaw(iterations=4), options=RunOptions(iterations=4))
    paper = run(MultiAgentSystem(ex1.agents, ex1.N), problem, options=RunOptions(iterations=4))
    for hist, designed in ((auto, True), (paper, False)):
        t = hist.metadata["timings"]
        assert set(t) == {"cpu_seconds", "design_seconds", "trials_seconds", "rest_seconds"}
        assert all(v >= 0 for v in t.values())
        assert t["design_seconds"] + t["trials_seconds"] + t["rest_seconds"] == pytest.approx(t["cpu_seconds"])
        assert (t["design_seconds"] > 0) == designed
    # the clock readings are not part of what makes two runs equal
    again = run(MultiAgentSystem(ex1.agents, ex1.N), problem, options=RunOptions(iterations=4))
    assert again.equals(paper)
    other = dataclasses.replace(again, metadata={**again.metadata, "seed": 3})
    assert not other.equals(paper)


def test_a_refused_candidate_is_none_in_a_batch(ex1_model, monkeypatch):
    problem, model = ex1_model
    sc = recommend_module._Scorer(problem, model, 5, None, None, None)
    init = recommend_module._Scorer.init

    def refuse_gradient(self, law):
        if isinstance(law, GradientLaw):
            raise MasilcError("refused")
        return init(self, law)

    monkeypatch.setattr(recommend_module._Scorer, "init", refuse_gradient)
    got = sc.candidates([("paper", "gain", 1.0, ReciprocalIOCPLaw()), ("gradient", "gain", 1.0, GradientLaw()),
                         ("paper", "gain", 0.5, ReciprocalIOCPLaw(gain=0.5))])
    assert got[1] is None and got[0].law == ReciprocalIOCPLaw() and got[2].value == 0.5
    np.testing.assert_array_equal(got[2].forecast.error_max,
                                  forecast(ReciprocalIOCPLaw(gain=0.5), problem, model, 5).error_max)
