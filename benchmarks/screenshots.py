"""Screenshots of every kind of report page, in headless Chromium, at 1280x800 and 390x844.

Usage::

    python benchmarks/screenshots.py OUT [--full-reproduce]

Writes small results of ``masilc run``, ``compare``, ``robustness`` and
``sweep`` (example1, a few iterations) and a reproduce page into
``OUT/results/``, opens each ``report.html`` offline (every request other
than the page and its own plotly.js is refused and counted) and writes
``OUT/<kind>_1280x800.png`` and ``OUT/<kind>_390x844.png`` (the first
screen, what a reader sees first) and ``OUT/<kind>_390_full.png``.  For
each page it prints the page's width at 390 px (no horizontal scroll:
equal to 390), the requests refused and the console errors.

The reproduce page is made by :func:`masilc.reports.write_reproduce_report`
from small runs (Examples 1-3 with a few iterations, the paper's Figures
4, 5 and 8 from a short identification study), unless ``--full-reproduce``
runs ``masilc reproduce`` itself (several minutes).

Chromium is the system's (``/usr/bin/chromium``, or ``MASILC_CHROMIUM``);
nothing is downloaded.
"""

from __future__ import annotations

import argparse
import os
import sys
import textwrap
from pathlib import Path

CHROMIUM = os.environ.get("MASILC_CHROMIUM", "/usr/bin/chromium")
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
        "--disable-background-networking", "--disable-component-update", "--disable-sync",
        "--disable-dev-shm-usage"]
SIZES = ((1280, 800), (390, 844))

STUDY = """
name = "screenshot study"
base = "{base}"
[grid]
"law.gain" = [0.5, 1.0]
seed = [1, 2]
iterations = [3]
[figure]
x = "law.gain"
y = "final_true_error_max"
"""


def make_results(root: Path, full_reproduce: bool) -> dict[str, Path]:
    """Small results of each command; returns {kind: report.html}."""
    from masilc.cli import main
    from masilc.scenario import builtin_scenario_path

    root.mkdir(parents=True, exist_ok=True)
    pages = {}
    for kind, argv in (("run", ["run", "example1", "--iterations", "6"]),
                       ("compare", ["compare", "example1", "--laws", "paper,p-type,paper:gain=0.5", "--iterations", "6"]),
                       ("robustness", ["robustness", "example1", "--faults", "packet_loss=0:0.2,initial_shift=0:0.05",
                                       "--iterations", "6"])):
        out = root / kind
        if not (out / "report.html").exists():
            assert main(argv + ["--out", str(out)]) == 0, kind
        pages[kind] = out / "report.html"
    study = root / "study.toml"
    study.write_text(textwrap.dedent(STUDY.format(base=builtin_scenario_path("example1"))))
    out = root / "sweep"
    if not (out / "report.html").exists():
        assert main(["sweep", str(study), "--out", str(out), "--workers", "1"]) == 0
    pages["sweep"] = out / "report.html"
    out = root / "reproduce"
    if full_reproduce:
        if not (out / "report.html").exists():
            assert main(["reproduce", "--out", str(out)]) == 0
    else:
        small_reproduce(out)
    pages["reproduce"] = out / "report.html"
    return pages


def small_reproduce(out: Path) -> None:
    """A reproduce page from short runs (the layout of the real one, not its numbers)."""
    import numpy as np

    import masilc
    from masilc.reports import write_reproduce_report
    from masilc.scenario import builtin_scenario_path, load_scenario

    out.mkdir(parents=True, exist_ok=True)
    histories, numbers = {}, {}
    for name in ("example1", "example2", "example3"):
        sc = load_scenario(builtin_scenario_path(name))
        histories[name] = masilc.run(sc.plant(), sc.problem(),
                                     identification=masilc.IdentificationSpec(delta=sc.delta, repeats=1),
                                     options=masilc.RunOptions(iterations=5))
        ident = masilc.identify(sc.plant(3), sc.u0, delta=float(sc.delta[0]), repeats=4)
        true = sc.plant().iocp()[0]
        numbers[name] = {"identification_trials": histories[name].identification_trials, "by_delta": {
            f"{d:g}": {"error": (ident.iocp[0] - true).tolist(), "variance": (np.var(ident.experiments[:, 0, :], axis=0)
                       * (10 / d) ** 2).tolist(), "theory_variance": 2 * 1e-4 / d**2} for d in (5.0, 10.0, 20.0)}}
    claims = [{"claim": "rho = ||I - P||_2", "paper": "0.9428", "measured": "0.9428", "verdict": "agrees"},
              {"claim": "Example 3 approaches y_d", "paper": "bounded", "measured": "peak 1e8", "verdict": "not borne out",
               "note": "see below"}]
    md = "# t\n\n| a |\n|---|\n| b |\n\n## Settings the paper leaves open\n\n- Example 2: delta = 10.\n"
    write_reproduce_report(out / "report.html", {"claims": claims, "numbers": numbers}, md, histories)


def shoot(pages: dict[str, Path], shots: Path) -> list[str]:
    from playwright.sync_api import sync_playwright

    shots.mkdir(parents=True, exist_ok=True)
    lines = []
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, headless=True, args=ARGS)
        for kind, path in pages.items():
            for w, h in SIZES:
                ctx = browser.new_context(viewport={"width": w, "height": h}, offline=True)
                page = ctx.new_page()
                refused, errors = [], []
                allowed = {path.resolve().as_uri(), (path.parent / "plotly.min.js").resolve().as_uri()}
                page.route("**/*", lambda r: r.continue_() if r.request.url in allowed
                           else (refused.append(r.request.url), r.abort()))
                page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
                page.goto(path.resolve().as_uri(), wait_until="load")
                page.wait_for_function("document.querySelectorAll('.js-plotly-plot').length >= "
                                       "document.querySelectorAll('div.figure .plot').length", timeout=60000)
                page.wait_for_timeout(500)
                width = page.evaluate("document.documentElement.scrollWidth")
                page.screenshot(path=str(shots / f"{kind}_{w}x{h}.png"))
                if w < 500:
                    page.screenshot(path=str(shots / f"{kind}_{w}_full.png"), full_page=True)
                lines.append(f"{kind} at {w}x{h}: page width {width} px, {len(refused)} requests refused, "
                             f"{len(errors)} console errors")
                ctx.close()
        browser.close()
    return lines


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("out", type=Path)
    p.add_argument("--full-reproduce", action="store_true")
    args = p.parse_args(argv)
    pages = make_results(args.out / "results", args.full_reproduce)
    for line in shoot(pages, args.out):
        print(line)
    return 0


if __name__ == "__main__":
    sys.exit(main())
