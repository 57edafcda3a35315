"""
Nonlinear agents: Example 1 through saturating actuators
========================================================

The agents of Example 1, each driving its third state through an actuator
that saturates, 2 tanh(u/2), instead of u: the shipped scenario
``example1_saturating``, written with ``[[agents]] nonlinear`` formulas.
The method sees the plant only through trials, so it runs unchanged:
identification measures the linearisation of the trial map around the
base input, and learning corrects what the linearisation misses.
"""

import warnings

import numpy as np
from matplotlib.figure import Figure

from masilc.experiment import experiment
from masilc.scenario import builtin_scenario_path, load_scenario

saturating = load_scenario(builtin_scenario_path("example1_saturating"))
linear = load_scenario(builtin_scenario_path("example1"))
print(saturating.description)
print(saturating.plant())

# %%
# Both runs, 60 learning iterations after the 81 identification trials.

histories = {}
with warnings.catch_warnings():
    warnings.simplefilter("ignore")
    for label, scenario in [("linear actuators (Example 1)", linear), ("saturating actuators", saturating)]:
        histories[label] = experiment(scenario, iterations=60).run()
        print(label, histories[label])

# %%
# The worst agent's error at every iteration.  Near the saturation the
# linearisation identified around u0 is less exact, and learning is slower.

fig = Figure(figsize=(6.4, 4.0))
ax = fig.subplots()
for label, h in histories.items():
    ax.plot(np.arange(h.iterations + 1), h.true_error_max.max(axis=1), label=label)
ax.set_yscale("log")
ax.set_xlabel("iteration k")
ax.set_ylabel("max |e|, worst agent")
ax.grid(True, which="both", alpha=0.3)
legend = ax.legend()

# %%
fig_outputs = histories["saturating actuators"].plot("outputs", iterations=[0, 60])
