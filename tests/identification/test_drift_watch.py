"""The drift watch: a trend over learning trials of what the model does not explain, not a size test."""

import numpy as np
import pytest

from masilc.identification.drift_watch import FALSE_ALARM, DriftWatch

M, N = 3, 30


def plant(seed=0):
    """Lower-triangular lifted G (a causal plant), its free response and learning inputs that keep changing."""
    rng = np.random.default_rng(seed)
    G = np.tril(rng.normal(size=(M, N, N)) * 0.3) + np.eye(N)[None] * 2.0
    free = rng.normal(size=(M, N))
    return rng, G, free


def inputs(rng, trials):
    """Inputs that converge geometrically to a fixed one, with a random wobble (as learning under noise sends)."""
    target = rng.normal(size=(M, N))
    return [target * (1 - 0.9 ** (i + 1)) + 0.05 * rng.normal(size=(M, N)) for i in range(trials)]


def watch_all(G, U, Y, model_error=0.0):
    watch, found = DriftWatch.start(), []
    for u, y in zip(U, Y):
        watch = watch.add(G, u, y)
        f = watch.test(model_error)
        if f is not None:
            found.append(f)
    return found


@pytest.mark.parametrize("initial", [0.0, 5.0])
def test_noise_and_a_random_initial_state_are_not_drift(initial):
    """300 trials of a plant that stays: white noise and a random initial state (a free response that jumps by far
    more than the noise from trial to trial, along a few directions) give no trend, whatever their size."""
    rng, G, free = plant(1)
    modes = rng.normal(size=(2, N))                     # the free responses of two initial-state directions
    U = inputs(rng, 300)
    Y = [np.einsum("jts,js->jt", G, u) + free + initial * rng.normal(size=(M, 2)) @ modes
         + 0.01 * rng.normal(size=(M, N)) for u in U]
    assert watch_all(G, U, Y) == []


def test_a_converging_input_on_an_inexact_model_is_not_drift():
    """Ĝ 3 % off G: while the input converges, (G − Ĝ) u_k moves steadily too; the validated model error explains it."""
    rng, G, free = plant(2)
    U = inputs(rng, 120)
    Y = [np.einsum("jts,js->jt", G, u) + free + 0.01 * rng.normal(size=(M, N)) for u in U]
    assert watch_all(0.97 * G, U, Y, model_error=0.03 * 3) == []


@pytest.mark.parametrize("rate", [0.002, -0.001])
def test_a_drifting_gain_is_found_with_its_rate(rate):
    """y_i = (1 + r i)(free + G u_i) + noise: the watch finds the drift within a window or two and measures r."""
    rng, G, free = plant(3)
    U = inputs(rng, 60)
    Y = [(1 + rate * i) * (np.einsum("jts,js->jt", G, u) + free) + 0.01 * rng.normal(size=(M, N))
         for i, u in enumerate(U)]
    found = watch_all(G, U, Y, model_error=0.05)
    assert found, "the drift went unseen"
    first = found[0]
    assert first["window"] == 20 and max(abs(t) for t in first["t"]) > first["threshold"]
    np.testing.assert_allclose(first["rate"], rate, rtol=0.3)
    assert "drifts from trial to trial" in first["note"]


def test_threshold_is_the_student_t_quantile():
    """The false-alarm level per trial and agent, two-sided, for a straight-line fit over m points (m − 2 dof)."""
    from scipy import stats

    w = DriftWatch.start(12)
    assert w.threshold == pytest.approx(stats.t.ppf(1 - FALSE_ALARM / 2, 10), rel=1e-9)
