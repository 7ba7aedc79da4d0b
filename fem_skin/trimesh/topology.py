"""Topology of triangle and tet meshes, written once for every subsystem: edges, face adjacency,
vertex-face incidence, the boundary of a tet mesh.

Pure functions of index arrays (positions never enter), so the skin, contact, renders and the
surface exporter all read the same faces in the same order.
"""
from __future__ import annotations

import numpy as np


class SurfaceError(ValueError):
    """Invalid kinematic surface; the message names the source, the frame and the element."""


def edges_opposite_vertices(faces: np.ndarray) -> np.ndarray:
    """Directed edges (nf, 3, 2): edge i of face f runs faces[f, i+1] -> faces[f, i+2] (opposite vertex i)."""
    return np.stack([faces[:, [1, 2]], faces[:, [2, 0]], faces[:, [0, 1]]], axis=1)


def face_neighbors(faces: np.ndarray, source: str = "<faces>") -> tuple[np.ndarray, np.ndarray]:
    """Face adjacency across edges.

    Returns ``(neighbors, boundary_edge)``, both (nf, 3): ``neighbors[f, i]`` is the face across the edge
    opposite vertex i of f (-1 on a boundary); ``boundary_edge[f, i]`` is True where that edge has one face.
    Raises ``SurfaceError`` for an edge shared by more than two faces (non-manifold) and for two faces that
    traverse their shared edge in the same direction (inconsistent orientation).
    """
    faces = np.asarray(faces, dtype=np.int64)
    nf = len(faces)
    directed = edges_opposite_vertices(faces).reshape(-1, 2)  # row 3f+i = edge i of face f
    r0, r1 = paired_half_edges(directed, np.arange(3 * nf) // 3, source)
    neighbors = np.full(3 * nf, -1, dtype=np.int64)
    neighbors[r0] = r1 // 3
    neighbors[r1] = r0 // 3
    neighbors = neighbors.reshape(nf, 3)
    return neighbors, neighbors < 0


def paired_half_edges(directed: np.ndarray, face_of: np.ndarray, source: str) -> tuple[np.ndarray, np.ndarray]:
    """Rows (r0, r1) of the half-edges ``directed`` (n, 2) that share an undirected edge. Raises
    ``SurfaceError`` naming the faces (``face_of`` each row) of an edge shared by more than two
    faces, and of two faces that traverse their shared edge in the same direction. Triangles and
    polygons (``fem_skin.trimesh.polygons``) are checked by this one rule."""
    undirected = np.sort(directed, axis=1)
    _, inverse, counts = np.unique(undirected, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.reshape(-1)
    if np.any(counts > 2):
        bad = int(np.flatnonzero(counts > 2)[0])
        rows = np.flatnonzero(inverse == bad)
        a, b = undirected[rows[0]]
        raise SurfaceError(
            f"{source}: non-manifold edge ({a}, {b}) is shared by {len(rows)} faces "
            f"{sorted(set(face_of[rows].tolist()))} (at most two allowed)")
    order = np.argsort(inverse, kind="stable")
    sorted_ids = inverse[order]
    # pairs of half-edges with the same undirected edge are adjacent in `order`
    pair_start = np.flatnonzero(sorted_ids[:-1] == sorted_ids[1:]) if len(sorted_ids) > 1 else np.array([], int)
    r0, r1 = order[pair_start], order[pair_start + 1]
    same_dir = np.all(directed[r0] == directed[r1], axis=1)
    if np.any(same_dir):
        k = int(np.flatnonzero(same_dir)[0])
        a, b = directed[r0[k]]
        raise SurfaceError(
            f"{source}: inconsistent orientation: faces {face_of[r0[k]]} and {face_of[r1[k]]} both "
            f"traverse edge ({a}, {b}) in the same direction")
    return r0, r1


def unique_edges(faces: np.ndarray) -> np.ndarray:
    """Each undirected edge once, as sorted vertex pairs (rows sorted lexicographically)."""
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    return np.unique(np.sort(e, axis=1), axis=0)


def vertex_face_incidence(faces: np.ndarray, nv: int) -> tuple[np.ndarray, np.ndarray]:
    """CSR (ptr, idx) of the faces incident to each vertex."""
    flat = faces.reshape(-1)
    order = np.argsort(flat, kind="stable")
    ptr = np.zeros(nv + 1, dtype=np.int64)
    np.cumsum(np.bincount(flat, minlength=nv), out=ptr[1:])
    return ptr, (order // 3).astype(np.int64)


def boundary_triangles(cells: np.ndarray) -> np.ndarray:
    """Surface triangles of a tet mesh (faces used once), or the triangles themselves."""
    return boundary_faces(cells)[0]


def boundary_faces(cells: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(surface triangles, the cell each belongs to) of a tet mesh: faces used by exactly one tet
    (outer boundary and cavity walls), outward oriented for positively oriented tets; triangle
    cells map to themselves."""
    if cells.shape[1] == 3:
        return cells, np.arange(len(cells))
    faces = np.concatenate([cells[:, [1, 2, 3]], cells[:, [0, 3, 2]],
                            cells[:, [0, 1, 3]], cells[:, [0, 2, 1]]])
    owner = np.tile(np.arange(len(cells)), 4)
    key = np.sort(faces, axis=1)
    _, inv, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    once = counts[inv.ravel()] == 1
    return faces[once], owner[once]



