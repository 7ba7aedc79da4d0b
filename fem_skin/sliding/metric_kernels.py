"""Compiled loops behind the anchor metrics (``fem_skin.sliding.metrics``).

Why compiled: the metrics run on every anchor (28.5k on the raccoon skin) after every solve;
numpy's versions gathered (n, 3, 3) triangles several times and ran a whole-graph shortest-path
search per sampled jump. These walk only what they need: one pass over the anchors, and
breadth-first searches on the dual graph that stop at their target or ring.
"""
from __future__ import annotations

import numba
import numpy as np

import fem_skin.trimesh.numba_cache  # noqa: F401 - cache=True keyed on the sources inlined


@numba.njit(cache=True, inline="always")
def _point(X, faces, f, b, out):
    i, j, k = faces[f, 0], faces[f, 1], faces[f, 2]
    for c in range(3):
        out[c] = b[0] * X[i, c] + b[1] * X[j, c] + b[2] * X[k, c]


@numba.njit(cache=True, inline="always")
def _rest_length(X, X0, faces, f, t):
    """Length on X0 of the tangent t of face f of X (edge-basis least squares; metrics.rest_length)."""
    i, j, k = faces[f, 0], faces[f, 1], faces[f, 2]
    g00 = g01 = g11 = r0 = r1 = 0.0
    for c in range(3):
        e0, e1 = X[j, c] - X[i, c], X[k, c] - X[i, c]
        g00 += e0 * e0
        g01 += e0 * e1
        g11 += e1 * e1
        r0 += e0 * t[c]
        r1 += e1 * t[c]
    det = g00 * g11 - g01 * g01
    s = 0.0
    if det > 0:
        c0 = (g11 * r0 - g01 * r1) / det
        c1 = (g00 * r1 - g01 * r0) / det
        for c in range(3):
            v = (X0[j, c] - X0[i, c]) * c0 + (X0[k, c] - X0[i, c]) * c1
            s += v * v
    else:
        for c in range(3):
            s += t[c] * t[c]
    return np.sqrt(s)


@numba.njit(cache=True)
def anchor_jumps(X0, X, faces, old_face, old_bary, new_face, new_bary, x, p, n, h,
                 rest, jump_3d, drive, drive_rest):
    """Per anchor, in units of h: the rest-surface distance old → new anchor (``rest``), the 3D
    distance of the new anchor from the old anchor point p on X (``jump_3d``), and the tangential
    part of the skin point's offset x − p, in 3D (``drive``) and mapped to the rest surface
    through the old face (``drive_rest``)."""
    a0 = np.empty(3)
    a1 = np.empty(3)
    t = np.empty(3)
    for a in range(old_face.shape[0]):
        _point(X0, faces, new_face[a], new_bary[a], a0)
        _point(X0, faces, old_face[a], old_bary[a], a1)
        rest[a] = np.sqrt((a0[0] - a1[0]) ** 2 + (a0[1] - a1[1]) ** 2 + (a0[2] - a1[2]) ** 2) / h
        _point(X, faces, new_face[a], new_bary[a], a0)
        jump_3d[a] = np.sqrt((a0[0] - p[a, 0]) ** 2 + (a0[1] - p[a, 1]) ** 2 + (a0[2] - p[a, 2]) ** 2) / h
        dn = 0.0
        for c in range(3):
            t[c] = x[a, c] - p[a, c]
            dn += n[a, c] * t[c]
        for c in range(3):
            t[c] -= dn * n[a, c]
        drive[a] = np.sqrt(t[0] * t[0] + t[1] * t[1] + t[2] * t[2]) / h
        drive_rest[a] = _rest_length(X, X0, faces, old_face[a], t) / h


@numba.njit(cache=True)
def hops(indptr, indices, src, dst):
    """Dual-graph distance src[i] → dst[i] by a breadth-first search that stops at dst[i]
    (−1 when dst[i] is on another connected component)."""
    nf = indptr.shape[0] - 1
    seen = np.full(nf, -1, np.int64)          # the search that reached each face last
    dist = np.zeros(nf, np.int64)
    queue = np.empty(nf, np.int64)
    out = np.full(src.shape[0], -1, np.int64)
    for s in range(src.shape[0]):
        if src[s] == dst[s]:
            out[s] = 0
            continue
        head, tail = 0, 1
        queue[0] = src[s]
        seen[src[s]] = s
        dist[src[s]] = 0
        while head < tail and out[s] < 0:
            f = queue[head]
            head += 1
            for k in range(indptr[f], indptr[f + 1]):
                g = indices[k]
                if seen[g] != s:
                    seen[g] = s
                    dist[g] = dist[f] + 1
                    if g == dst[s]:
                        out[s] = dist[g]
                        break
                    queue[tail] = g
                    tail += 1
    return out


@numba.njit(cache=True)
def rings(indptr, indices, start, depth):
    """CSR (ptr, faces), sorted per row, of the faces within depth[i] hops of start[i]."""
    nf = indptr.shape[0] - 1
    seen = np.full(nf, -1, np.int64)
    dist = np.zeros(nf, np.int64)
    ptr = np.zeros(start.shape[0] + 1, np.int64)
    out = np.empty(max(16, 4 * start.shape[0]), np.int64)
    for s in range(start.shape[0]):
        lo = tail = ptr[s]
        if tail + nf > out.shape[0]:          # room for a whole mesh: grow the buffer
            grown = np.empty(2 * out.shape[0] + nf, np.int64)
            grown[:tail] = out[:tail]
            out = grown
        out[tail] = start[s]
        tail += 1
        seen[start[s]] = s
        dist[start[s]] = 0
        head = lo
        while head < tail:
            f = out[head]
            head += 1
            if dist[f] >= depth[s]:
                continue
            for k in range(indptr[f], indptr[f + 1]):
                g = indices[k]
                if seen[g] != s:
                    seen[g] = s
                    dist[g] = dist[f] + 1
                    out[tail] = g
                    tail += 1
        out[lo:tail] = np.sort(out[lo:tail])
        ptr[s + 1] = tail
    return ptr, out[:ptr[-1]].copy()


def compile_kernels() -> None:
    """Compile (or load from numba's cache) the kernels at set-up, not in the first frame."""
    X, F, i = np.zeros((3, 3)), np.array([[0, 1, 2]], np.int64), np.zeros(1, np.int64)
    b, v = np.full((1, 3), 1 / 3), np.zeros(1)
    anchor_jumps(X, X, F, i, b, i, b, np.zeros((1, 3)), np.zeros((1, 3)), np.zeros((1, 3)), 1.0, v, v, v, v)
    ptr = np.zeros(2, np.int64)
    hops(ptr, np.zeros(0, np.int64), i, i)
    rings(ptr, np.zeros(0, np.int64), i, i)
