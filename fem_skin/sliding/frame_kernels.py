"""Compiled per-solve geometry of the skin (``fem_skin.sliding.skin``): kinematic face normals,
anchor points and normals, reference normals and the signed area ratio phi of each skin cell.

Why compiled: they run on every anchor and cell before and after every solve; the numpy forms
(``fem_skin.trimesh.barycentric.anchor_points``, ``fem_skin.trimesh.geometry.unit_face_normals``) gather (n, 3, 3) triangles and build
several (n, 3) temporaries each. Same formulas, one pass each (tests/sliding/test_skin_kernels.py).
"""
from __future__ import annotations

import numba
import numpy as np

import fem_skin.trimesh.numba_cache  # noqa: F401 - cache=True keyed on the sources inlined


@numba.njit(cache=True)
def unit_face_normals(X, faces, out):
    """out[f] = unit normal of face f (zero for a degenerate face), as surface.unit_face_normals."""
    for f in range(faces.shape[0]):
        i, j, k = faces[f, 0], faces[f, 1], faces[f, 2]
        a0, a1, a2 = X[j, 0] - X[i, 0], X[j, 1] - X[i, 1], X[j, 2] - X[i, 2]
        b0, b1, b2 = X[k, 0] - X[i, 0], X[k, 1] - X[i, 1], X[k, 2] - X[i, 2]
        n0, n1, n2 = a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0
        r = np.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
        if r > 0:
            out[f, 0], out[f, 1], out[f, 2] = n0 / r, n1 / r, n2 / r
        else:
            out[f, 0] = out[f, 1] = out[f, 2] = 0.0


@numba.njit(cache=True)
def anchor_frames(X, faces, face_normals, face, bary, point, normal):
    """point[a] = S(face[a], bary[a]) on X and normal[a] = its face's normal."""
    for a in range(face.shape[0]):
        f = face[a]
        i, j, k = faces[f, 0], faces[f, 1], faces[f, 2]
        for c in range(3):
            point[a, c] = bary[a, 0] * X[i, c] + bary[a, 1] * X[j, c] + bary[a, 2] * X[k, c]
            normal[a, c] = face_normals[f, c]


@numba.njit(cache=True)
def reference_normals(anchor_normal, rest_normal, out):
    """The face anchor's normal of each skin cell, its own rest normal where that is zero."""
    for c in range(anchor_normal.shape[0]):
        n = anchor_normal[c]
        src = n if n[0] * n[0] + n[1] * n[1] + n[2] * n[2] > 0 else rest_normal[c]
        out[c, 0], out[c, 1], out[c, 2] = src[0], src[1], src[2]


@numba.njit(cache=True)
def signed_area_ratio(X, u, cells, ref, rest_area, out):
    """phi[c] = (area vector of skin cell c at X + u) · ref[c] / rest area."""
    x = np.empty((3, 3))
    for c in range(cells.shape[0]):
        for v in range(3):          # the skin points first, as the numpy form (X + u)[cells]
            for d in range(3):
                x[v, d] = X[cells[c, v], d] + u[cells[c, v], d]
        a0, a1, a2 = x[1, 0] - x[0, 0], x[1, 1] - x[0, 1], x[1, 2] - x[0, 2]
        b0, b1, b2 = x[2, 0] - x[0, 0], x[2, 1] - x[0, 1], x[2, 2] - x[0, 2]
        n0, n1, n2 = a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0
        out[c] = 0.5 * (n0 * ref[c, 0] + n1 * ref[c, 1] + n2 * ref[c, 2]) / rest_area[c]
