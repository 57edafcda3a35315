"""
A hardware campaign, one trial at a time, interrupted and resumed
=================================================================

On hardware a run is a loop: ask masilc for the next input, send it to the
agents, measure, hand the measurement back.  A :class:`masilc.Campaign`
plans the identification trials, learns from each measurement and
checkpoints it, so a crash costs nothing: :meth:`masilc.Campaign.resume`
carries on with the numbers an uninterrupted run would give.

The rig here is a stand-in written as a driver for a test bench would be:
three heated plates, each a heater element and a plate integrated at ten
sub-steps per sample, a thermocouple read with noise and 0.01 K
quantisation.  masilc does not know its equations; it only sees the
measured temperatures.
"""

import tempfile
import warnings
from pathlib import Path

import numpy as np

import masilc


class HeaterRig:
    """Three heated plates; ``trial(u)`` applies heater powers u (3, N), one per second, and returns
    the measured temperature rises (3, N) at t = 1..N."""

    def __init__(self, seed=0):
        self.C_heater = np.array([2.0, 2.5, 1.8])       # J/K
        self.C_plate = np.array([20.0, 24.0, 18.0])
        self.R_contact = np.array([0.5, 0.4, 0.6])      # K/W, heater to plate
        self.R_ambient = np.array([8.0, 7.0, 9.0])      # K/W, plate to room
        self.rng = np.random.default_rng(seed)
        self.trials = 0
        self.log = []                                     # (u, noise-free rise) of every trial

    def trial(self, u):
        u = np.asarray(u, dtype=float)
        heater = np.zeros(3)
        plate = np.zeros(3)                               # every trial starts at room temperature
        rise = np.empty_like(u)
        h = 0.1                                           # 10 sub-steps of 0.1 s per sample
        for t in range(u.shape[1]):
            for _ in range(10):
                flow = (heater - plate) / self.R_contact
                heater = heater + h * (u[:, t] - flow) / self.C_heater
                plate = plate + h * (flow - plate / self.R_ambient) / self.C_plate
            rise[:, t] = plate
        self.trials += 1
        self.log.append((u.copy(), rise.copy()))
        measured = rise + self.rng.normal(0.0, 0.02, rise.shape)
        return np.round(measured, 2)                      # the thermocouple reads 0.01 K steps


rig = HeaterRig()

# %%
# The task: the three plates follow a 2 K heating profile over 60 s.  Plate 1
# sees the profile; plate 2 receives plate 1's temperature, plate 3 plate 2's.

N = 60
t = np.arange(1, N + 1)
reference = 2.0 * np.clip((t - 5) / 25, 0, 1) - 0.8 * np.clip((t - 40) / 15, 0, 1)
topology = masilc.Topology.from_adjacency([[0, 0, 0], [0.6, 0, 0], [0, 0.6, 0]], pinning=[0.6, 0, 0])
problem = masilc.ILCProblem(reference, topology, u0=0.0)
folder = Path(tempfile.mkdtemp()) / "bench-campaign"
camp = masilc.Campaign(problem, checkpoint=folder, law=masilc.make_law("norm-optimal", weight=0.01),
                       identification=masilc.IdentificationSpec(delta=20.0, repeats=3),
                       options=masilc.RunOptions(iterations=25))
print(f"identification: {camp.pending_inputs().shape[0]} trials planned (Q (N + 1) = 3 x 61)")

# %%
# The loop a bench script runs.  Here it "crashes" after 100 trials.

while not camp.done and camp.trials < 100:
    u = camp.next_input()          # (M, N): what to send
    y = rig.trial(u)               # send it, wait for the trial, read the sensors
    camp.record(y)                 # checkpointed before it returns
camp.close()
print(f"stopped after {camp.trials} trials, phase: {camp.phase}")

# %%
# Later, perhaps in another process: resume from the folder alone and drive
# the rest through a :class:`masilc.TrialFunctionPlant`, which also bounds
# how long one trial may take and retries a failed one.

with warnings.catch_warnings():
    warnings.simplefilter("ignore", masilc.ConvergenceWarning)
    camp = masilc.Campaign.resume(folder)
    camp.drive(masilc.TrialFunctionPlant(rig.trial, n_agents=3, horizon=N, timeout=30.0), retries=1)
history = camp.history()
print(history)
print(f"the rig ran {rig.trials} trials; the campaign counted {camp.trials}")

# %%
# The measured error, and the true one: a stand-in knows its noise-free
# response to each input it was sent (real hardware does not); iteration k
# is the trial that applied ``history.inputs[k]``.

true = []
for u in history.inputs:
    sent = [rise for applied, rise in rig.log if np.array_equal(applied, u)]
    true.append(np.abs(reference - sent[-1]).max())
fig = history.plot("error")
ax = fig.axes[0]
ax.plot(np.arange(len(true)), true, "k:", lw=2, label="noise-free, worst plate")
legend = ax.legend()
print(f"final max |e|: measured {history.error_max[-1].max():.3f} K, noise-free {true[-1]:.3f} K")

# %%
fig_outputs = history.plot("outputs", iterations=[0, history.iterations])
