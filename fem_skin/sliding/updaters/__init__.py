"""Anchor updates: how an anchor (kinematic face, barycentrics) follows its skin point after a
solve. Every method implements ``AnchorUpdater``; adding one is a module in this package defining
``UPDATER`` and one line in ``UPDATERS``. Modules are imported when a scene names them (the ray
walk loads numba).
"""
from __future__ import annotations

import importlib

from fem_skin.sliding.updaters.base import AnchorUpdater, UpdateResult  # noqa: F401

# name → module in this package that defines UPDATER
UPDATERS: dict[str, str] = {
    "raywalk": "raywalk",
    "projection": "projection",
    "transport": "transport",
}


def make_updater(name: str, faces, neighbors, n_vertices: int, cfg: dict) -> AnchorUpdater:
    module = importlib.import_module(f"{__package__}.{UPDATERS[name]}")
    return module.UPDATER(faces, neighbors, n_vertices, cfg)
