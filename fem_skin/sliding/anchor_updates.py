"""Anchor updates: how an anchor (kinematic face, barycentrics) follows its skin point after a
solve. Every method implements ``AnchorUpdater``; ``UPDATERS`` names them for scenes
(``effects.skin.anchor_update``) and the command line.

Adding a method is its algorithm in a file of ``fem_skin.trimesh``, one small class here that
adapts it to ``AnchorUpdater``, and one line in ``UPDATERS``. Each class imports its algorithm
in ``__init__``: a run that names one method never loads the others (the walks compile numba
kernels).
"""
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
    """Built once per skin with the kinematic topology; called once per solve for all anchors.
    A walk also has ``walker`` (a ``fem_skin.trimesh.barycentric.AnchorWalker``): the same
    walk done in place, which ``fem_skin.sliding.anchors.follow`` uses."""
    name: str

    def __init__(self, faces: np.ndarray, neighbors: np.ndarray, n_vertices: int, cfg: dict): ...

    def update(self, X: np.ndarray, face: np.ndarray, bary: np.ndarray, points: np.ndarray,
               targets: np.ndarray) -> UpdateResult:
        """Anchors (face, bary) at ``points`` on the surface positions X move toward ``targets``
        (the skin points, off the surface)."""
        ...


class RayWalkUpdater:
    """``raywalk``: the I2 2D ray walk (``fem_skin.trimesh.raywalk``): each anchor walks over the
    surface by the tangential part of its skin point's offset, never leaving it."""
    name = "raywalk"

    def __init__(self, faces, neighbors, n_vertices, cfg):
        from fem_skin.trimesh import raywalk
        self.walk = raywalk.walk
        self.faces, self.neighbors = faces, neighbors
        # Edges one walk may cross; the walk's own default (10 × faces) is far larger than any
        # skin motion per solve and only bounds a degenerate walk's cost.
        self.max_faces = cfg.get("max_walk_faces", raywalk.DEFAULT_FACE_BUDGET_PER_FACE * len(faces))
        # The topology is fixed: the vertex–face table is built once, not per call.
        self.incidence = raywalk.vertex_face_incidence(faces, n_vertices)
        self.walker = raywalk.anchor_walker(faces, neighbors, self.incidence, max_faces=self.max_faces)
        # Set-up, not frame time: compile the walk and start its thread pool now.
        self.walk(np.zeros((n_vertices, 3)), faces, neighbors, np.zeros(1, np.int64),
                  np.full((1, 3), 1 / 3), np.zeros((1, 3)), incidence=self.incidence)

    def update(self, X, face, bary, points, targets):
        r = self.walk(X, self.faces, self.neighbors, face, bary, targets - points,
                      max_faces=self.max_faces, incidence=self.incidence)
        return UpdateResult(r.face, r.bary, r.stop, r.faces_crossed, r.length)


class ProjectionUpdater:
    """``projection``: each anchor jumps to the closest point of its skin point on the whole
    kinematic surface (the Brave/Hank baseline; ambiguous on self-intersecting or creased
    surfaces)."""
    name = "projection"

    def __init__(self, faces, neighbors, n_vertices, cfg):
        from fem_skin.trimesh.closest_point import ClosestPointIndex
        self.index = ClosestPointIndex
        self.faces = faces
        self.used = np.unique(faces)      # the topology is fixed: its vertex set is found once

    def update(self, X, face, bary, points, targets):
        # one spatial index per surface state (the positions move), on the fixed vertex set
        q = self.index(X, self.faces, used=self.used).query(targets)
        return UpdateResult(q.face, q.bary)


class TransportUpdater:
    """``transport``: the intrinsic straight line (``fem_skin.trimesh.transport``,
    geometry-central's traceGeodesic): the skin point's offset projected into the anchor's face
    gives a direction and a length, carried across every edge by unfolding; no crease stop."""
    name = "transport"

    def __init__(self, faces, neighbors, n_vertices, cfg):
        from fem_skin.trimesh import raywalk, transport
        self.trace = transport.trace
        self.faces, self.neighbors = faces, neighbors
        self.max_faces = cfg.get("max_walk_faces", raywalk.DEFAULT_FACE_BUDGET_PER_FACE * len(faces))
        self.walker = transport.anchor_walker(faces, neighbors, max_faces=self.max_faces)
        # Set-up, not frame time: compile the trace and start its thread pool now.
        self.trace(np.zeros((n_vertices, 3)), faces, neighbors, np.zeros(1, np.int64),
                   np.full((1, 3), 1 / 3), np.zeros((1, 3)))

    def update(self, X, face, bary, points, targets):
        r = self.trace(X, self.faces, self.neighbors, face, bary, targets - points,
                       max_faces=self.max_faces)
        return UpdateResult(r.face, r.bary, r.stop, r.faces_crossed, r.length)


# name (scene key ``anchor_update``) → class implementing AnchorUpdater
UPDATERS: dict[str, type[AnchorUpdater]] = {
    "raywalk": RayWalkUpdater,
    "projection": ProjectionUpdater,
    "transport": TransportUpdater,
}
