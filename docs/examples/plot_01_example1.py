"""
Example 1 of the paper: four LTV agents without noise
=====================================================

Four agents of eqs. 5.1-5.4 track the leader's trajectory
y_d(t) = 1.1 sin(πt/20) + 0.25 cos(πt/20); only agents 1 and 4 see it.
The IOCPs are identified from N + 1 = 81 trials (Theorem 1), then the
paper's law (eq. 3.14) learns for 40 iterations.  These are the paper's
Figures 2 and 3.
"""

import warnings

import masilc
from masilc.experiment import paper_experiment
from masilc.scenario import builtin_scenario_path, load_scenario

scenario = load_scenario(builtin_scenario_path("example1"))
scenario

# %%
# Before any learning trial, the identified data tell how learning will
# go: the paper's ρ = ‖I − P‖₂ < 1 (Theorem 2), and the exact asymptotic
# rate ρ(T) and ‖T‖₂ (monotone decrease) of masilc's analysis.

with warnings.catch_warnings():
    warnings.simplefilter("ignore", masilc.ConvergenceWarning)   # the analysis states them
    history = paper_experiment(scenario).run()
print(history)
print(history.analysis)

# %%
# The error of every agent falls at the predicted rate (Figure 2) ...

fig_error = history.plot("error")

# %%
# ... and at iteration 40 the outputs lie on the leader's trajectory (Figure 3).

fig_outputs = history.plot("outputs", iterations=[0, 40])
