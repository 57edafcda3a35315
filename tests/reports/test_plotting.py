"""Figures for small and large groups: every agent drawn for M <= 10, the spread over agents above."""

import numpy as np
import pytest
from PIL import Image

from masilc import GaussianNoise, ILCProblem, IdentificationSpec, LTVAgent, MultiAgentSystem, RunOptions, Topology, run
from masilc.results import write_run_outputs


@pytest.mark.parametrize("M", [3, 40])
def test_run_figures(tmp_path, M):
    adjacency = np.diag(np.full(M - 1, 0.5), -1)       # a chain: agent j receives from j-1
    topo = Topology.from_adjacency(adjacency, [0.5] + [0.0] * (M - 1))
    plant = MultiAgentSystem([LTVAgent([[0.2]], [1.0], [1.0])] * M, 12, noise=GaussianNoise(0.01), rng=0)
    hist = run(plant, ILCProblem(np.sin(np.arange(1, 13) / 2), topo, 0.0),
               identification=IdentificationSpec(repeats=2), options=RunOptions(iterations=6, analysis=False))
    summary = write_run_outputs(hist, tmp_path, name=f"chain{M}")
    for name in ("tracking_error.png", "outputs.png", "iocp.png"):
        with Image.open(tmp_path / name) as img:
            assert img.format == "PNG" and img.size[0] > 300
            pixels = np.asarray(img.convert("L"))
            assert pixels.std() > 5        # something is drawn, not a blank canvas
    assert summary["agents"] == M and len(summary["error_max"]) == 7


def test_cost_curves_have_a_log_trials_axis_with_plain_ticks():
    """comparison.png: an 8,100-trial identification and a 41-trial law both readable, ticks 100, 1,000."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    from masilc.plotting import plot_cost_curves

    curves = {"paper": (8100 + np.arange(41), np.geomspace(1.0, 1e-3, 41)),
              "p-type": (1 + np.arange(41), np.geomspace(1.0, 1e-1, 41))}
    fig = plot_cost_curves(curves, None, title="t", tolerance=1e-3)
    ax = fig.axes[0]
    assert ax.get_xscale() == "log" and ax.get_yscale() == "log"
    FigureCanvasAgg(fig).draw()
    labels = [t.get_text() for t in ax.get_xticklabels() if t.get_text()]
    assert {"10", "100", "1,000"} <= set(labels), labels        # plain integers, no 10^k and no SI prefixes
    lo, hi = ax.get_xlim()
    share = np.log(41 / 1) / np.log(hi / lo)                   # the cheap law's part of the axis width
    assert share > 0.3, share                                   # on a linear axis it would be 41 / 8141 = 0.5 %
