"""
A small sweep: the learning gain on Example 1, over two noise seeds
===================================================================

``masilc sweep STUDY.toml --out DIR`` runs every point of a study (a base
scenario and a grid of overrides) on Dask and keeps a results table, one
row per point, that a second run resumes.  Here a study of four gains γ of
the paper's law (eq. 3.14) and two noise seeds on Example 1 with a little
measurement noise runs on a small in-process Dask cluster (on a real
cluster, pass its scheduler's address: ``--scheduler tcp://host:8786``).
"""

import logging
import tempfile
import warnings
from pathlib import Path

import numpy as np
from dask.distributed import LocalCluster
from matplotlib.figure import Figure

from masilc.study.spec import load_study
from masilc.study.sweep import sweep

logging.getLogger("distributed").setLevel(logging.ERROR)   # the cluster's own progress messages
warnings.filterwarnings("ignore", message="Port .* is already in use")   # its status page's port, unused here
folder = Path(tempfile.mkdtemp())
(folder / "gain.toml").write_text('''
name = "gain"
base = "example1"                 # a shipped scenario
[grid]
"law.gain" = [0.25, 0.5, 0.75, 1.0]
"noise.kind" = ["gaussian"]
"noise.std" = [0.001]
iterations = [30]
seed = [1, 2]
[figure]
y = "final_true_error_max"
x = "law.gain"
''')
study = load_study(folder / "gain.toml")
print(f"{study.name}: {study.n_points} points over {', '.join(study.keys)}")

# %%
# Run it.  Every point is a whole run (81 identification trials and 30
# learning trials here); a failed point would be a row with its error.

with LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None,
                  silence_logs=logging.ERROR) as cluster:
    result = sweep(study, folder / "out", scheduler=cluster.scheduler_address, figure=False)
print(f"{result.ran} points run, {result.failed} failed; table: {result.table.name}, {result.csv.name}")
for row in sorted(result.rows, key=lambda r: (r["law.gain"], r["seed"])):
    print(f"gain {row['law.gain']:<5} seed {row['seed']}: final max|e| measured {row['final_error_max']:.2e}, "
          f"noise-free {row['final_true_error_max']:.2e}, {row['identification_trials']} + "
          f"{row['learning_trials']} trials")

# %%
# The final error against the gain: with γ = 1 the paper's law inverts each
# agent's identified IOCP exactly and converges fastest.

gains = sorted({r["law.gain"] for r in result.rows})
fig = Figure(figsize=(6.4, 4.0))
ax = fig.subplots()
for key, style, label in [("final_error_max", "o-", "measured"), ("final_true_error_max", "s--", "noise-free")]:
    worst = [max(r[key] for r in result.rows if r["law.gain"] == g) for g in gains]
    ax.plot(gains, worst, style, label=f"{label}, worst of the seeds")
ax.set_yscale("log")
ax.set_xlabel("gain γ")
ax.set_ylabel("max |e| after 30 iterations")
ax.grid(True, which="both", alpha=0.3)
legend = ax.legend()
