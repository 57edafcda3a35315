"""Measurement noise models (Assumption 4) and reproducibility from a seed."""

import numpy as np
import pytest
from scipy import stats

from masilc import (GaussianNoise, ILCProblem, MasilcError, MultiAgentSystem, NoNoise, TruncatedGaussianNoise,
                    UniformNoise, make_noise, run)
from masilc import IdentificationSpec, RunOptions

N_SAMPLES = 200_000


def _var_bounds(sigma2, n, kurtosis):
    """5-sigma band of the sample variance: var(s²) ≈ σ⁴ (κ − 1 + 2/(n−1)) / n."""
    sd = sigma2 * np.sqrt((kurtosis - 1 + 2 / (n - 1)) / n)
    return sigma2 - 5 * sd, sigma2 + 5 * sd


def test_gaussian_variance_is_std_squared():
    m = GaussianNoise(0.02)
    assert m.variance == pytest.approx(0.02 ** 2, rel=1e-15)
    assert m.bound == np.inf
    x = m.sample(np.random.default_rng(0), (N_SAMPLES,))
    lo, hi = _var_bounds(m.variance, N_SAMPLES, 3.0)
    assert lo < x.var(ddof=1) < hi
    assert abs(x.mean()) < 5 * 0.02 / np.sqrt(N_SAMPLES)


def test_uniform_variance_is_bound_squared_over_3():
    m = UniformNoise(0.3)
    assert m.variance == pytest.approx(0.09 / 3, rel=1e-15)
    x = m.sample(np.random.default_rng(1), (400, 500))
    assert x.shape == (400, 500)
    assert np.all(np.abs(x) <= 0.3)
    lo, hi = _var_bounds(m.variance, x.size, 1.8)   # kurtosis of a uniform: 9/5
    assert lo < x.var(ddof=1) < hi


@pytest.mark.parametrize("std, bound", [(0.02, 0.03), (1.0, 2.0), (0.5, 0.2)])
def test_truncated_gaussian_variance_and_bound(std, bound):
    m = TruncatedGaussianNoise(std, bound)
    # closed form: σ² (1 − 2 z φ(z) / (2 Φ(z) − 1)), z = bound / std
    z = bound / std
    closed = std ** 2 * (1 - 2 * z * stats.norm.pdf(z) / (2 * stats.norm.cdf(z) - 1))
    assert m.variance == pytest.approx(closed, rel=1e-10)
    assert m.variance == pytest.approx(stats.truncnorm(-z, z, scale=std).var(), rel=1e-12)
    assert m.variance < std ** 2
    x = m.sample(np.random.default_rng(2), (N_SAMPLES,))
    assert np.all(np.abs(x) <= bound)
    assert x.max() > 0.9 * bound and x.min() < -0.9 * bound
    kurt = stats.truncnorm(-z, z).stats(moments="k") + 3.0
    lo, hi = _var_bounds(m.variance, N_SAMPLES, float(kurt))
    assert lo < x.var(ddof=1) < hi
    assert abs(x.mean()) < 5 * np.sqrt(m.variance / N_SAMPLES)


def test_no_noise():
    m = NoNoise()
    assert m.variance == 0.0 and m.bound == 0.0
    np.testing.assert_array_equal(m.sample(np.random.default_rng(0), (3, 2)), np.zeros((3, 2)))


def test_make_noise_builds_each_kind():
    assert isinstance(make_noise(), NoNoise)
    assert make_noise("gaussian", std=0.1) == GaussianNoise(0.1)
    assert make_noise("uniform", bound=0.2) == UniformNoise(0.2)
    assert make_noise("truncated-gaussian", std=0.1, bound=0.3) == TruncatedGaussianNoise(0.1, 0.3)
    for m in (NoNoise(), GaussianNoise(0.1), UniformNoise(0.2), TruncatedGaussianNoise(0.1, 0.3)):
        params = m.params()
        kind = params.pop("kind")
        assert make_noise(kind, **params) == m


def test_make_noise_bad_kinds_and_params():
    with pytest.raises(MasilcError, match=r"noise kind: expected one of none, gaussian, uniform, "
                                          r"truncated-gaussian, got 'laplace'"):
        make_noise("laplace", std=1.0)
    with pytest.raises(MasilcError, match=r"noise std: required for kind 'gaussian'"):
        make_noise("gaussian")
    with pytest.raises(MasilcError, match=r"noise bound: required for kind 'uniform'"):
        make_noise("uniform")
    with pytest.raises(MasilcError, match=r"noise bound: required for kind 'truncated-gaussian'"):
        make_noise("truncated-gaussian", std=0.1)
    with pytest.raises(MasilcError, match=r"noise bound: not used by kind 'gaussian'"):
        make_noise("gaussian", std=0.1, bound=1.0)
    with pytest.raises(MasilcError, match=r"noise std: not used by kind 'none'"):
        make_noise("none", std=0.1)
    with pytest.raises(MasilcError, match=r"noise std: must be >= 0, got -0.1"):
        make_noise("gaussian", std=-0.1)
    with pytest.raises(MasilcError, match=r"noise std: must be finite, got nan"):
        make_noise("gaussian", std=float("nan"))
    with pytest.raises(MasilcError, match=r"noise bound: must be >= 0, got -1"):
        make_noise("uniform", bound=-1.0)
    with pytest.raises(MasilcError, match=r"noise std: must be > 0, got 0"):
        make_noise("truncated-gaussian", std=0.0, bound=1.0)
    with pytest.raises(MasilcError, match=r"noise bound: must be finite, got inf"):
        make_noise("truncated-gaussian", std=1.0, bound=float("inf"))
    with pytest.raises(MasilcError, match=r"noise std: expected a number, got '0.1'"):
        GaussianNoise("0.1")


# ---------------------------------------------------------- reproducibility

def _noisy_run(ex1, noise, seed, K=5):
    plant = MultiAgentSystem(ex1.agents, ex1.N, noise=noise, rng=seed)
    return run(plant, ILCProblem(ex1.reference, ex1.topology, ex1.u0),
               identification=IdentificationSpec(delta=10.0, repeats=2), options=RunOptions(iterations=K))


@pytest.mark.parametrize("noise", [GaussianNoise(0.01), UniformNoise(0.02), TruncatedGaussianNoise(0.01, 0.02)])
def test_same_seed_same_run_different_seed_different_run(ex1, noise):
    a = _noisy_run(ex1, noise, 123)
    b = _noisy_run(ex1, noise, 123)
    c = _noisy_run(ex1, noise, 124)
    assert a.equals(b)
    np.testing.assert_array_equal(a.outputs, b.outputs)
    np.testing.assert_array_equal(a.identification.experiments, b.identification.experiments)
    assert not np.array_equal(a.outputs, c.outputs)
    assert not np.array_equal(a.identification.iocp, c.identification.iocp)
    # the noise really entered: measured minus true outputs is nonzero and bounded where it should be
    w = a.outputs - a.true_outputs
    assert np.all(w != 0)
    assert np.all(np.abs(w) <= noise.bound)


def test_generator_instance_is_used_as_given(ex1):
    g1 = np.random.default_rng(9)
    g2 = np.random.default_rng(9)
    p1 = MultiAgentSystem(ex1.agents, ex1.N, noise=GaussianNoise(0.1), rng=g1)
    p2 = MultiAgentSystem(ex1.agents, ex1.N, noise=GaussianNoise(0.1), rng=g2)
    assert p1.rng is g1
    U = np.zeros((2, ex1.M, ex1.N))
    np.testing.assert_array_equal(p1.run_trials(U), p2.run_trials(U))
    # every trial gets fresh noise: within a batch and between calls
    y1, y2 = p1.run_trials(U), p1.run_trials(U)
    assert not np.array_equal(y1, y2)
    assert not np.array_equal(y1[0], y1[1])


@pytest.mark.parametrize("bound", [3.0, 0.5, 0.02])   # rejection sampling (first two) and inverse CDF
def test_truncated_gaussian_samples_follow_the_truncated_law(bound):
    from scipy import stats

    noise = TruncatedGaussianNoise(2.0, 2.0 * bound)
    x = noise.sample(np.random.default_rng(11), (40, 500)).ravel()
    assert np.abs(x).max() <= 2.0 * bound
    ks = stats.kstest(x, stats.truncnorm(-bound, bound, scale=2.0).cdf)
    assert ks.pvalue > 1e-4
