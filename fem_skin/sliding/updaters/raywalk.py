"""``raywalk``: the I2 2D ray walk (``fem_skin.trimesh.raywalk``): each anchor walks over the surface by
the tangential part of its skin point's offset, never leaving it."""
from __future__ import annotations

import numpy as np

from fem_skin.trimesh import raywalk
from fem_skin.sliding.updaters.base import UpdateResult


class RayWalkUpdater:
    name = "raywalk"

    def __init__(self, faces, neighbors, n_vertices, cfg):
        self.faces, self.neighbors = faces, neighbors
        # Edges one walk may cross; the walk's own default (10 × faces) is far larger than any
        # skin motion per solve and only bounds a degenerate walk's cost.
        self.max_faces = cfg.get("max_walk_faces", raywalk.DEFAULT_FACE_BUDGET_PER_FACE * len(faces))
        # The topology is fixed: the vertex–face table is built once, not per call.
        self.incidence = raywalk.vertex_face_incidence(faces, n_vertices)
        # Set-up, not frame time: compile the walk and start its thread pool now.
        raywalk.walk(np.zeros((n_vertices, 3)), faces, neighbors, np.zeros(1, np.int64),
                     np.full((1, 3), 1 / 3), np.zeros((1, 3)), incidence=self.incidence)

    def update(self, X, face, bary, points, targets):
        r = raywalk.walk(X, self.faces, self.neighbors, face, bary, targets - points,
                         max_faces=self.max_faces, incidence=self.incidence)
        return UpdateResult(r.face, r.bary, r.stop, r.faces_crossed, r.length)


UPDATER = RayWalkUpdater
