"""Re-seating: relaxed anchors that the skin left along the normal go back to a nearby closest point.

A walk only follows the tangential part of the skin's motion, so a relaxed skin point that left
its anchor's face along the normal (a triangle righting itself off a wall of a concave crease)
would be yanked back once its spring stiffens again. The anchors that were relaxed in the solve
and whose skin point is more than a face off the updated anchor are therefore re-seated to the
closest point among the faces near it (a few face rings, never a global search), when that point
lies within the skin point's own offset plus one face of the updated anchor on the rest surface.
"""
from __future__ import annotations

import numpy as np
from scipy.sparse import csr_matrix

from fem_skin.sliding import metrics as M
from fem_skin.sliding.anchors import Anchors
from fem_skin.trimesh.closest_point import closest_among
from fem_skin.trimesh.barycentric import anchor_points

# Re-seating searches at most this many face rings around the updated anchor: a relaxed skin
# point that is farther off than that was not righting itself next to its anchor.
RESEAT_MAX_RINGS = 8


def reseat_relaxed(a: Anchors, x: np.ndarray, relaxed: np.ndarray, Kt: np.ndarray, K0: np.ndarray,
                   faces: np.ndarray, adjacency: csr_matrix, h: float) -> np.ndarray:
    """Anchors ``a`` whose normal spring was ``relaxed`` in the solve, with skin points ``x``,
    on the kinematic positions Kt (rest K0, dual graph ``adjacency``, rest mean edge h): closest
    point among the faces within a few rings of the updated anchor, accepted if it is within
    the skin point's offset plus one face (rest surface) of it. Moves them in place and returns
    the re-seated anchor indices."""
    idx = np.flatnonzero(relaxed)
    p = anchor_points(Kt, faces, a.face[idx], a.bary[idx])
    off = np.linalg.norm(x[idx] - p, axis=1)
    # Only skin points that really left the surface (by more than a face; springs at full
    # stiffness hold the normal offset far below that) are re-seated.
    far = off > h
    idx, off = idx[far], off[far]
    if len(idx) == 0:
        return idx
    rings = np.minimum(np.ceil(off / h).astype(int) + 1, RESEAT_MAX_RINGS)
    ptr, cand = M.face_rings(adjacency, a.face[idx], rings)
    q = closest_among(Kt, faces, x[idx], ptr, cand)
    rest_jump = np.linalg.norm(anchor_points(K0, faces, q.face, q.bary)
                               - anchor_points(K0, faces, a.face[idx], a.bary[idx]), axis=1)
    ok = (rest_jump <= off + h) & np.isfinite(q.bary).all(axis=1)
    a.face[idx[ok]], a.bary[idx[ok]] = q.face[ok], q.bary[ok]
    return idx[ok]
