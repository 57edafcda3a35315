"""The robust scoring's shortcuts give the numbers of the plain path: P e as scipy's product gives it, a noisy
forecast stopped at its bound, and robust_choice against the same choice scored by full forecasts."""

import numpy as np
import pytest
import scipy.sparse as sp

from masilc import ILCProblem, MultiAgentSystem, identify
from masilc._csr import RowProduct
from masilc.analysis.noise_forecast import noisy_forecast
from masilc.laws import PTypeLaw, ReciprocalIOCPLaw
from masilc.tuning import robust
from masilc.tuning.robust import RISE, conservative_variants, gain_factors, robust_choice

K = 25


@pytest.fixture(scope="module")
def setting(ex1):
    problem = ILCProblem(ex1.reference, ex1.topology, ex1.u0)
    return problem, identify(MultiAgentSystem(ex1.agents, ex1.N), ex1.u0)


def test_row_product_is_scipys_product_bit_for_bit():
    rng = np.random.default_rng(3)
    for M in (1, 4, 9, 40):
        A = sp.random_array((M, M), density=0.3, rng=rng, format="coo")
        A = sp.csr_array((np.concatenate([A.data, [0.7]]),        # a duplicate entry and an empty row too
                          (np.concatenate([A.coords[0], [0]]), np.concatenate([A.coords[1], [M - 1]]))), shape=(M, M))
        A = sp.csr_array((A.data, A.indices, A.indptr), shape=(M, M))
        X = rng.normal(size=(M, 60)) * 10.0 ** rng.integers(-8, 8, (M, 1))
        assert (RowProduct(A) @ X).tobytes() == (A @ X).tobytes()
        assert (RowProduct(A) @ X[:, 0]).tobytes() == (A @ X[:, 0]).tobytes()


def test_a_stopped_forecast_ran_what_the_full_one_did_and_stops_where_it_rises(setting):
    problem, model = setting
    M = problem.n_agents
    factors = gain_factors(np.full(M, 1.5))                           # plants up to 4 x the model's gain
    sigma = np.full((M, problem.horizon), 1e-3)
    for law in (ReciprocalIOCPLaw(gain=1.0), ReciprocalIOCPLaw(gain=0.2), PTypeLaw(gain=0.5)):
        kw = dict(sequences=3, seed=4, model_error=sigma, gain_factors=factors)
        full = noisy_forecast(law, problem, model, K, 1e-3, **kw)
        bound = (RISE, 0.01)
        early = noisy_forecast(law, problem, model, K, 1e-3, stop_above=bound, **kw)
        e = full.error_max
        above = ~(e <= bound[0] * e[0, 0] + bound[1])
        assert early.stopped == bool(above.any())
        ran = np.isfinite(early.error_max)
        assert np.array_equal(early.error_max[ran], e[ran]) and np.array_equal(early.input_max[ran],
                                                                             full.input_max[ran])
        if early.stopped:       # it stopped at the first entry above the bound, sequence by sequence
            first = np.argwhere(above)[0]
            assert ran.sum() == first[0] * (K + 1) + first[1] + 1 or not np.isfinite(e[tuple(first)])
        else:
            assert early.error_max.tobytes() == e.tobytes()


@pytest.mark.filterwarnings("ignore:invalid value:RuntimeWarning")   # the spread of a blown-up forecast
def test_robust_choice_with_stops_is_the_choice_of_full_forecasts(setting, monkeypatch):
    problem, model = setting
    M = problem.n_agents
    pool = [("fast", ReciprocalIOCPLaw(gain=1.0))]
    pool += conservative_variants(ReciprocalIOCPLaw(gain=1.0), reach=5.0) + conservative_variants(PTypeLaw(gain=0.8))
    sigma = np.full((M, problem.horizon), 1e-3)
    robust_counts = []
    for relative in (np.full(M, 2.0), np.full(M, 0.2), np.full(M, 20.0)):   # some, most and no candidates robust
        kw = dict(relative=relative, noise_std=1e-3, tolerance=1e-3)
        fast = robust_choice(pool, problem, model, K, sigma, **kw)

        def plain(laws, problem, model, iterations, chi, sequences, seed, safeguards, sigma, factors, plant, band,
                  input_map=None, secant=None, scales=None):
            out = []
            for law in laws:     # one full forecast per law
                f = noisy_forecast(law, problem, model, iterations, chi, sequences=sequences, seed=seed,
                                   safeguards=safeguards, model_error=sigma, gain_factors=factors, input_map=input_map,
                                   secant=secant, secant_scales=scales)
                out.append((f, robust._robust(f, band)))
            return out
        with monkeypatch.context() as m:
            m.setattr(robust, "_scored", plain)
            slow = robust_choice(pool, problem, model, K, sigma, **kw)
        assert repr(fast.to_dict()) == repr(slow.to_dict())      # repr: NaN figures compare equal
        robust_counts.append(sum(ok for *_, ok in fast.scored))
        for (_, _, f, _), (_, _, g, _) in zip(fast.scored, slow.scored):
            assert f.error_max.tobytes() == g.error_max.tobytes() and f.input_max.tobytes() == g.input_max.tobytes()
    assert 0 in robust_counts and any(0 < c < len(pool) for c in robust_counts)


def test_with_a_measured_secant_the_drawn_plants_are_the_model_plus_multiples_of_it(setting):
    """The product form inside robust_choice against dense plants Ĝ + c E run one by one (a second path)."""
    from masilc.identification.secant import CausalSecant
    from masilc.tuning.robust import SECANT_SCALES

    problem, model = setting
    M, N = problem.n_agents, problem.horizon
    rng = np.random.default_rng(8)
    G = np.asarray(model.lifted)
    du = rng.normal(size=(M, N))
    secant = CausalSecant(residual=0.8 * np.einsum("jts,js->jt", G, du), step=du)   # 1.8 x the model along du
    pool = [("paper", ReciprocalIOCPLaw(gain=1.0)), ("p-type", PTypeLaw(gain=0.3))]
    sigma = np.zeros((M, N))
    choice = robust_choice(pool, problem, model, K, sigma, relative=np.full(M, 0.8), tolerance=1e-3, secant=secant)
    E = secant.matrices()
    for (_, law, f, _) in choice.scored:
        e = np.asarray(f.error_max)
        for i, c in enumerate(SECANT_SCALES):
            dense = noisy_forecast(law, problem, model, K, 0.0, sequences=1, plant=G + c * E).error_max[0]
            ran = np.isfinite(e[i])
            np.testing.assert_allclose(e[i][ran], dense[ran], rtol=1e-9)
