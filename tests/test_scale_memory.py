"""What a run holds in memory: the packed band of Ĝ, and the peak the budget estimates."""

from __future__ import annotations

import numpy as np
import pytest

import masilc
from masilc import GaussianNoise, ILCProblem, MultiAgentSystem, identify
from masilc.identification.nstep import LiftedBand, band_length, trial_bytes


def plant_of(ex1, seed=None, std=0.0):
    return MultiAgentSystem(ex1.agents, ex1.N, noise=GaussianNoise(std) if std else None, rng=seed)


# ---------------------------------------------------------------- the packed band
@pytest.mark.parametrize("lag", [0, 1, 7, 40])
@pytest.mark.parametrize("batch", [1, 13, 10_000])
def test_band_holds_exactly_the_entries_of_the_whole_estimate(ex1, lag, batch):
    """The band is Ĝ's lower band, bit for bit, whatever the batches, with noise and Q > 1."""
    mem = batch * trial_bytes(ex1.M, ex1.N)
    whole = identify(plant_of(ex1, 4, 0.01), ex1.u0, 10.0, 3, lifted="full", batch_memory=mem).lifted
    band = identify(plant_of(ex1, 4, 0.01), ex1.u0, 10.0, 3, lifted=lag, batch_memory=mem).lifted
    assert isinstance(band, LiftedBand) and band.lag == lag
    N = ex1.N
    for d in range(lag + 1):
        s = np.arange(N - d)
        np.testing.assert_array_equal(band.lag_entries(d), whole[:, s + d, s])
    t, s = np.indices((N, N))
    np.testing.assert_array_equal(band.to_dense(), np.where((t - s >= 0) & (t - s <= lag), whole, 0.0))
    # packed: lag d holds N - d numbers, nothing past the corner or above the diagonal
    assert band.packed.shape == (ex1.M, sum(N - d for d in range(lag + 1))) == (ex1.M, band_length(lag, N))
    assert band.packed.nbytes < ex1.M * (lag + 1) * N * 8 or lag == 0


def test_band_products_and_padded_form():
    rng = np.random.default_rng(1)
    M, w, N = 3, 4, 9
    padded = rng.standard_normal((M, w + 1, N))
    band = LiftedBand(padded)
    G = np.zeros((M, N, N))                       # Ĝ[s + d, s] = padded[:, d, s] for s + d < N, written out
    for d in range(w + 1):
        for s in range(N - d):
            G[:, s + d, s] = padded[:, d, s]
    np.testing.assert_array_equal(band.to_dense(), G)
    x = rng.standard_normal((M, N))
    np.testing.assert_allclose(band.matvec(x), np.einsum("jts,js->jt", G, x), rtol=0, atol=1e-13)
    np.testing.assert_allclose(band.rmatvec(x), np.einsum("jts,jt->js", G, x), rtol=0, atol=1e-13)
    keep = np.arange(N)[None, :] + np.arange(w + 1)[:, None] < N   # (w+1, N): inside the matrix
    np.testing.assert_array_equal(band.data, np.where(keep, padded, 0.0))
    again = LiftedBand.from_packed(band.packed, N)
    assert again == band and again.lag == w
    with pytest.raises(masilc.MasilcError, match="packed"):
        LiftedBand.from_packed(band.packed[:, :-1], N)


def test_history_saves_the_band_packed_and_loads_it_back_equal(tmp_path, ex1):
    problem = ILCProblem(ex1.reference, ex1.topology, u0=ex1.u0)
    h = masilc.run(plant_of(ex1, 2, 0.01), problem, delta=10.0, repeats=2, iterations=3, lifted=6)
    band = h.identification.lifted
    assert isinstance(band, LiftedBand) and band.lag == 6
    h.save(tmp_path / "h.npz")
    with np.load(tmp_path / "h.npz") as z:
        assert "iocp_lifted_packed" in z.files and "iocp_lifted_band" not in z.files
    back = masilc.History.load(tmp_path / "h.npz")
    assert back.identification.lifted == band
