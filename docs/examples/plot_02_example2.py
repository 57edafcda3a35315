"""
Example 2 of the paper: measurement noise
=========================================

The agents of Example 1 measured with noise N(0, 0.01²).  Identification
repeats the N + 1 experiments Q = 100 times with a control deviation
δ = 10 (Theorem 3, Remark 4): 8,100 plant trials, every one counted.  The
noise-free error (dashed) shows what the measured one hides.
"""

import warnings

import numpy as np

import masilc
from masilc.experiment import paper_experiment
from masilc.scenario import builtin_scenario_path, load_scenario

scenario = load_scenario(builtin_scenario_path("example2"))
with warnings.catch_warnings():
    warnings.simplefilter("ignore", masilc.ConvergenceWarning)
    history = paper_experiment(scenario).run()
print(history)

# %%
# The identified IOCPs ĝ_j(t) with ±2 standard errors; the variance of
# one experiment's estimate tends to 2χ²/δ² (Theorem 3), so the standard
# error of the mean over Q is about √2 · 0.01 / 10 / √100.

se = history.identification.standard_error
print(f"largest standard error {se.max():.2e}, Theorem 3: {np.sqrt(2) * 0.01 / 10 / 10:.2e}")
fig_iocp = history.plot("iocp")

# %%
# Measured (solid) and noise-free (dashed) error: the measured one stops at
# the noise level, the true one goes on falling (Figure 6).

fig_error = history.plot("error")
