"""report.html opened in a real browser: headless Chromium driven by playwright.

Checks what a reader sees: no console or page errors, every plotly figure
drawn (an SVG with plotted paths, or a canvas), the claims table showing the
measured values of report.json, working offline (every request other than
the file itself is refused), and a screenshot saved beside the report.

Chromium comes from the system (Debian's ``chromium`` package); no browser
is downloaded.  Outside CI the test skips when it is missing; with
``CI=true`` it fails instead, so CI cannot pass without running it.
"""

from __future__ import annotations

import html
from pathlib import Path

import numpy as np
import pytest

import masilc

FIGURES_DRAWN = """() => {
  const divs = Array.from(document.querySelectorAll('.js-plotly-plot'));
  return divs.map(d => {
    const paths = Array.from(d.querySelectorAll('svg.main-svg path'))
      .filter(p => (p.getAttribute('d') || '').length > 10).length;
    const canvases = d.querySelectorAll('canvas').length;
    const box = d.getBoundingClientRect();
    return {id: d.id, paths: paths, canvases: canvases, width: box.width, height: box.height};
  });
}"""


def open_report(browser, path: Path):
    """Load ``path`` offline; return (page, console errors, figures found, blocked requests)."""
    context = browser.new_context(viewport={"width": 1200, "height": 900}, offline=True)
    page = context.new_page()
    errors, blocked = [], []
    page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
    page.on("pageerror", lambda exc: errors.append(str(exc)))
    url = path.resolve().as_uri()

    def route(r):
        if r.request.url == url:
            r.continue_()
        else:
            blocked.append(r.request.url)
            r.abort()

    page.route("**/*", route)
    page.goto(url, wait_until="load")
    page.wait_for_function("document.querySelectorAll('.js-plotly-plot .main-svg').length > 0", timeout=20000)
    n_figs = page.evaluate("document.querySelectorAll('div.figure').length")
    page.wait_for_function(f"document.querySelectorAll('.js-plotly-plot').length >= {n_figs}", timeout=20000)
    return page, errors, page.evaluate(FIGURES_DRAWN), blocked


def test_reproduce_report_renders_in_chromium(browser, reproduced):
    out, report = reproduced
    path = out / "report.html"
    assert path.exists()
    text = path.read_text()
    assert text.count("<script>") >= 1 and text.count("plotly.js v") <= 2   # the library inlined once
    page, errors, figs, blocked = open_report(browser, path)
    assert errors == []
    assert blocked == []                                   # nothing but the file itself was requested
    # Every figure of the page drew: the paper's Figures 2-10, one per "beyond the paper" comparison,
    # and three per example's run in detail (e(t), u(t), convergence figures).
    n_divs = page.evaluate("document.querySelectorAll('div.figure').length")
    beyond = [n for n in report["numbers"].get("beyond_the_paper", {}) if (out / f"beyond_{n}" / "comparison.json").exists()]
    assert n_divs == len(figs) == 9 + len(beyond) + 3 * 3
    for f in figs:
        assert f["paths"] > 0 or f["canvases"] > 0, f
        assert f["width"] > 100 and f["height"] > 100, f
    # The claims table shows the measured value of every claim in report.json.
    cells = page.eval_on_selector_all("table.claims tbody tr", "rows => rows.map(r => Array.from(r.cells).map(c => c.innerText))")
    assert len(cells) == len(report["claims"])
    for row, claim in zip(cells, report["claims"]):
        assert row[0] == claim["claim"]
        assert row[2] == claim["measured"]
        assert row[3] == claim["verdict"]
    page.set_viewport_size({"width": 390, "height": 844})     # a phone: nothing scrolls sideways
    page.wait_for_timeout(500)
    assert page.evaluate("document.documentElement.scrollWidth") <= 390
    page.set_viewport_size({"width": 1200, "height": 900})
    shot = out / "report_screenshot.png"
    page.screenshot(path=str(shot), full_page=False)
    assert shot.read_bytes()[:4] == b"\x89PNG"
    page.context.close()


def test_run_report_slider_changes_iteration(browser, tmp_path):
    """masilc run's report: the outputs slider shows the chosen iteration."""
    from masilc.cli import main

    out = tmp_path / "run"
    assert main(["run", "example1", "--out", str(out), "--iterations", "6"]) == 0
    page, errors, figs, _ = open_report(browser, out / "report.html")
    assert errors == [] and len(figs) == 5      # error per iteration, e(t), u(t), outputs, convergence figures
    assert all(f["paths"] > 0 for f in figs)
    title = lambda: page.evaluate("() => { const d = document.querySelectorAll('.js-plotly-plot')[3];"  # noqa: E731
                                  " return d.layout.title.text; }")
    assert title().endswith("iteration 6")
    # Move the slider to iteration 2 through plotly's own API, with the step's own arguments, as a click does.
    page.evaluate("() => { const d = document.querySelectorAll('.js-plotly-plot')[3];"
                  " const s = d.layout.sliders[0].steps[2]; return Plotly[s.method](d, ...s.args); }")
    page.wait_for_function("() => document.querySelectorAll('.js-plotly-plot')[3].layout.title.text"
                           ".endsWith('iteration 2')", timeout=10000)
    shown = page.evaluate("() => document.querySelectorAll('.js-plotly-plot')[3]._fullData"
                          ".map(t => [t.name, Array.from(t.y)])")  # the values plotly decoded and drew
    assert [name for name, _ in shown] == ["leader y<sub>d</sub>"] + [f"Agent {j}" for j in range(1, 5)]
    hist = masilc.History.load(out / "history.npz")
    for j in range(4):     # the plotted values are the outputs of iteration 2 (float32 in the page)
        np.testing.assert_allclose(shown[1 + j][1], hist.outputs[2, j], rtol=1e-6)
    assert html.escape("example1") in page.content()
    page.set_viewport_size({"width": 390, "height": 844})     # a phone: nothing scrolls sideways
    page.wait_for_timeout(500)
    assert page.evaluate("document.documentElement.scrollWidth") <= 390
    page.context.close()


def test_compare_report_renders(browser, tmp_path):
    """masilc compare's report: the table shows comparison.json's numbers, the cost curves draw."""
    import json

    from masilc.cli import main

    out = tmp_path / "cmp"
    assert main(["compare", "example1", "--laws", "paper,paper:gain=0.5", "--iterations", "4", "--out", str(out)]) == 0
    result = json.loads((out / "comparison.json").read_text())
    page, errors, figs, blocked = open_report(browser, out / "report.html")
    assert errors == [] and blocked == [] and len(figs) == 1 and figs[0]["paths"] > 0
    rows = page.eval_on_selector_all("table.data tbody tr", "rows => rows.map(r => Array.from(r.cells).map(c => c.innerText))")
    assert [r[0] for r in rows] == [r["law"] for r in result["laws"]]
    header = page.eval_on_selector_all("table.data thead th", "hs => hs.map(h => h.innerText)")
    col = header.index("max|e| at K, true")
    for row, law in zip(rows, result["laws"]):
        assert float(row[col]) == pytest.approx(law["error_max_final_true"], rel=1e-5)
        assert int(row[header.index("ident. trials")]) == law["identification_trials"]
    traces = page.evaluate("() => document.querySelector('.js-plotly-plot')._fullData.map(t => [t.name, t.x.length])")
    assert traces[:-1] == [[r["law"], len(r["curve"]["trials"])] for r in result["laws"]]
    assert traces[-1][0] == f"tolerance {result['tolerance']:g}"      # the tolerance line
    page.context.close()
