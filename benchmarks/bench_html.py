"""Size and render time of the report.html of ``masilc reproduce`` (and of a large-group run) in Chromium.

Run by hand, in an environment with masilc and its ``test`` extra and
Debian's chromium::

    python benchmarks/bench_html.py [--out DIR] [--repeat 5] [--agents 200]

It runs ``masilc reproduce --out DIR`` (unless DIR/report.html exists),
then opens the report offline in headless Chromium ``--repeat`` times (a
fresh page each time) and measures, in the page's own clock
(``performance.now()``, from the start of navigation), when every figure
has drawn: each ``div.figure`` holds a plotly plot with plotted SVG paths.
It also measures a ``masilc run`` report of a group of ``--agents`` agents
(spread over agents instead of one trace each).  Targets: reproduce's
report under 6 MB, every figure drawn in under 3 s.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

CHROMIUM = "/usr/bin/chromium"
ARGS = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run", "--disable-background-networking",
        "--disable-component-update", "--disable-sync", "--disable-dev-shm-usage"]

ALL_DRAWN = """() => {
  const figs = Array.from(document.querySelectorAll('div.figure'));
  return figs.length > 0 && figs.every(f => {
    const plot = f.querySelector('.js-plotly-plot');
    if (!plot) return false;
    return Array.from(plot.querySelectorAll('svg.main-svg path'))
      .some(p => (p.getAttribute('d') || '').length > 10);
  });
}"""


def render_times(path: Path, repeat: int) -> list[float]:
    from playwright.sync_api import sync_playwright

    times = []
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, headless=True, args=ARGS)
        for _ in range(repeat):
            context = browser.new_context(viewport={"width": 1200, "height": 900}, offline=True)
            page = context.new_page()
            errors: list[str] = []
            page.on("pageerror", lambda exc: errors.append(str(exc)))
            page.goto(path.resolve().as_uri(), wait_until="commit")
            page.wait_for_function(ALL_DRAWN, timeout=60000, polling=10)
            times.append(page.evaluate("performance.now()") / 1000.0)
            if errors:
                raise SystemExit(f"page errors: {errors}")
            context.close()
        browser.close()
    return times


def large_group_report(tmp: Path, agents: int) -> Path:
    scenario = tmp / "group.toml"
    half = agents // 2
    rows = []
    for j in range(agents):   # a chain: agent j receives agent j-1; agent 1 sees the leader
        row = [0.0] * agents
        if j > 0:
            row[j - 1] = 0.8
        rows.append(row)
    pinning = [0.8] + [0.0] * (agents - 1)
    scenario.write_text(textwrap.dedent(f"""
        name = "group of {agents}"
        horizon = 50
        iterations = 30
        [reference]
        expr = "sin(pi*t/25)"
        [topology]
        adjacency = {rows}
        pinning = {pinning}
        [[agents]]
        A = [[0.3, 0.1], [0, 0.2]]
        b = [0, 1]
        c = [1, 1]
        count = {half}
        [[agents]]
        A = [[0.3, 0.1], [0, 0.25]]
        b = [0, 1]
        c = [1, 1.2]
        count = {agents - half}
        [noise]
        kind = "gaussian"
        std = 0.001
        seed = 1
        """))
    out = tmp / "group"
    subprocess.run([sys.executable, "-m", "masilc", "run", str(scenario), "--out", str(out)], check=True,
                   capture_output=True)
    return out / "report.html"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=None, help="reproduce output folder (default: a temporary one)")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--agents", type=int, default=200)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmpdir:
        tmp = Path(tmpdir)
        out = args.out or tmp / "reproduce"
        if not (out / "report.html").exists():
            t0 = time.perf_counter()
            subprocess.run([sys.executable, "-m", "masilc", "reproduce", "--out", str(out)], check=True,
                           capture_output=True)
            print(f"masilc reproduce: {time.perf_counter() - t0:.1f} s")
        rows = [("reproduce", out / "report.html"), (f"run, {args.agents} agents", large_group_report(tmp, args.agents))]
        print(f"{'report':<22} {'size MB':>8} {'render s: min':>14} {'median':>7} {'max':>6}   targets: < 6 MB, < 3 s")
        ok = True
        for label, path in rows:
            size = path.stat().st_size / 1e6
            times = render_times(path, args.repeat)
            med = statistics.median(times)
            met = size < 6 and max(times) < 3
            ok &= met
            print(f"{label:<22} {size:8.2f} {min(times):14.2f} {med:7.2f} {max(times):6.2f}   "
                  f"{'met' if met else 'NOT met'}")
        print(f"load average while measuring: {', '.join(f'{v:.1f}' for v in os.getloadavg())} "
              f"on {os.cpu_count()} cores (render time is CPU-bound: parsing plotly.js dominates)")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
