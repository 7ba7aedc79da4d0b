"""``projection``: each anchor jumps to the closest point of its skin point on the whole kinematic
surface (the Brave/Hank baseline; ambiguous on self-intersecting or creased surfaces)."""
from __future__ import annotations

import numpy as np

from fem_skin.trimesh.closest_point import ClosestPointIndex
from fem_skin.sliding.updaters.base import UpdateResult


class ProjectionUpdater:
    name = "projection"

    def __init__(self, faces, neighbors, n_vertices, cfg):
        self.faces = faces
        self.used = np.unique(faces)      # the topology is fixed: its vertex set is found once

    def update(self, X, face, bary, points, targets):
        # one spatial index per surface state (the positions move), on the fixed vertex set
        q = ClosestPointIndex(X, self.faces, used=self.used).query(targets)
        return UpdateResult(q.face, q.bary)


UPDATER = ProjectionUpdater
