"""What every anchor updater takes and returns (the protocol of ``fem_skin.sliding.updaters``)."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np


@dataclass
class UpdateResult:
    face: np.ndarray                  # (n,) new anchor faces
    bary: np.ndarray                  # (n, 3) new barycentrics (NaN rows: update failed, keep old)
    stop: np.ndarray | None = None    # walk stop codes (fem_skin.trimesh.raywalk), None for non-walks
    faces_crossed: np.ndarray | None = None
    length: np.ndarray | None = None  # surface path length travelled (None: not a walk)


class AnchorUpdater(Protocol):
    """Built once per skin with the kinematic topology; called once per solve for all anchors."""
    name: str

    def __init__(self, faces: np.ndarray, neighbors: np.ndarray, n_vertices: int, cfg: dict): ...

    def update(self, X: np.ndarray, face: np.ndarray, bary: np.ndarray, points: np.ndarray,
               targets: np.ndarray) -> UpdateResult:
        """Anchors (face, bary) at ``points`` on the surface positions X move toward ``targets``
        (the skin points, off the surface)."""
        ...
