"""The version of masilc, single-sourced: pyproject.toml reads it from here."""

__version__ = "0.1.0"
