"""The version is single-sourced: the installed metadata, masilc.__version__ and --version agree."""

import subprocess
import sys
from importlib.metadata import version
from importlib.resources import files

import masilc


def test_version_single_sourced():
    assert masilc.__version__ == version("masilc")
    out = subprocess.run([sys.executable, "-m", "masilc", "--version"], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == f"masilc {version('masilc')}"


def test_py_typed_is_shipped():
    assert files("masilc").joinpath("py.typed").is_file()
