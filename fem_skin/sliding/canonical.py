"""One name per anchor point: an anchor on an edge or a vertex of the kinematic surface is a
point several faces contain, and which of them an update names is decided by round-off (a walk
along an edge, a vertex start whose drive points along an edge). Round-off differs with the MPI
partition, and the name matters: the face's normal orients the anchor's spring and the skin
cell's reference normal. So among the faces that contain the point and lie in the named face's
plane, the lowest index is named; the point and the physics are unchanged (same plane), and the
name no longer depends on round-off. Faces at an angle (a crease, a fold line) are never
swapped: which side an anchor is on there is the update's decision, not round-off.
"""
from __future__ import annotations

import numpy as np

# A barycentric at most this is on the edge opposite its vertex (walks clamp exits to 0; the
# rest is round-off of the barycentric step).
ON_EDGE = 1e-10
# Faces whose unit normals differ by at most this (1 − cos θ, θ ≈ 1.4e-5 rad) are one plane.
COPLANAR = 1e-10


class CanonicalNames:
    """Built once per kinematic topology (faces, neighbors across the edge opposite vertex i)."""

    def __init__(self, faces: np.ndarray, neighbors: np.ndarray, n_vertices: int):
        self.faces, self.neighbors = faces, neighbors
        flat = faces.ravel()
        order = np.argsort(flat, kind="stable")
        self.vf_ptr = np.zeros(n_vertices + 1, np.int64)
        np.cumsum(np.bincount(flat, minlength=n_vertices), out=self.vf_ptr[1:])
        self.vf_idx = (order // 3).astype(np.int64)        # faces around each vertex, ascending

    def apply(self, normals: np.ndarray, face: np.ndarray, bary: np.ndarray) -> None:
        """Rename in place the anchors (face, bary) that lie on an edge or a vertex; ``normals``
        are the unit face normals of the current surface positions."""
        small = bary <= ON_EDGE
        count = small.sum(axis=1)
        self._at_vertices(normals, face, bary, np.flatnonzero(count == 2))
        self._on_edges(normals, face, bary, np.flatnonzero(count == 1), small)

    def _on_edges(self, normals, face, bary, idx, small):
        if len(idx) == 0:
            return
        f = face[idx]
        i = np.argmax(small[idx], axis=1)
        g = self.neighbors[f, i]
        swap = (g >= 0) & (g < f)
        swap[swap] &= 1.0 - np.einsum("ij,ij->i", normals[f[swap]], normals[g[swap]]) <= COPLANAR
        idx, f, i, g = idx[swap], f[swap], i[swap], g[swap]
        if len(idx) == 0:
            return
        new = np.zeros((len(idx), 3))
        for k in (1, 2):                       # the edge's two vertices keep their weights
            j = (i + k) % 3
            v = self.faces[f, j]
            pos = np.argmax(self.faces[g] == v[:, None], axis=1)
            new[np.arange(len(idx)), pos] = bary[idx, j]
        face[idx] = g
        bary[idx] = new / new.sum(axis=1, keepdims=True)

    def _at_vertices(self, normals, face, bary, idx):
        if len(idx) == 0:
            return
        f = face[idx]
        v = self.faces[f, np.argmax(bary[idx], axis=1)]
        start, stop = self.vf_ptr[v], self.vf_ptr[v + 1]
        lengths = stop - start
        owner = np.repeat(np.arange(len(idx)), lengths)
        cand = self.vf_idx[np.repeat(start, lengths) + _ranges(lengths)]
        same_plane = 1.0 - np.einsum("ij,ij->i", normals[cand], normals[f[owner]]) <= COPLANAR
        best = f.copy()
        np.minimum.at(best, owner[same_plane], cand[same_plane])
        face[idx] = best
        bary[idx] = (self.faces[best] == v[:, None]).astype(float)


def _ranges(lengths: np.ndarray) -> np.ndarray:
    """0..n−1 for each n of ``lengths``, concatenated."""
    ends = np.cumsum(lengths)
    return np.arange(ends[-1] if len(ends) else 0) - np.repeat(ends - lengths, lengths)
