"""The design memo returns what was computed from operands of the same bytes, and a choice made with it is the
choice made without it: re-choices on a re-centred model, as auto makes them, report the same to the last digit."""

import numpy as np
import pytest

from masilc import ILCProblem, identify
from masilc.scenario import builtin_scenario_path, load_scenario
from masilc.tuning import design_memo
from masilc.tuning.auto_law import RecentredModel
from masilc.tuning.design_memo import digest, forget, remembered
from masilc.tuning.recommendation import recommend

#: the families whose design the memo serves: linear laws' K_j, the heavy-ball and the polynomial rates
FAMILIES = ("paper", "gradient", "norm-optimal", "momentum", "polynomial")


def test_the_same_bytes_give_the_same_object_and_other_bytes_a_new_computation():
    forget()
    calls = []
    a = np.arange(12.0).reshape(3, 4)
    first = remembered(("x", digest(a)), lambda: calls.append(1) or a.sum(axis=0))
    again = remembered(("x", digest(a.copy())), lambda: calls.append(1) or a.sum(axis=0))
    assert again is first and len(calls) == 1
    b = a.copy()
    b[0, 0] = np.nextafter(b[0, 0], 1.0)                     # one ulp of one entry: another key
    remembered(("x", digest(b)), lambda: calls.append(1) or b.sum(axis=0))
    assert len(calls) == 2
    assert digest(a) != digest(a.reshape(4, 3)) != digest(a.astype(np.float32))


def test_the_memo_holds_at_most_its_bytes(monkeypatch):
    forget()
    monkeypatch.setattr(design_memo, "MEMO_BYTES", 3 * 800)
    for i in range(5):
        remembered(("y", i), lambda: np.zeros(100))          # 800 bytes each
    calls = []
    remembered(("y", 4), lambda: calls.append(1) or np.zeros(100))
    remembered(("y", 0), lambda: calls.append(1) or np.zeros(100))
    assert calls == [1]                                      # the newest kept, the oldest dropped
    forget()


@pytest.mark.filterwarnings("ignore::RuntimeWarning")
def test_re_choices_with_the_memo_are_the_choices_without_it():
    sc = load_scenario(builtin_scenario_path("example1"))
    problem, model = sc.problem(), identify(sc.plant(), sc.u0)
    M, N = problem.n_agents, problem.horizon
    rng = np.random.default_rng(5)
    made = []
    for trial in range(2):      # two re-centred models: another base output and input, the same Ĝ and graph
        y = np.asarray(model.base_outputs, dtype=float).mean(axis=0) + 0.05 * rng.standard_normal((M, N))
        here = RecentredModel(iocp=np.asarray(model.iocp), lifted=np.asarray(model.lifted), base_outputs=y[None],
                              base_estimate=y, delta=np.asarray(model.delta), repeats=1, noise_std=None)
        moved = ILCProblem(problem.reference, problem.topology, np.asarray(problem.u0) + 0.01 * trial)
        made.append((moved, here))

    def record(rec):   # what the choice decided and says, and every candidate's forecast
        return repr((rec.choice.to_dict(), rec.reason, rec.notes,
                     [(c.law.to_dict(), c.safe, c.trials, c.forecast.error_max.tobytes(), c.forecast.input_max.tobytes())
                      for f in rec.families for c in f.candidates]))

    forget()
    warm = [record(recommend(p, m, iterations=15, tolerance=1e-3, families=FAMILIES)) for p, m in made]
    cold = []
    for p, m in made:
        forget()
        cold.append(record(recommend(p, m, iterations=15, tolerance=1e-3, families=FAMILIES)))
    assert warm == cold
