"""Objects in a notebook: short reprs, escaped HTML, figures returned, tidy tables.

Expected values are computed here from the history's own arrays (e = y_d − y
by hand, the trial count Q·(N+1) of Theorem 1), not read from the code
under test.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from matplotlib.figure import Figure

import masilc
from masilc import plotting
from masilc.errors import MasilcError
from masilc.scenario import builtin_scenario_path, load_scenario


@pytest.fixture(scope="module")
def noisy():
    """Two agents, N = 12, measurement noise: measured and noise-free errors differ."""
    agents = [masilc.LTVAgent([[0.5]], [1.0], [1.0 + 0.2 * j]) for j in range(2)]
    plant = masilc.MultiAgentSystem(agents, horizon=12, noise=masilc.GaussianNoise(0.01), rng=3)
    topo = masilc.Topology([[0.0, 0.0], [-0.5, 0.5]], pinning=[0.8, 0.0])
    t = np.arange(1, 13)
    problem = masilc.ILCProblem(np.sin(t / 3.0), topo, u0=0.0)
    history = masilc.run(plant, problem, identification=masilc.IdentificationSpec(delta=1.0, repeats=2),
                         options=masilc.RunOptions(iterations=6))
    return plant, problem, history


def test_history_repr_is_short_and_states_the_headline(noisy):
    _, _, h = noisy
    text = repr(h)
    assert len(text) < 300, len(text)
    M, N, K = 2, 12, 6
    assert f"M = {M}, N = {N}, K = {K}" in text
    assert f"{2 * (N + 1)} identification + {K} learning trials" in text     # Q·(N+1), Q = 2
    measured = np.abs(h.reference - h.outputs[-1]).max()
    true = np.abs(h.reference - h.true_outputs[-1]).max()
    assert measured != true
    assert f"final max|e| {measured:.4g} (noise-free {true:.4g})" in text


def test_html_reprs_escape_what_they_show(noisy):
    _, _, h = noisy
    marked = dataclasses.replace(h, metadata={**h.metadata, "scenario": "<script>alert(1)</script>"})
    page = marked._repr_html_()
    assert "<script>" not in page and "&lt;script&gt;alert(1)&lt;/script&gt;" in page
    assert f"{np.abs(h.reference - h.true_outputs[-1]).max():.4g}" in page

    text = builtin_scenario_path("example1").read_text().replace('name = "example1"', 'name = "<b>x</b>"')
    path = _write(text)
    sc = load_scenario(path)
    assert "<b>x</b>" not in sc._repr_html_() and "&lt;b&gt;x&lt;/b&gt;" in sc._repr_html_()
    assert repr(sc).startswith("<Scenario '<b>x</b>': M = 4, N = 80, K = 40")

    a = h.analysis
    html = a._repr_html_()
    assert f"{a.rho:.4g}" in html and "<table>" in html
    assert len(repr(a)) < 250 and f"rate {a.asymptotic_rate:.4g}" in repr(a)


def _write(text):
    import tempfile
    from pathlib import Path

    folder = Path(tempfile.mkdtemp())
    (folder / "s.toml").write_text(text)
    return folder / "s.toml"


def test_system_repr_names_sizes_and_noise(noisy):
    plant, _, _ = noisy
    text = repr(plant)
    assert text.startswith("<MultiAgentSystem: M = 2 agents (state size 1), N = 12, noise gaussian (std 0.01)")
    assert "object at 0x" not in text
    arm = masilc.NonlinearAgent(lambda t, x, u: [0.5 * x[0] + u], lambda t, x: x[0], x0=[0.0])
    mixed = masilc.MultiAgentSystem([arm, plant.agents[0]], horizon=12)
    assert repr(mixed).startswith("<MultiAgentSystem: M = 2 agents (state size 1, 1 nonlinear), N = 12, noise none")


def test_plotting_returns_a_figure_without_path_and_a_file_with_one(noisy, tmp_path):
    _, _, h = noisy
    fig = plotting.plot_tracking_error(h)
    assert isinstance(fig, Figure)
    solid = [ln for ln in fig.axes[0].get_lines() if ln.get_linestyle() == "-"]
    for j, line in enumerate(solid):             # the measured max_t |e_{j,k}(t)| of agent j, by hand
        np.testing.assert_allclose(line.get_ydata(), np.abs(h.reference - h.outputs[:, j]).max(axis=1))
    path = plotting.plot_tracking_error(h, tmp_path / "e.png")
    assert path == tmp_path / "e.png" and path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert isinstance(plotting.plot_cost_curves({"a": ([1, 2, 3], [1.0, 0.1, 0.01])}, title="t"), Figure)


def test_history_plot_kinds(noisy):
    _, _, h = noisy
    out = h.plot("outputs", iterations=[0, 6])
    assert isinstance(out, Figure) and len(out.axes) == 2
    np.testing.assert_array_equal(out.axes[1].get_lines()[1].get_ydata(), h.outputs[6, 0])
    iocp = h.plot("iocp")
    np.testing.assert_array_equal(iocp.axes[0].get_lines()[0].get_ydata(), h.identification.iocp[0])
    assert isinstance(h.plot(), Figure)
    with pytest.raises(MasilcError, match="kind must be 'error', 'outputs' or 'iocp'"):
        h.plot("bode")


def test_to_dataframe_is_tidy(noisy):
    pytest.importorskip("pandas")
    _, _, h = noisy
    df = h.to_dataframe()
    K1, M = 7, 2
    assert list(df.columns) == ["iteration", "agent", "error_max", "true_error_max"] and len(df) == K1 * M
    row = df[(df.iteration == 4) & (df.agent == 2)].iloc[0]
    assert row.error_max == pytest.approx(np.abs(h.reference - h.outputs[4, 1]).max())
    assert row.true_error_max == pytest.approx(np.abs(h.reference - h.true_outputs[4, 1]).max())


def test_to_xarray_has_named_dimensions(noisy):
    pytest.importorskip("xarray")
    _, _, h = noisy
    ds = h.to_xarray()
    assert dict(ds.sizes) == {"iteration": 7, "agent": 2, "t": 12, "k": 7}
    np.testing.assert_array_equal(ds["input"].sel(iteration=3, agent=2).values, h.inputs[3, 1])
    np.testing.assert_allclose(ds["error"].sel(iteration=5, agent=1).values, h.reference - h.outputs[5, 0])
    assert ds.attrs["identification_trials"] == 2 * 13


def test_identify_accepts_the_problem(noisy):
    plant, problem, _ = noisy
    clean = masilc.MultiAgentSystem(plant.agents, horizon=12)
    by_problem = masilc.identify(clean, problem)
    by_u0 = masilc.identify(clean, problem.u0)
    np.testing.assert_array_equal(by_problem.iocp, by_u0.iocp)
    # eq. 2.1 with x(0) = 0: g_j(t) = c_j(t+1) b_j(t) = c_j, a constant here
    np.testing.assert_allclose(by_problem.iocp, [[1.0] * 12, [1.2] * 12])
    with pytest.raises(MasilcError, match=r"u0: expected the base input .* or an ILCProblem, got a Topology"):
        masilc.identify(clean, problem.topology)
