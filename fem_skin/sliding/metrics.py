"""Anchor metrics: how far anchors jumped, on which body segment they sit, and how many faces
apart the old and new anchors are (skin-sliding reference §11). Each has an exact answer on a
small mesh; the per-anchor loops and graph searches are compiled (``metric_kernels``). How one
solve's metrics are gathered into the frame's record is ``frame_metrics``."""
from __future__ import annotations

import numpy as np
from scipy.sparse import csr_matrix
from scipy.spatial import cKDTree

from fem_skin.sliding import metric_kernels as K
from fem_skin.trimesh.barycentric import anchor_points


def rest_length(X, X0, faces, face: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Length on the rest surface X0 of tangent vectors t (n, 3) of the current faces X: t is
    written in the face's edge basis (least squares) and mapped by the rest edges. A degenerate
    current face keeps the 3D length."""
    tri, tri0 = X[faces[face]], X0[faces[face]]
    E = np.stack([tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]], axis=2)       # (n, 3, 2)
    E0 = np.stack([tri0[:, 1] - tri0[:, 0], tri0[:, 2] - tri0[:, 0]], axis=2)
    G = np.einsum("nki,nkj->nij", E, E)
    det = G[:, 0, 0] * G[:, 1, 1] - G[:, 0, 1] ** 2
    rhs = np.einsum("nki,nk->ni", E, t)
    safe = np.where(det > 0, det, 1.0)
    c0 = (G[:, 1, 1] * rhs[:, 0] - G[:, 0, 1] * rhs[:, 1]) / safe
    c1 = (G[:, 0, 0] * rhs[:, 1] - G[:, 0, 1] * rhs[:, 0]) / safe
    r = np.linalg.norm(E0[:, :, 0] * c0[:, None] + E0[:, :, 1] * c1[:, None], axis=1)
    return np.where(det > 0, r, np.linalg.norm(t, axis=1))


def face_adjacency(neighbors: np.ndarray) -> csr_matrix:
    """Dual graph of a triangle mesh (faces sharing an edge) from its (nf, 3) neighbour table."""
    r = np.repeat(np.arange(len(neighbors)), 3)
    c = neighbors.ravel()
    keep = c >= 0
    return csr_matrix((np.ones(keep.sum()), (r[keep], c[keep])), shape=(len(neighbors),) * 2)


def face_rings(adjacency: csr_matrix, start: np.ndarray, rings: np.ndarray):
    """CSR (ptr, faces), faces sorted per row, of the faces within rings[i] edge-hops of
    start[i]: one breadth-first search per start on the dual graph, cut at its ring."""
    return K.rings(adjacency.indptr.astype(np.int64), adjacency.indices.astype(np.int64),
                   np.ascontiguousarray(start, np.int64), np.ascontiguousarray(rings, np.int64))


def max_hops(adjacency: csr_matrix, f_old: np.ndarray, f_new: np.ndarray, jump: np.ndarray,
             samples: int) -> int:
    """Largest dual-graph distance old → new face among the ``samples`` largest jumps (−1 for a
    face on another connected component)."""
    moved = np.flatnonzero(f_old != f_new)
    if len(moved) == 0:
        return 0
    k = min(samples, len(moved))
    top = moved[np.argpartition(jump[moved], len(moved) - k)[len(moved) - k:]]
    h = K.hops(adjacency.indptr.astype(np.int64), adjacency.indices.astype(np.int64),
               np.ascontiguousarray(f_old[top], np.int64), np.ascontiguousarray(f_new[top], np.int64))
    return int(h.max())


class SegmentCheck:
    """Counts anchors on another body segment than their rest anchor, deeper than ``band`` into
    it (rest-surface distance to the nearest seam vertex): skin legitimately slides across a seam,
    a wrong-leaf jump lands deep inside the other segment."""

    def __init__(self, X0, faces, neighbors, labels, band: float):
        self.X0, self.faces, self.labels, self.band = X0, faces, labels, band
        cross = (neighbors >= 0) & (labels[np.maximum(neighbors, 0)] != labels[:, None])
        seam = np.unique(faces[np.any(cross, axis=1)])
        self.seam_tree = cKDTree(X0[seam]) if len(seam) else None

    def count(self, face: np.ndarray, bary: np.ndarray, rest_face: np.ndarray) -> int:
        off = np.flatnonzero(self.labels[face] != self.labels[rest_face])
        if len(off) == 0:
            return 0
        if self.seam_tree is None:          # segments that never touch: every change is wrong
            return len(off)
        d, _ = self.seam_tree.query(anchor_points(self.X0, self.faces, face[off], bary[off]))
        return int(np.count_nonzero(d > self.band))
