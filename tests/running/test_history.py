"""History.save / History.load round trip (one .npz, written atomically)."""

import json
import os
import stat
import zipfile

import numpy as np
import pytest

from masilc import GaussianNoise, History, ILCProblem, MasilcError, MultiAgentSystem, run
from masilc import IdentificationSpec, RunOptions


def _assert_histories_equal(a, b):
    for name in ("reference", "inputs", "outputs", "consensus"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
        assert getattr(a, name).dtype == getattr(b, name).dtype
    if a.true_outputs is None:
        assert b.true_outputs is None
    else:
        np.testing.assert_array_equal(a.true_outputs, b.true_outputs)
    ia, ib = a.identification, b.identification
    for name in ("iocp", "experiments", "lifted", "base_outputs", "delta"):
        np.testing.assert_array_equal(getattr(ia, name), getattr(ib, name))
    if ia.variance is None:
        assert ib.variance is None
    else:
        np.testing.assert_array_equal(ia.variance, ib.variance)
    assert (ia.repeats, ia.trials) == (ib.repeats, ib.trials)
    assert a.analysis == b.analysis
    assert a.learning_trials == b.learning_trials
    assert a.metadata == b.metadata
    assert a.equals(b) and b.equals(a)


@pytest.fixture(scope="module")
def noisy_history(ex1):
    plant = MultiAgentSystem(ex1.agents, ex1.N, noise=GaussianNoise(0.01), rng=42)
    return run(plant, ILCProblem(ex1.reference, ex1.topology, ex1.u0),
               identification=IdentificationSpec(delta=10.0, repeats=3),
               options=RunOptions(iterations=6, metadata={"seed": 42, "name": "example 2", "tags": ["noise", "Q=3"]}))


def test_round_trip_with_noise(tmp_path, noisy_history):
    h = noisy_history
    assert h.identification.variance is not None and h.true_outputs is not None
    path = tmp_path / "hist.npz"
    h.save(path)
    assert sorted(os.listdir(tmp_path)) == ["hist.npz"]          # no temp files left
    assert zipfile.is_zipfile(path)
    with np.load(path, allow_pickle=False) as data:              # a valid npz, no pickles
        np.testing.assert_array_equal(data["inputs"], h.inputs)
        np.testing.assert_array_equal(data["iocp_variance"], h.identification.variance)
        meta = json.loads(str(data["metadata_json"]))
    assert meta["metadata"]["seed"] == 42
    back = History.load(path)
    _assert_histories_equal(back, h)
    assert back.metadata["tags"] == ["noise", "Q=3"]


def test_round_trip_noise_free_and_opaque(tmp_path, ex1):
    from masilc import TrialFunctionPlant

    sim = MultiAgentSystem(ex1.agents, ex1.N)
    problem = ILCProblem(ex1.reference, ex1.topology, ex1.u0)
    h1 = run(sim, problem, options=RunOptions(iterations=4))
    assert h1.identification.variance is None
    h2 = run(TrialFunctionPlant(lambda u: sim.run_trials(u[None])[0], ex1.M, ex1.N), problem,
             options=RunOptions(iterations=4, analysis=False, tolerance=0.0))
    assert h2.true_outputs is None and h2.analysis is None
    for name, h in (("a.npz", h1), ("b.npz", h2)):
        h.save(tmp_path / name)
        _assert_histories_equal(History.load(tmp_path / name), h)
    assert sorted(os.listdir(tmp_path)) == ["a.npz", "b.npz"]


def test_equals_detects_a_difference(tmp_path, noisy_history):
    noisy_history.save(tmp_path / "h.npz")
    back = History.load(tmp_path / "h.npz")
    import dataclasses

    changed = dataclasses.replace(back, inputs=back.inputs + 1e-12)
    assert not changed.equals(noisy_history)
    changed = dataclasses.replace(back, metadata={**back.metadata, "seed": 43})
    assert not changed.equals(noisy_history)


def test_failed_save_leaves_old_file_and_no_temp(tmp_path, noisy_history, monkeypatch):
    path = tmp_path / "h.npz"
    noisy_history.save(path)
    before = path.read_bytes()

    def boom(*args, **kwargs):
        raise RuntimeError("disk full")

    monkeypatch.setattr(np, "savez_compressed", boom)
    with pytest.raises(RuntimeError, match="disk full"):
        noisy_history.save(path)
    assert path.read_bytes() == before
    assert sorted(os.listdir(tmp_path)) == ["h.npz"]


def test_load_rejects_other_files(tmp_path):
    bad = tmp_path / "junk.npz"
    bad.write_bytes(b"not a zip file at all")
    with pytest.raises(MasilcError, match="not a readable masilc history"):
        History.load(bad)
    other = tmp_path / "other.npz"
    np.savez(other, x=np.arange(3))
    with pytest.raises(MasilcError, match="not a masilc history file"):
        History.load(other)
    fake = tmp_path / "fake.npz"
    np.savez(fake, metadata_json=np.array(json.dumps({"format": "something-else"})))
    with pytest.raises(MasilcError, match="not a masilc history file"):
        History.load(fake)


def test_saved_file_respects_umask(tmp_path, noisy_history):
    old = os.umask(0o022)
    try:
        noisy_history.save(tmp_path / "h.npz")
        np.save(tmp_path / "plain.npy", np.zeros(1))   # what an ordinary write gives
    finally:
        os.umask(old)
    mode = stat.S_IMODE(os.stat(tmp_path / "h.npz").st_mode)
    plain = stat.S_IMODE(os.stat(tmp_path / "plain.npy").st_mode)
    assert plain == 0o644
    assert mode == plain
