"""``projection``: each anchor jumps to the closest point of its skin point on the whole kinematic
surface (the Brave/Hank baseline; ambiguous on self-intersecting or creased surfaces)."""
from __future__ import annotations

from fem_skin.closest_point import ClosestPointIndex
from fem_skin.sliding.updaters.base import UpdateResult


class ProjectionUpdater:
    name = "projection"

    def __init__(self, faces, neighbors, n_vertices, cfg):
        self.faces = faces

    def update(self, X, face, bary, points, targets):
        q = ClosestPointIndex(X, self.faces).query(targets)     # one index per surface state
        return UpdateResult(q.face, q.bary)


UPDATER = ProjectionUpdater
