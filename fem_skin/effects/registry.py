"""Which effects a scene may name, and where each one lives.

This module imports no effect: a scene's effects are imported when the scene names them, so a
box scene never loads the skin modules (or numba). Adding an effect is one new module in this
package, defining ``EFFECT`` (a subclass of ``fem_skin.effects.base.Effect``), and one line here.
"""
from __future__ import annotations

import importlib

# name → module (relative to this package) that defines EFFECT
EFFECTS: dict[str, str] = {
    "elasticity": "elasticity",
    "inertia": "inertia",
    "gravity": "gravity",
    "attachments": "attachments",
    "constraints": "constraints",
    "activation": "activation",
    "retarget": "retarget",
    "skin": "skin",
    "export_surface": "export_surface",
    "contact": "contact",
}


def effect_class(name: str):
    """The Effect subclass registered under ``name`` (its module is imported on first use)."""
    try:
        module = EFFECTS[name]
    except KeyError:
        raise KeyError(f"unknown effect {name!r} (known: {', '.join(sorted(EFFECTS))})") from None
    return importlib.import_module(f"{__package__}.{module}").EFFECT


def build_order(names) -> list[str]:
    """The named effects sorted by their declared ORDER (ties keep the scene's order)."""
    names = list(names)
    return sorted(names, key=lambda n: (effect_class(n).ORDER, names.index(n)))
