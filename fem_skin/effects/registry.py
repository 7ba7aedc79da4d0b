"""Which effects a scene may name, and where each one lives: module ``fem_skin.effects.NAME``
defines ``EFFECT`` (a subclass of ``fem_skin.effects.base.Effect``) for the scene key
``[effects.NAME]``.

Adding an effect is one new module in this package: it is found by its file name. Nothing here
imports an effect until a scene names it, so a box scene never loads the skin modules (or numba).
"""
from __future__ import annotations

import importlib

from fem_skin.discover import module_names

# The modules of this package that are its machinery, not effects.
MACHINERY = ("base", "context", "registry")


def effect_names() -> tuple[str, ...]:
    """Every effect a scene may name (sorted)."""
    return module_names(__package__, skip=MACHINERY)


def effect_class(name: str):
    """The Effect subclass registered under ``name`` (its module is imported on first use)."""
    if name not in effect_names():
        raise KeyError(f"unknown effect {name!r} (known: {', '.join(effect_names())})")
    return importlib.import_module(f"{__package__}.{name}").EFFECT


def build_order(names) -> list[str]:
    """The named effects sorted by their declared ORDER (ties keep the scene's order)."""
    names = list(names)
    return sorted(names, key=lambda n: (effect_class(n).ORDER, names.index(n)))
