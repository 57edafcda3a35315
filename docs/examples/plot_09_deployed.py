"""
A deployed run: one process per agent, over Zenoh
=================================================

``masilc deploy`` starts every agent of a scenario as its own process on
this machine; each holds only its own plant, identification and law
state, and exchanges its outputs with its neighbours over Eclipse Zenoh
(the ``deploy`` extra).  On separate computers each agent is started with
``masilc agent`` (see :doc:`../deploy`).  Here Example 1 runs deployed for
15 iterations and its merged history is set beside the centralised run of
the same scenario: with no message lost, the numbers are the same.
"""

import tempfile
import warnings
from pathlib import Path

import numpy as np

from masilc.deploy.launch import deploy
from masilc.deploy.merge import deploy_facts, merge_history, read_agent
from masilc.experiment import experiment
from masilc.scenario import builtin_scenario_path, load_scenario

path = builtin_scenario_path("example1")
work = Path(tempfile.mkdtemp()) / "agents"
exp, folders, restarts = deploy(path, work, iterations=15, timeout=120.0)
agents = [read_agent(folder) for folder in folders]
with warnings.catch_warnings():
    warnings.simplefilter("ignore")
    deployed, check = merge_history(exp, agents)
facts = deploy_facts(agents, check)
print(deployed)
print(f"{len(folders)} processes; messages sent {facts['messages_sent']}, received {facts['messages_received']}")

# %%
# The centralised run of the same scenario and seed.  (It is unsupervised
# here, as the deployed agents learn unsupervised.)

with warnings.catch_warnings():
    warnings.simplefilter("ignore")
    central = experiment(load_scenario(path), iterations=15, supervision=False).run()
difference = np.abs(deployed.inputs - central.inputs).max()
print(f"largest difference of the inputs, deployed against centralised: {difference:.3g}")

# %%
fig = deployed.plot("error")
