"""
Faults: a lossy network
=======================

Example 1 over a network that loses every link's packet (the leader's
included) with probability 0.2 at every trial; an agent whose link failed
uses the trajectory it last received on it (policy "hold").  The shipped
scenario ``example1_packet_loss`` says so in its ``[faults]`` table.
Before any trial masilc bounds the learning under the loss; the runs
compare the perfect network with the lossy one on the same plant.
"""

import warnings

import numpy as np
from matplotlib.figure import Figure

from masilc.experiment import experiment
from masilc.scenario import builtin_scenario_path, load_scenario
from masilc.scenario_faults import check_report

lossy = load_scenario(builtin_scenario_path("example1_packet_loss"))
perfect = load_scenario(builtin_scenario_path("example1"))
for line in check_report(lossy):        # what ``masilc check example1_packet_loss`` prints
    print(line)

# %%
# Both runs: 81 identification trials each, then 80 learning iterations.

histories = {}
with warnings.catch_warnings():
    warnings.simplefilter("ignore")
    for label, scenario in [("perfect network", perfect), ("20 % packet loss, hold", lossy)]:
        histories[label] = experiment(scenario, iterations=80).run()
        print(label, histories[label])

# %%
# The noise-free error of the worst agent at every iteration: the loss
# slows learning down, it does not stop it.

fig = Figure(figsize=(6.4, 4.0))
ax = fig.subplots()
for label, h in histories.items():
    ax.plot(np.arange(h.iterations + 1), h.true_error_max.max(axis=1), label=label)
ax.set_yscale("log")
ax.set_xlabel("iteration k")
ax.set_ylabel("noise-free max |e|, worst agent")
ax.grid(True, which="both", alpha=0.3)
legend = ax.legend()
