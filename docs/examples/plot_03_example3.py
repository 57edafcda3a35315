"""
Example 3 of the paper: yaw of four UAVs
========================================

The yaw dynamics of a Parrot AR drone (eq. 5.9), discretised by
zero-order hold at 0.05 s (eq. 5.10), with measurement noise N(0, 0.02²).
Here the paper's ρ misleads: ‖I − P‖₂ < 1 holds, but ‖T‖₂ is far above 1,
so the error grows for many iterations before it falls.  masilc says so
before the first learning trial.
"""

import warnings

import masilc
from masilc.experiment import paper_experiment
from masilc.scenario import builtin_scenario_path, load_scenario

scenario = load_scenario(builtin_scenario_path("example3"))
with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always", masilc.ConvergenceWarning)
    history = paper_experiment(scenario).run()
for w in caught:
    print("warning:", w.message)
print(history.analysis)

# %%
# The transient: the largest input ``max |u|`` grows by orders of magnitude
# before learning settles.

import numpy as np  # noqa: E402

peak = np.abs(history.inputs).max(axis=(1, 2))
print(f"max |u| over the run: {peak.max():.3g} at iteration {int(peak.argmax())}")
fig_error = history.plot("error")
