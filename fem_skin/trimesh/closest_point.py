"""Closest point on a triangle mesh: the projection baseline for anchor updates.

The Brave / Finding Dory anchor update (skin-sliding reference §2, §8.6): each skin vertex is projected to
the closest point of the whole kinematic surface. It is global (fine for large motion) but jumps to the
wrong sheet at self-intersections, narrow gaps and sharp concave creases (reference §10) — the failure the
2D ray walk (fem_skin.trimesh.raywalk) removes. Results are anchors (face, barycentric) plus the distance.

Backends:

- ``"igl"``: ``igl.point_mesh_squared_distance`` (AABB tree; pip package ``libigl``), used when it imports;
- ``"kdtree"``: scipy ``cKDTree`` over face centroids with an exactness guarantee. With d_v the distance to
  the nearest mesh vertex and rho = max over faces of the centroid-to-corner distance, the closest face f*
  (closest point p*, distance d* <= d_v) has its centroid within |q - p*| + |p* - c_f*| <= d_v + rho of the
  query q, so the candidate set "centroids within d_v + rho" always contains it; every candidate gets the
  exact point-triangle distance.

Both backends report barycentrics from the same exact point-triangle kernel (Ericson, *Real-Time Collision
Detection* §5.1.5), clamped to the triangle and renormalised; zero-area faces are treated as their edges.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import chain

import numba
import numpy as np
from scipy.spatial import cKDTree

import fem_skin.trimesh.numba_cache  # noqa: F401 - cache=True keyed on the sources inlined

try:  # optional accelerated backend (pip package "libigl")
    import igl as _igl
except ImportError:  # the cKDTree path needs only scipy
    _igl = None

# --- tolerances -------------------------------------------------------------------------------------------
DEGENERATE_REL = 1e-14   # triangle treated as its edges when |ab x ac|^2 <= DEGENERATE_REL |ab|^2 |ac|^2
RADIUS_SLACK = 1e-9      # relative slack on the candidate radius d_v + rho (rounding in the tree query)


@dataclass
class ClosestPointResult:
    face: np.ndarray      # (n,) int64 closest face
    bary: np.ndarray      # (n, 3) barycentrics of the closest point in that face (>= 0, sum 1)
    distance: np.ndarray  # (n,) Euclidean distance from the query point
    point: np.ndarray     # (n, 3) the closest point itself


def has_igl() -> bool:
    return _igl is not None


@numba.njit(cache=True)
def closest_on_segment(p, a, b, ia, ib, out):
    """Closest point of segment ab to p; writes barycentric weights into out[ia], out[ib]; returns dist^2."""
    ab0, ab1, ab2 = b[0] - a[0], b[1] - a[1], b[2] - a[2]
    L2 = ab0 * ab0 + ab1 * ab1 + ab2 * ab2
    t = 0.0
    if L2 > 0.0:
        t = ((p[0] - a[0]) * ab0 + (p[1] - a[1]) * ab1 + (p[2] - a[2]) * ab2) / L2
        t = min(max(t, 0.0), 1.0)
    out[0] = out[1] = out[2] = 0.0
    out[ia] = 1.0 - t
    out[ib] += t
    x0, x1, x2 = a[0] + t * ab0 - p[0], a[1] + t * ab1 - p[1], a[2] + t * ab2 - p[2]
    return x0 * x0 + x1 * x1 + x2 * x2


@numba.njit(cache=True)
def closest_on_triangle(p, a, b, c, out):
    """Exact closest point of triangle abc to p (Ericson 5.1.5); barycentrics in out; returns dist^2."""
    ab = b - a
    ac = c - a
    nx = ab[1] * ac[2] - ab[2] * ac[1]
    ny = ab[2] * ac[0] - ab[0] * ac[2]
    nz = ab[0] * ac[1] - ab[1] * ac[0]
    if nx * nx + ny * ny + nz * nz <= DEGENERATE_REL * np.dot(ab, ab) * np.dot(ac, ac):
        # zero-area face: the closest of its three edges
        tmp = np.empty(3)
        best = closest_on_segment(p, a, b, 0, 1, out)
        d2 = closest_on_segment(p, b, c, 1, 2, tmp)
        if d2 < best:
            best = d2
            out[:] = tmp
        d2 = closest_on_segment(p, c, a, 2, 0, tmp)
        if d2 < best:
            best = d2
            out[:] = tmp
        return best
    ap = p - a
    d1 = np.dot(ab, ap)
    d2 = np.dot(ac, ap)
    u, v, w = 1.0, 0.0, 0.0
    if d1 <= 0.0 and d2 <= 0.0:
        u, v, w = 1.0, 0.0, 0.0                                   # vertex a
    else:
        bp = p - b
        d3 = np.dot(ab, bp)
        d4 = np.dot(ac, bp)
        cp = p - c
        d5 = np.dot(ab, cp)
        d6 = np.dot(ac, cp)
        vc = d1 * d4 - d3 * d2
        vb = d5 * d2 - d1 * d6
        va = d3 * d6 - d5 * d4
        if d3 >= 0.0 and d4 <= d3:
            u, v, w = 0.0, 1.0, 0.0                               # vertex b
        elif vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
            t = d1 / (d1 - d3)                                    # edge ab
            u, v, w = 1.0 - t, t, 0.0
        elif d6 >= 0.0 and d5 <= d6:
            u, v, w = 0.0, 0.0, 1.0                               # vertex c
        elif vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
            t = d2 / (d2 - d6)                                    # edge ac
            u, v, w = 1.0 - t, 0.0, t
        elif va <= 0.0 and (d4 - d3) >= 0.0 and (d5 - d6) >= 0.0:
            t = (d4 - d3) / ((d4 - d3) + (d5 - d6))               # edge bc
            u, v, w = 0.0, 1.0 - t, t
        else:
            den = 1.0 / (va + vb + vc)                            # face interior
            v = vb * den
            w = vc * den
            u = 1.0 - v - w
    u, v, w = max(u, 0.0), max(v, 0.0), max(w, 0.0)
    s = u + v + w
    out[0], out[1], out[2] = u / s, v / s, w / s
    q0 = out[0] * a[0] + out[1] * b[0] + out[2] * c[0] - p[0]
    q1 = out[0] * a[1] + out[1] * b[1] + out[2] * c[1] - p[1]
    q2 = out[0] * a[2] + out[1] * b[2] + out[2] * c[2] - p[2]
    return q0 * q0 + q1 * q1 + q2 * q2


@numba.njit(cache=True)
def _best_of_candidates(X, faces, P, ptr, idx, out_face, out_bary, out_d2):
    tmp = np.empty(3)
    for q in range(P.shape[0]):
        best = np.inf
        for k in range(ptr[q], ptr[q + 1]):
            f = idx[k]
            d2 = closest_on_triangle(P[q], X[faces[f, 0]], X[faces[f, 1]], X[faces[f, 2]], tmp)
            if d2 < best:
                best = d2
                out_face[q] = f
                out_bary[q, 0], out_bary[q, 1], out_bary[q, 2] = tmp[0], tmp[1], tmp[2]
        out_d2[q] = best


class ClosestPointIndex:
    """Spatial index of one frame of a triangle mesh for repeated closest-point queries."""

    def __init__(self, X, faces, backend: str = "auto", used: np.ndarray | None = None):
        """``used``: the vertices that faces reference (``np.unique(faces)``), for callers that
        index every frame of one topology (built here if not given)."""
        self.X = np.ascontiguousarray(X, dtype=np.float64)
        self.faces = np.ascontiguousarray(faces, dtype=np.int64)
        if backend == "auto":
            backend = "igl" if _igl is not None else "kdtree"
        if backend == "igl" and _igl is None:
            raise ImportError("closest_point backend 'igl' needs the pip package 'libigl'")
        if backend not in ("igl", "kdtree"):
            raise ValueError(f"unknown closest_point backend {backend!r}")
        self.backend = backend
        if backend == "kdtree":
            if used is None:
                used = np.unique(self.faces)  # unreferenced vertices are not on the surface
            self._used = used
            self._vertex_tree = cKDTree(self.X[used])
            tri = self.X[self.faces]
            centroids = tri.mean(axis=1)
            self._centroid_tree = cKDTree(centroids)
            self._rho = float(np.max(np.linalg.norm(tri - centroids[:, None, :], axis=-1)))

    def query(self, points) -> ClosestPointResult:
        P = np.ascontiguousarray(np.atleast_2d(points), dtype=np.float64)
        n = len(P)
        face = np.empty(n, np.int64)
        bary = np.empty((n, 3))
        d2 = np.empty(n)
        if self.backend == "igl":
            _, I, C = _igl.point_mesh_squared_distance(P, self.X, self.faces)
            # barycentrics of igl's foot point C from the exact kernel (C lies on face I)
            ptr = np.arange(n + 1, dtype=np.int64)
            _best_of_candidates(self.X, self.faces, np.ascontiguousarray(C, dtype=np.float64), ptr,
                                np.ascontiguousarray(I, dtype=np.int64), face, bary, d2)
        else:
            dv, _ = self._vertex_tree.query(P)
            radius = (dv + self._rho) * (1.0 + RADIUS_SLACK) + RADIUS_SLACK * self._rho
            cand = self._centroid_tree.query_ball_point(P, radius, return_sorted=False)
            lengths = np.fromiter(map(len, cand), dtype=np.int64, count=n)
            ptr = np.zeros(n + 1, dtype=np.int64)
            np.cumsum(lengths, out=ptr[1:])
            idx = np.fromiter(chain.from_iterable(cand), dtype=np.int64, count=int(ptr[-1]))
            _best_of_candidates(self.X, self.faces, P, ptr, idx, face, bary, d2)
        foot = np.einsum("ni,nij->nj", bary, self.X[self.faces[face]])
        return ClosestPointResult(face, bary, np.linalg.norm(foot - P, axis=1), foot)


def closest_among(X, faces, points, ptr, candidates) -> ClosestPointResult:
    """Closest point of each query point among its own candidate faces
    (CSR: candidates[ptr[i]:ptr[i+1]] for point i), e.g. the faces a few rings around an anchor."""
    X = np.ascontiguousarray(X, dtype=np.float64)
    faces = np.ascontiguousarray(faces, dtype=np.int64)
    P = np.ascontiguousarray(np.atleast_2d(points), dtype=np.float64)
    n = len(P)
    face, bary, d2 = np.empty(n, np.int64), np.empty((n, 3)), np.empty(n)
    _best_of_candidates(X, faces, P, np.asarray(ptr, np.int64), np.asarray(candidates, np.int64),
                        face, bary, d2)
    foot = np.einsum("ni,nij->nj", bary, X[faces[face]])
    return ClosestPointResult(face, bary, np.linalg.norm(foot - P, axis=1), foot)


def closest_point(X, faces, points, backend: str = "auto") -> ClosestPointResult:
    """Closest point on the mesh (X, faces) for each query point: (face, bary, distance, point)."""
    return ClosestPointIndex(X, faces, backend).query(points)
