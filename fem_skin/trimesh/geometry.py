"""Geometry of triangle meshes and rigid motions, written once for the whole code base: area
vectors, areas, unit normals, the mean edge length, Rodrigues' rotation, smoothstep.

numpy, vectorised over faces. The skin's per-solve loops have compiled twins of the normals
(``fem_skin.sliding.frame_kernels``), checked against these in tests/sliding/test_skin_kernels.py.
"""
from __future__ import annotations

import numpy as np

from fem_skin.trimesh.topology import edges_opposite_vertices


def area_vectors(X: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(e1 x e2) of every face: its normal scaled by twice its area (unnormalised)."""
    return np.cross(X[faces[:, 1]] - X[faces[:, 0]], X[faces[:, 2]] - X[faces[:, 0]])


def triangle_areas(X: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area of each face for vertex positions X."""
    return 0.5 * np.linalg.norm(area_vectors(X, faces), axis=1)


def unit_face_normals(X, faces) -> np.ndarray:
    """Unit normal of each face (zero for a zero-area face)."""
    n = area_vectors(X, faces)
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    return np.divide(n, norm, out=np.zeros_like(n), where=norm > 0)


def mean_edge_length(X: np.ndarray, faces: np.ndarray) -> float:
    """Mean over the faces' three edges (an interior edge counts once per face): the mesh size h
    that tolerances are scaled by. 1.0 for an empty face list."""
    if len(faces) == 0:
        return 1.0
    d = X[edges_opposite_vertices(faces)]
    return float(np.mean(np.linalg.norm(d[:, :, 1] - d[:, :, 0], axis=-1)))


def rotation_matrix(axis, angle: float) -> np.ndarray:
    """Rodrigues' rotation by ``angle`` (radians) about ``axis``."""
    k = np.asarray(axis, dtype=float)
    k = k / np.linalg.norm(k)
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + np.sin(angle) * K + (1.0 - np.cos(angle)) * (K @ K)


def smoothstep(t):
    """3t² − 2t³ on t clipped to [0, 1]: C1 ramps of animations and blends."""
    t = np.clip(t, 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)
