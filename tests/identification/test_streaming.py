"""Streaming identification and the keep policies of a run's history."""

from __future__ import annotations

import numpy as np
import pytest

import masilc
from masilc import GaussianNoise, ILCProblem, IdentificationError, MultiAgentSystem, estimate_iocp, identify, plan_identification
from masilc.identification.model import LiftedBand, trial_bytes
from masilc.identification.nstep import IdentificationAccumulator


def plant_of(ex1, seed=None, std=0.0):
    noise = GaussianNoise(std) if std else None
    return MultiAgentSystem(ex1.agents, ex1.N, noise=noise, rng=seed)


def all_at_once(ex1, delta, Q, seed, std):
    plan = plan_identification(ex1.u0, delta, Q, n_agents=ex1.M, horizon=ex1.N)
    return estimate_iocp(plan, plant_of(ex1, seed, std).run_trials(plan.inputs()))


@pytest.mark.parametrize("std, Q", [(0.0, 1), (0.01, 5)])
@pytest.mark.parametrize("batch", [1, 7, 81, 10_000])
def test_streaming_identification_equals_all_at_once(ex1, std, Q, batch):
    delta = 10.0
    ref = all_at_once(ex1, delta, Q, seed=3, std=std)
    mem = batch * trial_bytes(ex1.M, ex1.N)
    got = identify(plant_of(ex1, 3, std), ex1.u0, delta, Q, batch_memory=mem)
    np.testing.assert_array_equal(got.iocp, ref.iocp)          # same sums in the same order
    np.testing.assert_array_equal(got.lifted, ref.lifted)
    np.testing.assert_array_equal(got.experiments, ref.experiments)
    # Welford (single experiments not kept) and a band of lag 5 instead of the whole Ĝ
    lean = identify(plant_of(ex1, 3, std), ex1.u0, delta, Q, batch_memory=mem, keep_experiments=False, lifted=5)
    scale = np.abs(ref.iocp).max()
    np.testing.assert_allclose(lean.iocp, ref.iocp, rtol=0, atol=1e-12 * scale)
    if Q > 1:
        np.testing.assert_allclose(lean.variance, ref.variance, rtol=0, atol=1e-12 * ref.variance.max())
    assert lean.experiments is None and isinstance(lean.lifted, LiftedBand) and lean.lifted.lag == 5
    t, s = np.indices((ex1.N, ex1.N))
    band_of_ref = np.where((t - s >= 0) & (t - s <= 5), ref.lifted, 0.0)
    np.testing.assert_allclose(lean.lifted.to_dense(), band_of_ref, rtol=0, atol=1e-12 * np.abs(ref.lifted).max())
    assert got.trials == lean.trials == Q * (ex1.N + 1)


def test_noise_free_estimate_is_exact(ex1):
    res = identify(plant_of(ex1), ex1.u0, 1.0, batch_memory=3 * trial_bytes(ex1.M, ex1.N))
    np.testing.assert_allclose(res.iocp, ex1.iocp, rtol=1e-10)
    np.testing.assert_allclose(res.lifted, ex1.G, rtol=0, atol=1e-9 * np.abs(ex1.G).max())


@pytest.mark.parametrize("keep_experiments", [True, False])
def test_sign_change_detected_while_streaming(ex1, keep_experiments):
    with pytest.raises(IdentificationError, match="change sign"):
        identify(plant_of(ex1, 1, std=0.5), ex1.u0, 0.01, 4, batch_memory=trial_bytes(ex1.M, ex1.N),
                 keep_experiments=keep_experiments)


def test_accumulator_refuses_too_many_trials(ex1):
    plan = plan_identification(ex1.u0, 1.0, 1, n_agents=ex1.M, horizon=ex1.N)
    acc = IdentificationAccumulator(plan)
    with pytest.raises(masilc.MasilcError, match="pending"):
        acc.record(np.zeros((ex1.N + 2, ex1.M, ex1.N)))
    with pytest.raises(masilc.MasilcError, match="still to run"):
        acc.result()


def test_trial_inputs_slice_the_plan(ex1):
    plan = plan_identification(ex1.u0, np.linspace(1, 2, ex1.N), 3, n_agents=ex1.M, horizon=ex1.N)
    full = plan.inputs()
    for a, b in [(0, 5), (79, 163), (200, plan.n_trials)]:
        np.testing.assert_array_equal(plan.trial_inputs(a, b), full[a:b])


def test_lifted_band_products_equal_dense():
    rng = np.random.default_rng(0)
    band = LiftedBand(rng.standard_normal((3, 4, 9)))
    G = band.to_dense()
    x = rng.standard_normal((3, 9))
    np.testing.assert_allclose(band.matvec(x), np.einsum("jts,js->jt", G, x), atol=1e-13)
    np.testing.assert_allclose(band.rmatvec(x), np.einsum("jts,jt->js", G, x), atol=1e-13)
    np.testing.assert_array_equal(band.diagonal(), np.diagonal(G, axis1=1, axis2=2))


def test_auto_keeps_a_band_when_the_whole_lifted_does_not_fit(ex1):
    res = identify(plant_of(ex1), ex1.u0, 1.0, memory=2 * 8 * ex1.M * ex1.N * 11)  # room for lag 10
    assert isinstance(res.lifted, LiftedBand) and res.lifted.lag == 10
    res = identify(plant_of(ex1), ex1.u0, 1.0, lifted="none")
    assert res.lifted is None
    np.testing.assert_allclose(res.iocp, ex1.iocp, rtol=1e-10)


# ---------------------------------------------------------------- history keep policies

def run_ex1(ex1, supervision=None, **options):
    problem = ILCProblem(ex1.reference, ex1.topology, u0=ex1.u0)
    return masilc.run(plant_of(ex1, 7, 0.01), problem, identification=masilc.IdentificationSpec(delta=10.0, repeats=3),
                      options=masilc.RunOptions(iterations=12, **options), supervision=supervision)


def test_keep_policies_give_the_same_summaries(ex1):
    full = run_ex1(ex1)
    assert full.kept is None and full.inputs.shape[0] == 13
    for keep, kept in [("last", [12]), (5, [0, 5, 10, 12]), ("none", [])]:
        h = run_ex1(ex1, keep=keep)
        assert h.iterations == full.iterations == 12
        np.testing.assert_array_equal(h.error_max, full.error_max)
        np.testing.assert_array_equal(h.true_error_max, full.true_error_max)
        for name in full.summary:
            np.testing.assert_array_equal(h.summary[name], full.summary[name])
        assert h.kept_iterations.tolist() == kept
        for i, k in enumerate(kept):
            np.testing.assert_array_equal(h.inputs[i], full.inputs[k])
            np.testing.assert_array_equal(h.true_outputs[i], full.true_outputs[k])
            np.testing.assert_array_equal(h.consensus[i], full.consensus[k])
    # the summary matches the signals it summarises
    np.testing.assert_allclose(full.summary["error_norm"],
                               np.linalg.norm(full.errors.reshape(13, -1), axis=1), rtol=1e-14)


def test_keep_policy_history_saves_and_loads(ex1, tmp_path):
    h = run_ex1(ex1, keep=4)
    h.save(tmp_path / "h.npz")
    back = masilc.History.load(tmp_path / "h.npz")
    assert back.equals(h)
    assert back.kept_iterations.tolist() == [0, 4, 8, 12]


def test_streamed_history_loads_back_equal(ex1, tmp_path):
    full = run_ex1(ex1)
    streamed = run_ex1(ex1, stream=tmp_path / "run")
    back = masilc.History.load(tmp_path / "run")
    for h in (streamed, back):
        for name in ("inputs", "outputs", "consensus", "true_outputs"):
            np.testing.assert_array_equal(getattr(h, name), getattr(full, name))
        np.testing.assert_array_equal(h.error_max, full.error_max)
        np.testing.assert_array_equal(h.identification.iocp, full.identification.iocp)
    assert isinstance(back.inputs, np.memmap)


def test_bad_keep_refused(ex1):
    with pytest.raises(masilc.MasilcError, match="keep"):
        run_ex1(ex1, keep=0)
    with pytest.raises(masilc.MasilcError, match="keep"):
        run_ex1(ex1, keep="some")


def test_law_without_lifted_and_no_analysis_keeps_no_lifted(ex1):
    h = run_ex1(ex1, analysis=False, supervision=False)
    assert h.identification.lifted is None and h.analysis is None
    np.testing.assert_array_equal(h.error_max, run_ex1(ex1, supervision=False).error_max)
    # the supervisor predicts each step's effect with Ĝ_j: it keeps the lifted matrices as the analysis does
    watched = run_ex1(ex1, analysis=False)
    assert watched.identification.lifted is not None and watched.analysis is None


def test_cli_run_keep_last_writes_results(tmp_path, capsys):
    from masilc.cli import main

    assert main(["run", "example1", "--out", str(tmp_path / "r"), "--iterations", "6", "--keep", "last"]) == 0
    back = masilc.History.load(tmp_path / "r" / "history.npz")
    assert back.kept_iterations.tolist() == [6] and back.error_max.shape == (7, 4)
    assert (tmp_path / "r" / "outputs.png").exists()
    assert main(["run", "example1", "--out", str(tmp_path / "s"), "--keep", "0"]) == 2
    assert "--keep" in capsys.readouterr().err


def test_budget_estimate_follows_streaming():
    from masilc.running.budget import estimate_run

    streamed = estimate_run(1000, 1000, 1, 40, state=3, keep="last")
    at_once = estimate_run(1000, 1000, 1, 40, state=3, keep="last", batch_memory=None, memory=None)
    assert streamed.parts["identification trials"] < 2**30 < at_once.parts["identification trials"]
    assert streamed.parts["lifted matrices"] <= 2**29 < at_once.parts["lifted matrices"]
    assert estimate_run(1000, 1000, 1, 40, state=3, keep="all").parts["learning history"] > \
        10 * streamed.parts["learning history"]
