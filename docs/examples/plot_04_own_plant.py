"""
Your own plant: six DC motors from python-control models
========================================================

Six DC motors, speed against voltage, each a first-order python-control
transfer function K/(τs + 1) with its own gain and time constant,
discretised by zero-order hold at 0.05 s; the speeds are measured with
noise.  The motors pass their speed along a ring (with weights 0.5 and
0.3); motors 1 and 4 see the leader.  masilc never reads the models to
learn: it identifies the motors from trials.
"""

import warnings

import control
import numpy as np

import masilc

N, dt = 50, 0.05
motors = [masilc.LTVAgent.from_statespace(control.tf([K], [tau, 1]), dt=dt)
          for K, tau in [(2.0, 0.30), (1.6, 0.25), (2.4, 0.35), (1.8, 0.28), (2.2, 0.32), (1.5, 0.22)]]
plant = masilc.MultiAgentSystem(motors, horizon=N, noise=masilc.GaussianNoise(1e-3), rng=7)
plant

# %%
# The graph and the task: a speed step to 1, then down to 0.5.

M = len(motors)
adjacency = np.zeros((M, M))
for j in range(1, M):
    adjacency[j, j - 1] = 0.5          # motor j+1 receives motor j
adjacency[0, M - 1] = 0.3              # and motor 1 receives motor 6
topology = masilc.Topology.from_adjacency(adjacency, pinning=[0.5, 0, 0, 0.5, 0, 0])
t = np.arange(1, N + 1)
reference = np.where(t < N / 2, 1.0, 0.5) * (1 - np.exp(-t * dt / 0.2))
problem = masilc.ILCProblem(reference, topology, u0=0.0)
print(f"rho = ||I - P||_2 = {topology.rho:.3f}")

# %%
# Identify the motors (N + 1 = 51 trials) and ask, before any learning
# trial, what the paper's law would do.  It converges (ρ(T) < 1), but
# ‖T‖₂ is well above 1: the error would first grow by orders of magnitude.

ident = masilc.identify(plant, problem, delta=0.5)
with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always", masilc.ConvergenceWarning)
    paper = masilc.analyze(topology, ident.lifted, 1.0 / ident.iocp)
print(paper)
for w in caught:
    print("warning:", w.message)

# %%
# The norm-optimal law uses the whole identified lifted matrix Ĝ_j rather
# than its diagonal, and its ‖T‖₂ on the identified data is below 1: the
# error falls at every iteration.  Learn with it, reusing the
# identification (iteration 0 then costs one trial of its own).

law = masilc.make_law("norm-optimal", weight=0.01)
history = masilc.run(plant, problem, law=law, identification=ident, options=masilc.RunOptions(iterations=30))
print(history)
print(history.analysis)
fig_error = history.plot("error")

# %%
fig_outputs = history.plot("outputs", iterations=[0, 30])
