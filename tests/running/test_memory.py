"""What a run holds in memory: the packed band of Ĝ, and the peak the budget estimates."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

import masilc
from masilc import GaussianNoise, ILCProblem, MultiAgentSystem, identify
from masilc.identification.model import LiftedBand, band_length, trial_bytes
from masilc.running.budget import estimate_run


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
    h = masilc.run(plant_of(ex1, 2, 0.01), problem,
                   identification=masilc.IdentificationSpec(delta=10.0, repeats=2, lifted=6),
                   options=masilc.RunOptions(iterations=3))
    band = h.identification.lifted
    assert isinstance(band, LiftedBand) and band.lag == 6
    h.save(tmp_path / "h.npz")
    with np.load(tmp_path / "h.npz") as z:
        assert "iocp_lifted_packed" in z.files and "iocp_lifted_band" not in z.files
    back = masilc.History.load(tmp_path / "h.npz")
    assert back.identification.lifted == band


# ---------------------------------------------------------------- the estimate against a real peak
CHILD = r'''
import json, sys
import numpy as np
import masilc
from masilc.running.budget import estimate_run
M, N, K, law, keep = 50, 400, 4, sys.argv[1], sys.argv[2]
A = 0.3 * np.eye(3) + np.diag([0.1, 0.1], 1)
agents = [masilc.LTVAgent(A * (1 + 0.01 * j), [1.0, 0.0, 0.0], [1.0, 1.0, 1.0]) for j in range(M)]
plant = masilc.MultiAgentSystem(agents, horizon=N)
j = np.arange(M)
adj = np.zeros((M, M))
adj[j, (j - 1) % M] = 0.5
pin = np.zeros(M)
pin[0] = 0.5
problem = masilc.ILCProblem(np.sin(np.arange(1, N + 1) / 20), masilc.Topology.from_adjacency(adj, pin), u0=0.1)
lawobj = None if law == "paper" else masilc.make_law(law)
masilc.run(plant, problem, law=lawobj, options=masilc.RunOptions(iterations=K, analysis=False, keep=keep),
           supervision=False)
est = estimate_run(M, N, 1, K, state=3, analysis=False, keep=keep, needs=getattr(lawobj, "needs", "iocp"))
peak = [int(line.split()[1]) * 1024 for line in open("/proc/self/status") if line.startswith("VmHWM")][0]
print(json.dumps({"peak": peak, "estimate": est.peak_bytes}))
'''


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="VmHWM of /proc/self/status")
def test_estimate_follows_the_measured_peak_of_a_run():
    """Peak RSS (VmHWM) of a fresh process per run: the estimate is above it, by less than 1.6x.

    A law that needs the lifted matrices keeps Ĝ whole and builds its own K_j
    even without the analysis: 2·M·N² floats more than the paper's law.
    """
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1")
    configs = [("paper", "last"), ("norm-optimal", "last")]
    procs = [subprocess.Popen([sys.executable, "-c", CHILD, law, keep], stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True, env=env) for law, keep in configs]
    out = {}
    for (law, _), p in zip(configs, procs):
        stdout, stderr = p.communicate(timeout=300)
        assert p.returncode == 0, stderr[-2000:]
        out[law] = json.loads(stdout.strip().splitlines()[-1])
    for law, r in out.items():
        assert r["peak"] <= r["estimate"] <= 1.6 * r["peak"], (law, r)
    lifted = 2 * 50 * 400 * 400 * 8                      # Ĝ and K_j, (M, N, N) each
    gains = 2 * 50 * 400 * 8                             # the paper's law: its gains (M, N)
    assert out["norm-optimal"]["estimate"] - out["paper"]["estimate"] == lifted - gains
    assert out["norm-optimal"]["peak"] - out["paper"]["peak"] >= 0.6 * lifted, out


def test_estimate_of_the_lifted_matrices_follows_what_is_kept():
    M, N = 100, 1000
    MN2 = M * N * N * 8
    part = lambda **kw: estimate_run(M, N, 1, 5, **kw).parts["lifted matrices"]   # noqa: E731
    assert part(analysis=False) == 0                                   # the paper's law, no analysis
    assert part(analysis=False, needs="lifted") == MN2                 # the law needs Ĝ: whole
    assert part(analysis=True, needs="lifted", memory=2**20) == MN2    # whatever the memory
    w = (2**30 // 2) // (8 * M * N) - 1                                # the band "auto" keeps in 1 GiB
    assert part(analysis=True) == M * band_length(w, N) * 8 < M * (w + 1) * N * 8
    assert part(analysis=True, lifted="none") == 0
    assert part(analysis=True, lifted=7) == M * band_length(7, N) * 8
    assert part(analysis=True, memory=4 * MN2) == MN2
    assert estimate_run(M, N, 0, 5, analysis=True).parts["lifted matrices"] == 0   # identification passed in
