"""Theorem 3 and Remark 4 on the Example 3 UAV model (N = 20, ω ~ N(0, 0.02²)).

Single-experiment estimate (y_t(t+1) − y_0(t+1))/δ: mean c(t+1)b(t), variance
2χ²/δ²; the mean of Q experiments has variance 2χ²/(Qδ²). Estimates at
different (j, t) use disjoint noise samples, so they are independent and the
chi-square bounds below are exact for Gaussian noise.
"""

import numpy as np
import pytest
from scipy import stats

from masilc import GaussianNoise, IdentificationError, MultiAgentSystem, UniformNoise, identify

ALPHA = 1e-7   # total false-alarm probability budget of each bound


def _chi2_bounds(dof, alpha=ALPHA):
    return stats.chi2.ppf(alpha / 2, dof), stats.chi2.isf(alpha / 2, dof)


@pytest.mark.parametrize("delta", [5.0, 20.0])
def test_single_estimate_mean_and_variance(uav, delta):
    M, N, Q, chi = uav.M, uav.N, 2000, uav.noise_std
    plant = MultiAgentSystem([uav.agent] * M, N, noise=GaussianNoise(chi), rng=int(delta))
    res = identify(plant, uav.u0, delta=delta, repeats=Q)
    g = uav.iocp                                  # c(t+1) b(t) = Bd[0] = 0.3409 (eq. 5.10)
    assert g == pytest.approx(0.3409, abs=5e-5)
    sigma2 = 2 * chi ** 2 / delta ** 2            # Theorem 3
    assert res.experiments.shape == (Q, M, N)
    # mean of Q experiments: z-scores against sd sqrt(2χ²/(Qδ²)), Bonferroni over M·N cells
    z = (res.iocp - g) / np.sqrt(sigma2 / Q)
    assert np.abs(z).max() < stats.norm.isf(ALPHA / (2 * M * N))
    lo, hi = _chi2_bounds(M * N)
    assert lo < np.sum(z ** 2) < hi
    # per-time sample variance returned by identify: (Q−1) s²/σ² ~ χ²(Q−1) in every cell
    assert res.variance.shape == (M, N)
    lo1, hi1 = _chi2_bounds(Q - 1, ALPHA / (M * N))
    scaled = (Q - 1) * res.variance / sigma2
    assert np.all((scaled > lo1) & (scaled < hi1))
    # pooled over the M·N independent cells: χ²(M·N·(Q−1)), about ±4 % at this level
    lo2, hi2 = _chi2_bounds(M * N * (Q - 1))
    assert lo2 < scaled.sum() < hi2
    # standard error reported = sqrt(variance / Q) ≈ sqrt(2χ²/(Qδ²))
    np.testing.assert_allclose(res.standard_error, np.sqrt(res.variance / Q), rtol=1e-14)
    # the lower-triangular lifted estimates are unbiased as well (same variance per entry)
    G = uav.G1
    t, s = np.tril_indices(N)
    zl = (res.lifted[:, t, s] - G[t, s][None]) / np.sqrt(sigma2 / Q)
    assert np.abs(zl).max() < stats.norm.isf(ALPHA / (2 * M * t.size))


def test_variance_scales_as_one_over_delta_squared(uav):
    M, N, Q, chi = uav.M, uav.N, 1000, uav.noise_std
    v = {}
    for delta in (5.0, 20.0):
        plant = MultiAgentSystem([uav.agent] * M, N, noise=GaussianNoise(chi), rng=100 + int(delta))
        v[delta] = identify(plant, uav.u0, delta=delta, repeats=Q).variance.mean()
    # ratio of two pooled variance estimates with dof = M N each: F-distribution
    dof = M * N * (Q - 1)
    ratio = (v[5.0] / v[20.0]) / 16.0
    assert stats.f.ppf(ALPHA / 2, dof, dof) < ratio < stats.f.isf(ALPHA / 2, dof, dof)


def test_mean_of_Q_has_variance_2chi2_over_Q_delta2(uav):
    """Repeat the whole Q-experiment identification R times and look at the spread of ĝ."""
    M, N, Q, R, chi, delta = uav.M, uav.N, 10, 150, uav.noise_std, 5.0
    plant = MultiAgentSystem([uav.agent] * M, N, noise=GaussianNoise(chi), rng=7)
    g_hat = np.array([identify(plant, uav.u0, delta=delta, repeats=Q).iocp for _ in range(R)])
    sigma2_Q = 2 * chi ** 2 / (Q * delta ** 2)
    s2 = g_hat.var(axis=0, ddof=1)               # (M, N), each (R−1) s²/σ² ~ χ²(R−1)
    lo, hi = _chi2_bounds(M * N * (R - 1))
    assert lo < ((R - 1) * s2 / sigma2_Q).sum() < hi
    # and the mean over the R runs is unbiased: sd sqrt(σ²_Q / R)
    z = (g_hat.mean(axis=0) - uav.iocp) / np.sqrt(sigma2_Q / R)
    assert np.abs(z).max() < stats.norm.isf(ALPHA / (2 * M * N))


def test_theorem3_holds_for_bounded_uniform_noise(uav):
    """Assumption 4 with uniform noise: χ² = ϖ²/3, still variance 2χ²/δ²."""
    M, N, Q, delta, bound = uav.M, uav.N, 2000, 5.0, 0.05
    plant = MultiAgentSystem([uav.agent] * M, N, noise=UniformNoise(bound), rng=3)
    res = identify(plant, uav.u0, delta=delta, repeats=Q)
    sigma2 = 2 * (bound ** 2 / 3) / delta ** 2
    # ω_t − ω_0 is triangular with kurtosis 2.4: var(s²) ≈ (2.4 − 1) σ⁴ / Q per cell
    pooled = res.variance.mean()
    sd = sigma2 * np.sqrt(1.4 / (Q * M * N))
    assert abs(pooled - sigma2) < 6 * sd
    z = (res.iocp - uav.iocp) / np.sqrt(sigma2 / Q)
    assert np.abs(z).max() < 6.0


def test_sign_change_across_experiments_is_refused():
    """Large noise against a tiny IOCP: the single estimates change sign (Assumption 2 fails)."""
    from masilc import LTVAgent

    N = 5
    agents = [LTVAgent(A=[[0.5]], b=[1.0], c=[1.0]), LTVAgent(A=[[0.5]], b=[1e-3], c=[1.0])]
    plant = MultiAgentSystem(agents, N, noise=GaussianNoise(0.5), rng=0)
    with pytest.raises(IdentificationError, match=r"agent 2, t = \d+: the IOCP estimates change sign across "
                                                  r"the 20 experiments"):
        identify(plant, 0.0, delta=10.0, repeats=20)
    # the same plant without the tiny agent, with enough δ, is fine
    plant2 = MultiAgentSystem(agents[:1], N, noise=GaussianNoise(0.01), rng=0)
    res = identify(plant2, 0.0, delta=5.0, repeats=20)
    assert np.all(np.abs(res.iocp - 1.0) < 0.05)
