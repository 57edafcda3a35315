"""noisy_forecast_many gives every law the numbers noisy_forecast gives it with the same bound, bit for bit: drawn
plants, gain factors and noise, Hammerstein plants behind an input map, a candidate stopped at its first, a middle or
no sequence, a blow-up below the bound, and the laws it does not batch."""

import numpy as np
import pytest

from masilc import ILCProblem, MultiAgentSystem, identify
from masilc.analysis.input_map import InputMap
from masilc.analysis.noise_forecast import noisy_forecast
from masilc.laws import PTypeLaw, ReciprocalIOCPLaw
from masilc.laws.constrained import ConstrainedLaw
from masilc.laws.gated import GatedLaw
from masilc.laws.momentum import MomentumLaw
from masilc.laws.optimal import GradientLaw, NormOptimalLaw
from masilc.laws.polynomial import PolynomialLaw
from masilc.tuning.batch_noisy import noisy_forecast_many
from masilc.tuning.robust import RISE, gain_factors

K = 30


@pytest.fixture(scope="module")
def setting(ex1):
    problem = ILCProblem(ex1.reference, ex1.topology, ex1.u0)
    return problem, identify(MultiAgentSystem(ex1.agents, ex1.N), ex1.u0, lifted="full")


def _laws():
    laws = [ReciprocalIOCPLaw(gain=g) for g in (0.2, 1.0, 1.9)] + [PTypeLaw(gain=0.5), GradientLaw(gain=1.0)]
    laws += [NormOptimalLaw(weight=1e-4), PolynomialLaw(base=NormOptimalLaw(weight=1e-4)),
             MomentumLaw(base=ReciprocalIOCPLaw(gain=0.7), momentum=0.2),
             GatedLaw(base=ReciprocalIOCPLaw(), noise_std=1e-3), ConstrainedLaw(base=NormOptimalLaw(), limit=2.0)]
    return laws


def _saturating(M):
    """ψ_j(u) = 2 tanh(u/2) on knots over ±6 (a saturating actuator's map)."""
    grid = np.tile(np.linspace(-6.0, 6.0, 25), (M, 1))
    return InputMap(grid, 2.0 * np.tanh(grid / 2.0))


@pytest.mark.filterwarnings("ignore::RuntimeWarning")
@pytest.mark.parametrize("relative, band, sigma, behind",
                         [(0.05, 0.01, 1e-3, False), (0.2, 0.0, None, True), (1.5, 1e12, 1e-3, False)])
def test_each_forecast_is_noisy_forecasts_bit_for_bit(setting, relative, band, sigma, behind):
    problem, model = setting
    M, N = problem.n_agents, problem.horizon
    laws = _laws()
    kw = dict(sequences=3, seed=7, safeguards=None, gain_factors=gain_factors(np.full(M, relative), seed=2),
              model_error=None if sigma is None else np.full((M, N), sigma), stop_above=(RISE, band),
              input_map=_saturating(M) if behind else None)
    one = [noisy_forecast(law, problem, model, K, 2e-3, **kw) for law in laws]
    many = noisy_forecast_many(laws, problem, model, K, 2e-3, **kw)
    for law, a, b in zip(laws, one, many, strict=True):
        assert a.law == b.law and a.stopped == b.stopped, law.describe()
        assert a.error_max.tobytes() == b.error_max.tobytes(), law.describe()
        assert a.input_max.tobytes() == b.input_max.tobytes(), law.describe()
    stops = [int(np.isfinite(f.error_max).all(axis=1).sum()) for f in one if f.stopped]
    if relative == 0.05:     # candidates stopped in their first and in a later sequence, and ones never stopped
        assert 0 in stops and any(s > 0 for s in stops) and not all(f.stopped for f in one)
    if band > 1e6:           # a sequence blown up below the bound, before the last: its candidate ran alone
        assert any(not f.stopped and not np.isfinite(f.error_max[:-1]).all() for f in one)


def test_batches_of_one_candidate_give_the_same_numbers(setting):
    problem, model = setting
    laws = _laws()[:6]
    M, N, S = problem.n_agents, problem.horizon, 3
    kw = dict(sequences=S, seed=1, gain_factors=gain_factors(np.full(M, 0.3)), stop_above=(RISE, 0.0))
    whole = noisy_forecast_many(laws, problem, model, K, 1e-3, **kw)
    # room for the drawn numbers, the plants and one candidate's rows: batches of one
    one_row = S * (K + 1) * M * N * 8 + S * M * N * N * 8 + S * M * N * 80
    small = noisy_forecast_many(laws, problem, model, K, 1e-3, max_bytes=one_row, **kw)
    alone = noisy_forecast_many(laws, problem, model, K, 1e-3, max_bytes=1, **kw)        # no room: noisy_forecast
    for a, b in [*zip(whole, small, strict=True), *zip(whole, alone, strict=True)]:
        assert a.error_max.tobytes() == b.error_max.tobytes() and a.stopped == b.stopped
