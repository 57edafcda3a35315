"""report.html pieces without a browser: escaping, data, spread for large groups, comparisons."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

pytest.importorskip("plotly")

import masilc  # noqa: E402
from masilc import report_html as rh  # noqa: E402
from masilc.errors import MasilcError  # noqa: E402


@pytest.fixture(scope="module")
def runs():
    agents = [masilc.LTVAgent(A=[[0.3, 0.1], [0.0, 0.2]], b=[0.0, 1.0], c=[1.0, 1.0 + 0.01 * j]) for j in range(12)]
    adj = np.zeros((12, 12))
    adj[np.arange(1, 12), np.arange(11)] = 0.8          # a chain: agent j receives agent j-1
    topo = masilc.Topology.from_adjacency(adj, pinning=[0.8] + [0.0] * 11)
    t = np.arange(1, 21)
    problem = masilc.ILCProblem(reference=np.sin(np.pi * t / 10), topology=topo, u0=0.0)
    plant = masilc.MultiAgentSystem(agents, horizon=20, noise=masilc.GaussianNoise(1e-3), rng=2)
    with pytest.warns(masilc.ConvergenceWarning):
        return {Q: masilc.run(plant, problem, identification=masilc.IdentificationSpec(delta=1.0, repeats=Q),
                              options=masilc.RunOptions(iterations=6)) for Q in (1, 3)}


def figure_json(part: rh.Part) -> dict:
    """The data and layout a figure part hands to Plotly.newPlot (its JSON block)."""
    m = re.search(r'<script type="application/json" data-figure="[^"]+">(.*?)</script>', part.html, re.S)
    assert m, part.html[:500]
    return json.loads(m.group(1))


def n_figures(text: str) -> int:
    return len(re.findall(r'<script type="application/json" data-figure=', text))


def decode(arr) -> np.ndarray:
    import base64

    if isinstance(arr, dict):
        return np.frombuffer(base64.b64decode(arr["bdata"]), dtype=np.dtype(arr["dtype"]))
    return np.asarray(arr, dtype=float)


def test_large_group_shows_the_spread(runs):
    h = runs[1]
    fig = figure_json(rh.figure(rh.error_figure(h)))
    names = [tr.get("name") for tr in fig["data"]]
    assert len(fig["data"]) < 8                      # not one trace per agent
    assert any("min-max over 12 agents" in (n or "") for n in names)
    worst_trace = next(tr for tr in fig["data"] if (tr.get("name") or "").startswith("measured: worst"))
    worst = int(np.argmax(np.abs(h.error_max).max(axis=0)))
    assert worst_trace["name"].endswith(f"Agent {worst + 1}")
    np.testing.assert_allclose(decode(worst_trace["y"]), h.error_max[:, worst], rtol=1e-6)
    median = next(tr for tr in fig["data"] if (tr.get("name") or "") == "measured: median")
    np.testing.assert_allclose(decode(median["y"]), np.median(h.error_max, axis=1), rtol=1e-6)
    assert fig["layout"]["yaxis"]["type"] == "log"


def test_outputs_slider_offers_every_iteration_and_draws_the_last(runs):
    h = runs[1]
    f = rh.outputs_figure(h)
    assert [fr.name for fr in f.frames] == [str(k) for k in range(7)]
    assert [s["label"] for s in f.layout.sliders[0].steps] == [str(k) for k in range(7)]
    # Drawn at load: y_d and the spread at the last iteration.
    np.testing.assert_allclose(np.asarray(f.data[0].y, float), h.reference, rtol=1e-6)
    band_hi = np.asarray(f.data[1].y, float)
    np.testing.assert_allclose(band_hi, h.outputs[-1].max(axis=0), rtol=1e-6)
    hi_at_2 = np.asarray(f.frames[2].data[0].y, float)
    np.testing.assert_allclose(hi_at_2, h.outputs[2].max(axis=0), rtol=1e-6)


def test_many_iterations_are_thinned_with_first_and_last():
    from masilc.reports.figures import chosen_iterations

    ks = chosen_iterations(1000)
    assert len(ks) == rh.MAX_OUTPUT_ITERATIONS and ks[0] == 0 and ks[-1] == 1000


def test_text_is_escaped():
    page = rh.render_report("<b>t</b>", [rh.table([{"a": "<script>x</script>"}]),
                                         rh.claims_table([{"claim": "&", "paper": "<", "measured": ">",
                                                           "verdict": "agrees"}])], include_plotlyjs=False)
    assert "<script>x" not in page and "&lt;script&gt;x&lt;/script&gt;" in page
    assert "<td>&amp;</td><td>&lt;</td>" in page and "<title>&lt;b&gt;t&lt;/b&gt;</title>" in page
    assert "default-src 'none'" in __import__("html").unescape(page)   # the policy, as the browser reads it


def test_comparison_report(runs, tmp_path):
    hs = {f"Q = {Q}": h for Q, h in runs.items()}
    rows = [{"run": k, "identification trials": h.identification_trials,
             "final max |e|": float(h.error_max[-1].max()), "extra": [1, 2]} for k, h in hs.items()]
    path = rh.write_comparison_report(tmp_path / "report.html", "Q study", rows, hs)
    text = path.read_text()
    assert n_figures(text) == 2 and text.count("<script>") >= 1
    assert "<th>extra</th>" not in text                           # only scalar columns by default
    assert f"<td>{runs[3].identification_trials}</td>" in text
    f = rh.comparison_figure(hs, against="trials")
    np.testing.assert_array_equal(np.asarray(f.data[1].x), runs[3].identification_trials + np.arange(7))
    with pytest.raises(MasilcError, match="against"):
        rh.comparison_figure(hs, against="time")


def test_markdown_tables_become_html_tables():
    md = "# T\n\n| a | b |\n|---|---|\n| 1 | 2 |\n\nText `code` **bold**.\n\n## S\n\n| x \\| y | z |\n|---|---|\n| <i> | 3 |\n"
    parts = rh.markdown_parts(md)                      # the first table is skipped (drawn from data)
    html = "".join(p.html for p in parts)
    assert "<td>1</td>" not in html
    assert "<th>x | y</th><th>z</th>" in html and "<td>&lt;i&gt;</td><td>3</td>" in html
    assert "<p>Text <code>code</code> bold.</p>" in html and '<h2 id="s-s">S</h2>' in html
    html_all = "".join(p.html for p in rh.markdown_parts(md, skip_tables=0))
    assert "<td>1</td><td>2</td>" in html_all


def test_robustness_report(tmp_path):
    """The table and one pair of figures per swept fault, from robustness.json-shaped data."""
    rows = [{"fault": f, "level": lv, "law": law, "error_max_final_true": 0.01 * (1 + lv) * (2 if law == "b" else 1),
             "error_floor_true": 0.01, "trials_to_tolerance": None if lv > 0.2 else 90 + int(100 * lv),
             "identification_trials": 81, "iterations": 10, "stop_reason": "completed"}
            for f, levels in (("packet_loss", (0.0, 0.1, 0.3)), ("initial_shift", (0.0, 0.05)))
            for lv in levels for law in ("a", "b")]
    result = {"scenario": "s", "seed": 1, "iterations": 10, "tolerance": 0.001, "laws": ["a", "b"],
              "sweeps": {"packet_loss": [0.0, 0.1, 0.3], "initial_shift": [0.0, 0.05]}, "rows": rows}
    text = rh.write_robustness_report(tmp_path / "report.html", result).read_text()
    assert n_figures(text) == 4
    assert text.count("<td>never</td>") == sum(r["trials_to_tolerance"] is None for r in rows)
    f = rh.curves_figure({"a": ([0.0, 0.1, 0.3], [1.0, np.nan, 3.0])}, title="t", x_title="x", y_title="y", log=False)
    assert np.isnan(np.asarray(f.data[0].y, float)[1])


def test_robustness_command_writes_the_report(tmp_path):
    from masilc.cli import main

    out = tmp_path / "rob"
    assert main(["robustness", "example1", "--laws", "paper", "--faults", "packet_loss=0:0.2",
                 "--iterations", "3", "--out", str(out)]) == 0
    result = json.loads((out / "robustness.json").read_text())
    text = (out / "report.html").read_text()
    assert n_figures(text) == 2 * len(result["sweeps"]) - sum(  # no trials panel where no run reached the tolerance
        all(r["trials_to_tolerance"] is None for r in result["rows"] if r["fault"] == f) for f in result["sweeps"])
    for r in result["rows"]:
        assert f"<td>{r['error_max_final_true']:.6g}</td>" in text


def test_run_page_leads_with_the_verdict(runs, tmp_path):
    """The verdict box comes first and states what the history says: final errors, trials, law, reasons."""
    import html as html_mod

    from masilc.results import summarize

    h = runs[3]
    s = summarize(h, name="grp")
    s["metadata"] = dict(s["metadata"], law_choice={"law": {"kind": "paper", "gain": 0.5}, "reason": "because R",
                                                   "notes": ["note N", "k = 1: D"], "decisions": ["k = 1: D"],
                                                   "first": {"law": {"kind": "paper"}, "reason": "first R"},
                                                   "model_error": {"relative": 0.25, "large": True, "validated_at": 1}},
                         supervision={"enabled": True, "rejected_trials": 1, "law_now": "gradient",
                                      "decisions": [{"k": 3, "action": "take back", "text": "trial 3 was worse"}]},
                         deploy={"messages_sent": 120, "messages_received": 118, "ignored": {"stale": 2},
                                 "agents": [{"agent": 1, "plant_trials": 9, "messages": {"sent": 10, "received": 9}}]})
    text = rh.write_run_report(h, tmp_path / "r.html", name="grp", summary=s).read_text()
    body = text[text.index("<main>"):]
    assert body.index('id="verdict"') < body.index('class="figure"') < body.index('class="settings"')
    verdict = html_mod.unescape(re.sub(r"<[^>]+>", "|", body[:body.index("</section>")]))
    true_final = float(h.true_error_max[-1].max())
    measured_final = float(h.error_max[-1].max())
    assert f"{true_final:.4g}" in verdict and f"{measured_final:.4g}" in verdict
    total = h.identification_trials + h.learning_trials
    assert f"{total:,} = {h.identification_trials:,} identification + {h.learning_trials:,} learning" in verdict
    assert "paper (gain = 0.5)" in verdict and "because R" in verdict and "law choice: note N" in verdict
    assert verdict.count("law choice: k = 1: D") == 1 and "paper: first R" in verdict
    assert "relative 0.25 (large); validated at iteration 1" in verdict
    assert "iteration 3: trial 3 was worse" in verdict and "1 trials rejected; running at the end: gradient" in verdict
    assert "messages sent 120, received 118; ignored stale 2; 1 agent processes" in verdict
    # Settings: each once, no empty metadata rows, no Python reprs.
    settings = re.findall(r"<tr><td>([^<]*)</td><td>([^<]*)</td></tr>", text[text.index('class="settings"'):])
    names = [n for n, _ in settings]
    assert len(names) == len(set(names)) and all(v.strip() for _, v in settings)
    assert not any("{" in v or "[" in v for _, v in settings)
    assert n_figures(text) == 5


def test_reproduce_page_has_every_figure_of_the_paper_and_a_working_contents(runs, tmp_path):
    """Figures 2-10 each under its heading (4, 5 and 8 from report.json's numbers); every contents link lands."""
    by_delta = {f"{d:g}": {"error": [0.1 / d, -0.05 / d], "variance": [2e-4 / d**2, 1.8e-4 / d**2],
                           "theory_variance": 2e-4 / d**2} for d in (5.0, 10.0, 20.0)}
    report = {"claims": [{"claim": "c", "paper": "p", "measured": "m", "verdict": "agrees"}],
              "numbers": {"example2": {"by_delta": by_delta}, "example3": {"by_delta": by_delta}}}
    hs = {"example1": runs[1], "example2": runs[3], "example3": runs[1]}
    text = rh.write_reproduce_report(tmp_path / "report.html", report, "# t\n\n## Notes\n\n- n\n", hs).read_text()
    for n in range(2, 11):
        assert re.search(rf'<h3 id="[^"]+">Figure {n}: ', text), n
    ids = set(re.findall(r' id="([^"]+)"', text))
    links = re.findall(r'<a href="#([^"]+)">', text)
    assert links and set(links) <= ids
    assert n_figures(text) == 9 + 3 * len(hs)       # the runs in detail: e(t), u(t), convergence figures
