"""Sphinx configuration of the masilc documentation (build: ``sphinx-build -W -b html docs docs/_build``).

The build needs the ``docs`` extra.  Everything it shows is made from the
repository and installed packages: the examples gallery is executed
(sphinx-gallery), the CLI reference is generated from the command's parser
(sphinx-argparse), and math is rendered to MathML at build time
(latex2mathml), so the pages load no script from the network.
"""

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
    "sphinxarg.ext",
    "sphinx_gallery.gen_gallery",
    "masilc_sphinx",
]
napoleon_google_docstring = False
napoleon_numpy_docstring = True
napoleon_use_rtype = False
autodoc_member_order = "bysource"
autodoc_typehints = "description"
autodoc_default_options = {"show-inheritance": True}
templates_path = []
exclude_patterns = ["_build", "examples/README.rst"]
suppress_warnings = ["config.cache"]  # sphinx-gallery's settings hold functions; the build is never cached
# A word of a docstring's type field ("int or k", "list of (label, Law)") becomes a link when some
# attribute has that name; two such attributes (TrialPoint.k, Message.k) make it ambiguous.  That is
# not a documentation error, so it does not fail the -W build; a missing entry still does (the tests).
suppress_warnings.append("ref.python")

html_theme = "furo"
html_title = f"masilc {release}"
html_static_path = ["_static"]
html_css_files = ["masilc.css"]
html_theme_options = {"navigation_with_keys": True}
html_math_renderer = "mathml"         # masilc_sphinx: LaTeX to MathML at build time, no script

sphinx_gallery_conf = {
    "examples_dirs": "examples",
    "gallery_dirs": "auto_examples",
    "filename_pattern": r"/plot_",
    "image_scrapers": ("masilc_sphinx.figure_scraper",),
    "within_subsection_order": "FileNameSortKey",
    "download_all_examples": False,
    "show_memory": False,
    "show_signature": False,
    "remove_config_comments": True,
    "abort_on_example_error": True,
    "min_reported_time": 10**9,       # no per-example timing line: the pages describe the software
    "write_computation_times": False,
}
