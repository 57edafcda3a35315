"""The runnable examples in the docstrings give what they show."""

import doctest
import importlib
import warnings

import pytest

MODULES = ["system.agents", "analysis.convergence", "running.campaign", "problem", "running.supervision.settings",
           "running.supervision.records", "running.supervision.line_search", "formula", "identification.nstep",
           "laws.reciprocal", "report_html", "reports", "_html", "reports.figures", "system.plant", "running.runner", "system.simulator", "system.topology"]
MODULES += ["system.nonlinear", "system.nonlinear_formula"]


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples(name):
    module = importlib.import_module(f"masilc.{name}")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        result = doctest.testmod(module, optionflags=doctest.NORMALIZE_WHITESPACE)
    assert result.attempted > 0, f"masilc.{name} has no examples"
    assert result.failed == 0
