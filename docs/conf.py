"""Sphinx configuration of the masilc documentation (build: ``sphinx-build -W -b html docs docs/_build``)."""

import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "src"))   # document the source tree beside these pages
sys.path.insert(0, str(HERE / "_ext"))

import masilc  # noqa: E402

project = "masilc"
author = "the masilc authors"
copyright = "masilc authors"
release = masilc.__version__
version = ".".join(release.split(".")[:2])

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.napoleon",
    "masilc_sphinx",
]
napoleon_google_docstring = False
napoleon_numpy_docstring = True
napoleon_use_rtype = False
autodoc_member_order = "bysource"
autodoc_typehints = "description"
autodoc_default_options = {"show-inheritance": True}
templates_path = []
exclude_patterns = ["_build"]
html_theme = "alabaster"
html_static_path = []
html_theme_options = {"description": "Distributed data-driven ILC of multi-agent systems", "page_width": "1100px"}
