"""Names of a package imported on first use (PEP 562), so that importing it stays fast."""

from __future__ import annotations

import importlib
import sys
from typing import Callable, Iterable


def lazy_names(package: str, where: dict[str, str],
               submodules: Iterable[str] = ()) -> tuple[Callable[[str], object], Callable[[], list[str]]]:
    """The module ``__getattr__`` and ``__dir__`` of ``package``.

    Parameters
    ----------
    package : str
        The package's ``__name__`` (it is in ``sys.modules`` while its ``__init__`` runs).
    where : dict
        Each lazy name -> the module that defines it; the value is imported on first
        access and kept in the package's namespace.
    submodules : iterable of str
        Submodules returned by attribute access (``package.name``) without being imported first.
    """
    namespace = sys.modules[package].__dict__
    submodules = tuple(submodules)

    def __getattr__(name: str) -> object:
        module = where.get(name)
        if module is not None:
            value = getattr(importlib.import_module(module), name)
            namespace[name] = value
            return value
        if name in submodules:
            return importlib.import_module(f"{package}.{name}")
        raise AttributeError(f"module {package!r} has no attribute {name!r}")

    def __dir__() -> list[str]:
        return sorted(set(namespace) | set(where) | set(submodules))

    return __getattr__, __dir__
