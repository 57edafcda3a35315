"""Every kind of report page with hostile strings in every user field, opened in headless Chromium.

For the pages of run, compare, robustness, sweep and reproduce, built by
their page functions from small data whose user-controlled fields
(scenario name, metadata, law labels, failure reasons, grid keys and
values, claims, markdown) all hold markup that plotly or a browser would
act on, the test asserts in the browser:

- zero network requests and no Content-Security-Policy violation;
- no element masilc did not write: no ``<a>`` outside the table of
  contents, no ``<img>``, no extra ``<script>``, no element whose style
  holds ``url(``;
- no dialog;
- the hostile text is shown as text (in the page and in plotly's titles
  and legends), so it was escaped, not dropped;
- no horizontal overflow at 390 px.
"""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("plotly")
pytest.importorskip("jinja2")

import masilc  # noqa: E402
from masilc import reports  # noqa: E402


#: Markup a browser or plotly would act on: a link, a styled span that fetches, an image, a script,
#: a plotly hover template and mathtext.
HOSTILE = ('<a href="http://127.0.0.1:9/a">link</a><span style="fill:url(http://127.0.0.1:9/s#x);'
           'background:url(http://127.0.0.1:9/b)">S</span><img src="http://127.0.0.1:9/i" onerror="alert(1)">'
           '<script>alert(2)</script>%{x}$x$&amp;')
MARK = '<a href="http://127.0.0.1:9/a">link</a>'


@pytest.fixture(scope="module")
def history():
    agents = [masilc.LTVAgent(A=[[0.3, 0.1], [0.0, 0.2]], b=[0.0, 1.0], c=[1.0, 1.0 + 0.01 * j]) for j in range(3)]
    adj = np.zeros((3, 3))
    adj[[1, 2], [0, 1]] = 0.8
    topo = masilc.Topology.from_adjacency(adj, pinning=[0.8, 0.0, 0.0])
    problem = masilc.ILCProblem(reference=np.sin(np.pi * np.arange(1, 11) / 5), topology=topo, u0=0.0)
    plant = masilc.MultiAgentSystem(agents, horizon=10, noise=masilc.GaussianNoise(1e-3), rng=2)
    with pytest.warns(masilc.ConvergenceWarning):
        metadata = {"scenario": HOSTILE, "note": HOSTILE, HOSTILE: 1, "law_choice": HOSTILE,
                    "supervision": {"enabled": True, "decisions": [{"k": 2, "action": "x", "text": HOSTILE}]}}
        return masilc.run(plant, problem, options=masilc.RunOptions(iterations=4, metadata=metadata))


def _compare_result():
    curve = {"trials": [81, 82, 83], "true_error_max": [1.0, 0.1, 0.01]}
    law = {"law": HOSTILE, "identification_method": HOSTILE, "identification_trials": 81, "learning_trials": 2,
           "total_trials": 83, "trials_to_tolerance": 83, "error_max_final_true": 0.01, "error_max_final_measured": 0.02,
           "peak_ratio": 1.0, "input_max": 3.0, "monotone": True, "stop_reason": HOSTILE, "stop_detail": HOSTILE,
           "law_choice": HOSTILE, "identification_reason": HOSTILE, "curve": curve}
    return {"scenario": HOSTILE, "title": HOSTILE, "source": HOSTILE, "seed": 1, "iterations": 2, "tolerance": 0.05,
            "safeguards": {"input_limit": 5.0}, "laws": [law, {"law": HOSTILE + "2", "failed": HOSTILE}]}


def _robustness_result():
    rows = [{"fault": "packet_loss", "level": lv, "law": HOSTILE, "error_max_final_true": 0.1 + lv,
             "error_floor_true": 0.1, "trials_to_tolerance": 90 if lv == 0 else None, "identification_trials": 81,
             "iterations": 2, "stop_reason": "completed"} for lv in (0.0, 0.2)]
    rows.append({"fault": "packet_loss", "level": 0.3, "law": HOSTILE, "error_max_final_true": None,
                 "error_floor_true": None, "trials_to_tolerance": None, "identification_trials": None, "iterations": 0,
                 "stop_reason": "failed", "error": HOSTILE})
    return {"scenario": HOSTILE, "source": HOSTILE, "seed": None, "iterations": 2, "tolerance": 0.15,
            "tolerance_reason": HOSTILE, "laws": [HOSTILE], "sweeps": {"packet_loss": [0.0, 0.2, 0.3]}, "rows": rows}


def _sweep():
    key = "law." + HOSTILE
    rows = [{"point": f"p{i}", key: v, "seed": s, "status": "ok", "final_true_error_max": 0.1 * (i + 1)}
            for i, (v, s) in enumerate([(HOSTILE, 1), (HOSTILE + "b", 1), (HOSTILE, 2)])]
    rows.append({"point": "p9", key: HOSTILE + "c", "seed": 1, "status": "error", "error": HOSTILE})
    return {"name": HOSTILE, "keys": [key, "seed"], "figure_x": key, "figure_y": "final_true_error_max",
            "base": HOSTILE}, rows


@pytest.fixture(scope="module")
def pages(history, tmp_path_factory):
    root = tmp_path_factory.mktemp("hostile")
    out = {}
    out["run"] = reports.write_run_report(history, root / "run.html", name=HOSTILE)
    out["compare"] = reports.write_compare_report(root / "compare.html", _compare_result())
    out["robustness"] = reports.write_robustness_report(root / "robustness.html", _robustness_result())
    study, rows = _sweep()
    out["sweep"] = reports.write_sweep_report(root / "sweep.html", study, rows)
    claims = [{"claim": HOSTILE, "paper": HOSTILE, "measured": HOSTILE, "verdict": HOSTILE, "note": HOSTILE}]
    numbers = {"example2": {"by_delta": {"5": {"error": [0.1, -0.1, 0.05], "variance": [1e-3, 2e-3, 1e-3],
                                               "theory_variance": 1e-3}}},
               "beyond_the_paper": {"example1": _compare_result()}}
    md = f"# {HOSTILE}\n\n| a |\n|---|\n| b |\n\n## {HOSTILE}\n\n- {HOSTILE} `{HOSTILE}`\n\n| {HOSTILE} |\n|---|\n| x |\n"
    out["reproduce"] = reports.write_reproduce_report(root / "reproduce.html", {"claims": claims, "numbers": numbers},
                                                      md, {"example1": history, HOSTILE: history})
    return out


INSPECT = """() => {
  const links = Array.from(document.querySelectorAll('a')).filter(a => !a.closest('nav.toc')
      || !(a.getAttribute('href') || '').startsWith('#s-'));
  const styled = Array.from(document.querySelectorAll('*')).filter(e => (e.getAttribute('style') || '').includes('url(')
      || (e.tagName === 'SPAN' && e.hasAttribute('style')));
  const svgText = Array.from(document.querySelectorAll('.js-plotly-plot svg text')).map(t => t.textContent).join('\\n');
  return {links: links.map(a => a.outerHTML), styled: styled.map(e => e.outerHTML.slice(0, 200)),
          images: document.querySelectorAll('img, image').length,
          scripts: document.querySelectorAll('script:not([type="application/json"])').length,
          figures: document.querySelectorAll('div.figure .plot').length,
          drawn: document.querySelectorAll('.js-plotly-plot').length,
          svgText: svgText, bodyText: document.body.innerText, width: document.documentElement.scrollWidth,
          violations: window.__violations};
}"""


@pytest.mark.parametrize("kind", ["run", "compare", "robustness", "sweep", "reproduce"])
def test_hostile_strings_stay_text(browser, pages, kind):
    path = pages[kind]
    for width, height in ((390, 844),):       # a phone: the narrowest layout, and no horizontal scroll
        context = browser.new_context(viewport={"width": width, "height": height}, offline=True)
        page = context.new_page()
        requests, dialogs, errors = [], [], []
        url = path.resolve().as_uri()
        page.route("**/*", lambda r: r.continue_() if r.request.url == url else (requests.append(r.request.url),
                                                                               r.abort()))
        page.on("dialog", lambda d: (dialogs.append(d.message), d.dismiss()))
        page.on("pageerror", lambda exc: errors.append(str(exc)))
        page.add_init_script("window.__violations = []; document.addEventListener('securitypolicyviolation',"
                             " e => window.__violations.push(e.violatedDirective + ' ' + e.blockedURI));")
        page.goto(url, wait_until="load")
        page.wait_for_function("document.querySelectorAll('.js-plotly-plot').length >= "
                               "document.querySelectorAll('div.figure .plot').length", timeout=30000)
        page.mouse.move(width // 2, height // 2)     # hover a figure: hover labels are drawn
        page.wait_for_timeout(200)
        got = page.evaluate(INSPECT)
        assert requests == [] and got["violations"] == [] and dialogs == [] and errors == [], \
            (requests, got["violations"], dialogs, errors)
        assert got["links"] == [] and got["styled"] == [] and got["images"] == 0
        assert got["scripts"] == 2                          # plotly.js and the drawing script, nothing else
        assert got["figures"] == got["drawn"] > 0
        assert MARK in got["bodyText"]                      # escaped, shown as text
        assert "<span style=" in got["svgText"] and "link</a>" in got["svgText"]   # plotly shows it as text too
        assert got["width"] <= width, f"{kind}: page is {got['width']} px wide at {width} px"
        context.close()


def test_pages_sharing_one_plotly_file_work_offline(browser, history, tmp_path):
    """plotlyjs="file": two pages, one plotly.min.js beside them, drawn offline under the same policy."""
    paths = [reports.write_page(tmp_path / f"p{i}.html", f"page {i}",
                                reports.run_parts(history, name=f"run {i}"), plotlyjs="file") for i in (1, 2)]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["p1.html", "p2.html", reports.PLOTLYJS_FILE]
    assert all(p.stat().st_size < 1_000_000 for p in paths)      # the 4.8 MB library is not inlined
    lib = (tmp_path / reports.PLOTLYJS_FILE).resolve().as_uri()
    for path in paths:
        context = browser.new_context(viewport={"width": 390, "height": 844}, offline=True)
        page = context.new_page()
        url, requests = path.resolve().as_uri(), []
        page.route("**/*", lambda r: r.continue_() if r.request.url in (url, lib) else (requests.append(r.request.url),
                                                                                      r.abort()))
        page.add_init_script("window.__violations = []; document.addEventListener('securitypolicyviolation',"
                             " e => window.__violations.push(e.violatedDirective + ' ' + e.blockedURI));")
        page.goto(url, wait_until="load")
        page.wait_for_function("document.querySelectorAll('.js-plotly-plot').length >= "
                               "document.querySelectorAll('div.figure .plot').length", timeout=30000)
        got = page.evaluate(INSPECT)
        assert requests == [] and got["violations"] == [] and got["figures"] == got["drawn"] > 0
        context.close()
