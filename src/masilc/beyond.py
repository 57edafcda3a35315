"""The "Beyond the paper" section of ``masilc reproduce``.

For each of Examples 1-3, :func:`masilc.compare.compare` runs the paper's
method exactly as the faithful reproduction does (N-step identification
with the scenario's δ and Q, law eq. 3.14/4.16) beside ``auto`` (method
``auto`` identification, law ``auto``, online refinement as auto decides)
and the other laws masilc ships, all on the same plant and noise seed,
every plant trial counted; the paper's rows run unwatched, as printed,
the others with masilc's supervision (:mod:`masilc.running.supervision`).
Example 3 runs with ``input_limit = 20`` (so that the identification's
u0 + δ = 10.03 fits).  Then a nonlinear example, four robot arms
(:mod:`masilc.beyond_nonlinear`): the paper's method, ``auto`` unwatched
and ``auto`` supervised.  The faithful results above it are untouched.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from masilc.beyond_nonlinear import nonlinear_example
from masilc.compare import compare, comparison_markdown
from masilc.identification.auto import AutoDesign
from masilc.identification.spec import IdentificationSpec
from masilc.laws.base import available_laws, make_law
from masilc.problem import Safeguards

__all__ = ["beyond_the_paper", "BEYOND"]

#: Per example: learning iterations, tolerance, input limit.
BEYOND = {
    "example1": {"iterations": 60, "tolerance": 1e-3, "input_limit": None},
    "example2": {"iterations": 100, "tolerance": 5e-3, "input_limit": None},
    "example3": {"iterations": 60, "tolerance": 0.33, "input_limit": 20.0},
}

#: Laws shown beside the paper's, when registered.
EXTRA_LAWS = ("auto", "norm-optimal", "p-type")


def _laws(K: int, tol: float):
    have = available_laws()
    laws = [("paper (n-step, eq. 4.16)", make_law("paper"))]
    for kind in EXTRA_LAWS:
        if kind in have:
            law = make_law("auto", iterations=K, tolerance=tol) if kind == "auto" else make_law(kind)
            laws.append((kind, law))
    return laws


def beyond_the_paper(scenarios: dict, out_dir, *, progress=None) -> tuple[list[str], dict, list[str]]:
    """Run the comparisons; return (markdown lines, numbers for report.json, figure files).

    Parameters
    ----------
    scenarios : dict
        ``{"example1": Scenario, ...}`` as the faithful reproduction loaded them.
    out_dir : path
        Each example's comparison goes to ``out_dir/beyond_<example>/``.
    """
    out = Path(out_dir)
    lines = ["## Beyond the paper", "",
             "The faithful results above are the paper's method as published. Below, the same plants with masilc's "
             "cheaper identification (`[identification] method = \"auto\"`) and its other laws, every plant trial "
             "counted, identification included; \"true\" errors are noise-free. The paper's row repeats the "
             "faithful run's settings.", ""]
    numbers, figures = {}, []
    for name, settings in BEYOND.items():
        sc = scenarios[name]
        if settings["input_limit"] is not None:
            sc = dataclasses.replace(sc, safeguards=Safeguards(input_limit=settings["input_limit"]))
        K, tol = settings["iterations"], settings["tolerance"]
        laws = _laws(K, tol)
        auto = IdentificationSpec(design=AutoDesign(delta=sc.delta), refine=None)
        specs = {label: auto for label, _ in laws if not label.startswith("paper")}
        unwatched = {label: False for label, _ in laws if label.startswith("paper")}   # the paper's method as printed
        folder = out / f"beyond_{name}"
        limit = f", input_limit = {settings['input_limit']:g}" if settings["input_limit"] else ""
        result = compare(sc, laws, folder, iterations=K, tolerance=tol, identification=specs, progress=progress,
                         supervision=unwatched,
                         title=f"{name}: {K} learning iterations{limit}")
        numbers[name] = {k: v for k, v in result.items()}
        for row in numbers[name]["laws"]:
            row.pop("curve", None)
        table = comparison_markdown(result).splitlines()
        lines += ["##" + table[0]] + table[1:-2]
        lines += [f"Figure: `beyond_{name}/comparison.png`.", ""]
        figures.append(f"beyond_{name}/comparison.png")

    arm_lines, numbers["robot_arms"], arm_figures = nonlinear_example(out, progress=progress)
    return lines + arm_lines, numbers, figures + arm_figures
