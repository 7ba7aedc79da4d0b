"""``transport``: the intrinsic straight line (``fem_skin.trimesh.transport``, geometry-central's
traceGeodesic): the skin point's offset projected into the anchor's face gives a direction and a
length, carried across every edge by unfolding; no crease stop."""
from __future__ import annotations

import numpy as np

from fem_skin.trimesh import raywalk, transport as transport_walk
from fem_skin.sliding.updaters.base import UpdateResult


class TransportUpdater:
    name = "transport"

    def __init__(self, faces, neighbors, n_vertices, cfg):
        self.faces, self.neighbors = faces, neighbors
        self.max_faces = cfg.get("max_walk_faces", raywalk.DEFAULT_FACE_BUDGET_PER_FACE * len(faces))
        # Set-up, not frame time: compile the trace and start its thread pool now.
        transport_walk.trace(np.zeros((n_vertices, 3)), faces, neighbors, np.zeros(1, np.int64),
                             np.full((1, 3), 1 / 3), np.zeros((1, 3)))

    def update(self, X, face, bary, points, targets):
        r = transport_walk.trace(X, self.faces, self.neighbors, face, bary, targets - points,
                                 max_faces=self.max_faces)
        return UpdateResult(r.face, r.bary, r.stop, r.faces_crossed, r.length)


UPDATER = TransportUpdater
