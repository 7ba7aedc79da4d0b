"""Polygon meshes (quads, n-gons) as triangles, with the map back to the original faces.

A film mesh is mostly quads; the skin and the kinematic surface are triangles. ``triangulate``
splits every face once, on one pose (the rest pose), so every frame has the same triangles and
``PolygonFaces.triangle_face`` says which original face each triangle came from (an export writes
the original faces again).

The rule, the same for every face of every mesh:

* a triangle stays as it is;
* a quad is split along the diagonal from its first vertex (0–2: the fan USD's renderers and
  Houdini's Divide use), unless that split folds one of the two triangles over against the
  quad's normal (a non-convex "dart" quad, reflex at vertex 1 or 3): then along 1–3;
* an n-gon (n ≥ 5) is ear-clipped in the plane of its Newell normal, trying the ears in vertex
  order after the first vertex, so a convex n-gon gives the fan from its first vertex.

Triangles keep the face's winding (``left_handed`` faces, USD's ``orientation = "leftHanded"``,
are reversed so every triangle is counter-clockwise about its outward normal).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fem_skin.trimesh.topology import SurfaceError, paired_half_edges


@dataclass
class PolygonFaces:
    """Original faces (USD faceVertexCounts / faceVertexIndices) and the face of each triangle."""
    counts: np.ndarray          # (nfaces,) vertices per face
    indices: np.ndarray         # (sum(counts),) vertex ids, face after face
    triangle_face: np.ndarray   # (ntriangles,) the original face of each triangle
    left_handed: bool = False   # faces wind clockwise about their normal (USD "leftHanded")

    @property
    def offsets(self) -> np.ndarray:
        return np.concatenate([[0], np.cumsum(self.counts)])

    def face(self, k: int) -> np.ndarray:
        o = self.offsets
        return self.indices[o[k]:o[k + 1]]


def check_polygons(counts, indices, n_points: int, source: str) -> tuple[np.ndarray, np.ndarray]:
    """(counts, indices) as int64 arrays, refusing faces of fewer than 3 vertices, indices outside
    0..n_points−1, a face that repeats a vertex, and counts that do not add up to the indices.
    Errors name ``source`` and the first bad face."""
    counts = np.asarray(counts, np.int64).reshape(-1)
    indices = np.asarray(indices, np.int64).reshape(-1)
    if len(counts) == 0:
        raise SurfaceError(f"{source}: the mesh has no faces")
    small = np.flatnonzero(counts < 3)
    if len(small):
        raise SurfaceError(f"{source}: face {small[0]} has {counts[small[0]]} vertices (at least 3)")
    if counts.sum() != len(indices):
        raise SurfaceError(f"{source}: faceVertexCounts add up to {counts.sum()} but there are "
                           f"{len(indices)} faceVertexIndices")
    face_of = np.repeat(np.arange(len(counts)), counts)
    out = np.flatnonzero((indices < 0) | (indices >= n_points))
    if len(out):
        k = int(face_of[out[0]])
        raise SurfaceError(f"{source}: face {k} refers to vertex {indices[out[0]]}, outside "
                           f"0..{n_points - 1}")
    key = face_of * np.int64(n_points) + indices
    order = np.argsort(key, kind="stable")
    dup = np.flatnonzero(key[order][1:] == key[order][:-1])
    if len(dup):
        k = int(face_of[order[dup[0]]])
        raise SurfaceError(f"{source}: face {k} repeats vertex {indices[order[dup[0]]]}")
    return counts, indices


def triangulate(counts, indices, points: np.ndarray, left_handed: bool = False,
                source: str = "<polygons>") -> tuple[np.ndarray, PolygonFaces]:
    """(triangles (nt, 3), PolygonFaces) of a polygon mesh, split on ``points`` (the rest pose)
    by the rule of this module's docstring."""
    points = np.asarray(points, np.float64)
    counts, indices = check_polygons(counts, indices, len(points), source)
    offsets = np.concatenate([[0], np.cumsum(counts)])
    tris = np.empty((int((counts - 2).sum()), 3), np.int64)
    tface = np.empty(len(tris), np.int64)
    # Triangles of face k start at row (offset of k) − 2k: each face of n vertices gives n − 2.
    first = offsets[:-1] - 2 * np.arange(len(counts))
    for n in np.unique(counts):
        faces = np.flatnonzero(counts == n)
        verts = indices[offsets[faces][:, None] + np.arange(n)]
        if left_handed:                  # reversed, the first vertex kept first
            verts = np.concatenate([verts[:, :1], verts[:, :0:-1]], axis=1)
        if n == 3:
            local = np.zeros((len(faces), 1, 3), np.int64) + np.arange(3)
        elif n == 4:
            local = _quad_splits(points[verts])
        else:
            local = np.stack([_ear_clip(points[v]) for v in verts])
        rows = first[faces][:, None] + np.arange(n - 2)
        tris[rows] = np.take_along_axis(verts[:, None, :], local, axis=2)
        tface[rows] = faces[:, None]
    return tris, PolygonFaces(counts, indices, tface, left_handed)


def _newell(p: np.ndarray) -> np.ndarray:
    """Newell normals (…, 3) of polygons p (…, n, 3): twice the vector area, any polygon shape."""
    q = np.roll(p, -1, axis=-2)
    return np.cross(p, q).sum(axis=-2)


def _quad_splits(p: np.ndarray) -> np.ndarray:
    """Local vertex triples (nq, 2, 3) of each quad's two triangles: diagonal 0–2 unless it
    folds a triangle against the quad's normal, then 1–3."""
    n = _newell(p)
    def agrees(a, b, c):
        return np.einsum("ij,ij->i", np.cross(p[:, b] - p[:, a], p[:, c] - p[:, a]), n) > 0
    keep = agrees(0, 1, 2) & agrees(0, 2, 3)
    other = agrees(1, 2, 3) & agrees(1, 3, 0)
    use_13 = ~keep & other
    out = np.broadcast_to(np.array([[0, 1, 2], [0, 2, 3]]), (len(p), 2, 3)).copy()
    out[use_13] = [[1, 2, 3], [1, 3, 0]]
    return out


def _ear_clip(p: np.ndarray) -> np.ndarray:
    """Ear clipping of one polygon p (n, 3) in the plane of its Newell normal; (n − 2, 3) local
    vertex triples. Ears are tried in vertex order after the first remaining vertex, so a convex
    polygon gives the fan from vertex 0; a polygon with no ear left (self-overlapping) is
    finished as a fan."""
    n = len(p)
    normal = _newell(p)
    if not np.any(normal):
        return np.stack([np.zeros(n - 2, np.int64), np.arange(1, n - 1), np.arange(2, n)], 1)
    normal = normal / np.linalg.norm(normal)
    u = p[1] - p[0] if np.any(p[1] - p[0]) else np.cross(normal, [1.0, 0.0, 0.0])
    u = u - normal * (u @ normal)
    u /= np.linalg.norm(u)
    xy = np.column_stack([p @ u, p @ np.cross(normal, u)])
    left = list(range(n))
    out = []
    while len(left) > 3:
        m = len(left)
        for j in list(range(1, m)) + [0]:
            a, b, c = left[j - 1], left[j], left[(j + 1) % m]
            if _cross2(xy[a], xy[b], xy[c]) <= 0:
                continue                      # reflex or flat corner: not an ear
            if any(_inside(xy[k], xy[a], xy[b], xy[c]) for k in left if k not in (a, b, c)):
                continue
            out.append((a, b, c))
            left.pop(j)
            break
        else:
            out.extend((left[0], left[k], left[k + 1]) for k in range(1, len(left) - 1))
            return np.array(out, np.int64)
    out.append(tuple(left))
    return np.array(out, np.int64)


def _cross2(a, b, c) -> float:
    return float((b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]))


def _inside(q, a, b, c) -> bool:
    """q in the closed triangle abc (counter-clockwise)."""
    return _cross2(a, b, q) >= 0 and _cross2(b, c, q) >= 0 and _cross2(c, a, q) >= 0


def polygon_edge_check(faces: PolygonFaces, source: str) -> None:
    """Non-manifold edges (more than two faces) and neighbours that traverse an edge in the same
    direction, named by the ORIGINAL faces (the triangle checks name triangles)."""
    o = faces.offsets
    idx = faces.indices
    nxt = idx.copy()
    nxt[:-1] = idx[1:]
    nxt[o[1:] - 1] = idx[o[:-1]]                     # each face closes on its first vertex
    face_of = np.repeat(np.arange(len(faces.counts)), faces.counts)
    paired_half_edges(np.stack([idx, nxt], 1), face_of, source)
