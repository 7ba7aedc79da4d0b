"""Registries by file name: the modules of a package, found without importing them.

A registry package (``fem_skin.effects``) holds one module per entry, named as the scene names it;
adding an entry is adding its file. Listing reads file names only, so a scene still imports just
the modules it names (a box scene never loads the skin or contact code).
"""
from __future__ import annotations

import importlib
import pkgutil


def module_names(package: str, skip: tuple[str, ...] = ()) -> tuple[str, ...]:
    """Sorted names of the modules in ``package`` (every folder on its ``__path__``), less
    private ones (leading underscore), subpackages and ``skip`` (the registry's own machinery)."""
    path = importlib.import_module(package).__path__
    return tuple(sorted({m.name for m in pkgutil.iter_modules(path)
                         if not m.ispkg and not m.name.startswith("_") and m.name not in skip}))
