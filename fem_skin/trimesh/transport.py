"""Transport (unfolding) walk over a triangle mesh: the intrinsic straight line, as geometry-central's
traceGeodesic (skin-sliding reference §6).

The 3D drive d is projected once, into the start face's plane: its direction and length there fix the
walk. Across each edge the remaining direction is carried by the rotation about the shared edge that
takes one face onto the other (equivalently: unfold the next face into the current plane and go on
straight), so on a developable mesh the end point is the unfolded straight line exactly, whatever the
angle at which the walk crosses a fold. Stops: INSIDE (length used up), BOUNDARY (exit edge without a
neighbour), DEGENERATE, MAX_ITERS, NONFINITE (codes of ``fem_skin.trimesh.barycentric``). There is no crease rule:
a straight line crosses a concave fold and may revisit faces.

Vertex and edge starts, and vertex hits mid-walk, leave at t = 0 through the edge the direction
points across and rotate around the vertex by unfolding (clamp-and-nudge, reference §7): directions
are measured in the start face, not by the normalised vertex angle of Polthier–Schmies. A line
exactly through a vertex passes it on its left (the tie rule of ``fem_skin.trimesh.barycentric``):
where the vertex has an angle defect the two sides unfold differently, and round-off must not pick.
"""
from __future__ import annotations

import numba
import numpy as np

import fem_skin.trimesh.numba_cache  # noqa: F401 - cache=True keyed on the sources inlined
from fem_skin.trimesh.barycentric import (BOUNDARY, DEFAULT_FACE_BUDGET_PER_FACE, DEGENERATE, ENDS_INSIDE,
                                          EPS_LEN, INSIDE, MAX_ITERS, NO_EXIT, WALK, AnchorWalker, WalkResult,
                                          advance_in_face, canonical_face_frame, chunk_bounds, cross_edge,
                                          denoised_barycentric_step, end_anchor, prepare_walk_inputs,
                                          start_anchor, vector_into_face_plane, walk_copies)


@numba.njit(cache=True)
def _rotate_across_edge(u, e, n_from, frame):
    """Carry the tangent u of the face with normal n_from onto the face of ``frame`` about the unit
    shared edge e: u = a e + b (e x n_from) -> a e + b (e x n_to) (both faces consistently oriented)."""
    nx = frame[1] * frame[5] - frame[2] * frame[4]
    ny = frame[2] * frame[3] - frame[0] * frame[5]
    nz = frame[0] * frame[4] - frame[1] * frame[3]
    mx = e[1] * n_from[2] - e[2] * n_from[1]
    my = e[2] * n_from[0] - e[0] * n_from[2]
    mz = e[0] * n_from[1] - e[1] * n_from[0]
    a = u[0] * e[0] + u[1] * e[1] + u[2] * e[2]
    b = u[0] * mx + u[1] * my + u[2] * mz
    u[0] = a * e[0] + b * (e[1] * nz - e[2] * ny)
    u[1] = a * e[1] + b * (e[2] * nx - e[0] * nz)
    u[2] = a * e[2] + b * (e[0] * ny - e[1] * nx)
    n_from[0], n_from[1], n_from[2] = nx, ny, nz


@numba.njit(cache=True)
def trace_one(X, faces, neighbors, f, beta, d, max_faces, frame, delta, u, e, n_prev):
    """Trace one anchor in place (beta is modified). Returns (face, stop, faces_crossed, length).
    u, e, n_prev: work arrays (3,): the unit 3D direction in the current face, the last crossed
    edge and the normal of the face it was crossed from."""
    if not canonical_face_frame(X, faces, f, frame):
        return f, DEGENERATE, 0, 0.0
    s0, s1 = vector_into_face_plane(frame, d)
    L = np.sqrt(s0 * s0 + s1 * s1)
    if not (L > EPS_LEN * frame[6]):
        return f, INSIDE, 0, 0.0
    for k in range(3):
        u[k] = (s0 * frame[k] + s1 * frame[3 + k]) / L
    ein = -1
    crossed = 0
    length = 0.0
    while True:
        if crossed > 0:
            if not canonical_face_frame(X, faces, f, frame):
                return f, DEGENERATE, crossed, length
            _rotate_across_edge(u, e, n_prev, frame)
        p0, p1 = vector_into_face_plane(frame, u)
        pn = np.sqrt(p0 * p0 + p1 * p1)
        s0, s1 = L * p0 / pn, L * p1 / pn
        denoised_barycentric_step(frame, s0, s1, delta)
        if ein >= 0 and delta[ein] < 0.0:  # grazing: the unfolded line enters this face, never leaves back
            delta[ein] = 0.0
        istar, t = advance_in_face(beta, delta, ein, 1.0)
        if istar == ENDS_INSIDE:
            return f, INSIDE, crossed, length + L
        if istar == NO_EXIT:
            return f, INSIDE, crossed, length
        length += t * L
        L -= t * L
        g = neighbors[f, istar]
        if g < 0:
            return f, BOUNDARY, crossed, length
        va, vb = faces[f, (istar + 1) % 3], faces[f, (istar + 2) % 3]
        el = 0.0
        for k in range(3):
            e[k] = X[vb, k] - X[va, k]
            el += e[k] * e[k]
        el = np.sqrt(el)
        for k in range(3):
            e[k] /= el
        n_prev[0] = frame[1] * frame[5] - frame[2] * frame[4]
        n_prev[1] = frame[2] * frame[3] - frame[0] * frame[5]
        n_prev[2] = frame[0] * frame[4] - frame[1] * frame[3]
        ein = cross_edge(faces, f, g, istar, beta)
        if ein < 0:
            return f, BOUNDARY, crossed, length
        f = g
        crossed += 1
        if crossed >= max_faces:
            return f, MAX_ITERS, crossed, length


@numba.njit(cache=True)
def _trace_step(X, faces, neighbors, vf_ptr, vf_idx, f, beta, d, flag, max_faces, stamp, tag, w):
    """``trace_one`` in the shape ``barycentric.walk_anchors`` drives (w: its scratch row; the
    incidence, flag and stamps are the ray walk's and unused here)."""
    return trace_one(X, faces, neighbors, f, beta, d, max_faces, w[0:9], w[15:18], w[18:21], w[21:24],
                     w[24:27])


NO_INCIDENCE = (np.zeros(1, np.int64), np.zeros(0, np.int64))


@numba.njit(cache=True, parallel=True)
def _trace_all(X, faces, neighbors, vf_ptr, vf_idx, flag, max_faces, face, bary, points, targets, normals, still,
              n_chunks, stamps, tag0, work, out_stop, out_crossed, out_length, failed):
    """Walk every anchor (face[a], bary[a]) by its drive (the transport trace, ``trace_one``), in place
    (the arguments: see ``fem_skin.trimesh.barycentric.start_anchor``; without ``normals`` rows every
    anchor is written back, as the array entry point ``trace`` returns them). Anchors are split into
    ``n_chunks`` contiguous chunks walked in parallel (each anchor on its own: the result is the same
    for any thread count); ``work`` (n_chunks, WORK) is the chunks' scratch, so a call allocates
    nothing."""
    in_place = normals.shape[0] > 0
    for c in numba.prange(n_chunks):
        for a in range(*chunk_bounds(c, face.shape[0], n_chunks)):
            if start_anchor(a, bary, points, targets, normals, still, out_stop, out_crossed, out_length, failed,
                            work[c]) == WALK:
                end_anchor(a, _trace_step(X, faces, neighbors, vf_ptr, vf_idx, face[a], work[c, 9:12], work[c, 12:15],
                                     flag, max_faces, stamps[c], tag0 + a + 1, work[c]),
                           face, bary, in_place, out_stop, out_crossed, out_length, failed, work[c])


def trace(X, faces, neighbors, start_face, start_bary, displacement, *,
          max_faces: int | None = None) -> WalkResult:
    """Trace every anchor (start_face[a], start_bary[a]) along the straight line given by the
    displacement[a] projected into its start face (same arguments as ``fem_skin.trimesh.raywalk.walk``)."""
    X, faces, neighbors, start_face, start_bary, disp = prepare_walk_inputs(
        X, faces, neighbors, start_face, start_bary, displacement)
    if max_faces is None:
        max_faces = DEFAULT_FACE_BUDGET_PER_FACE * len(faces)
    return walk_copies(_trace_all, X, faces, neighbors, *NO_INCIDENCE, False, max_faces, start_face,
                       start_bary, disp)


def anchor_walker(faces, neighbors, *, max_faces: int | None = None) -> AnchorWalker:
    """The trace of ``trace`` for anchor sets walked in place once per solve (``AnchorWalker.follow``)."""
    if max_faces is None:
        max_faces = DEFAULT_FACE_BUDGET_PER_FACE * len(faces)
    return AnchorWalker(_trace_all, faces, neighbors, NO_INCIDENCE, False, max_faces)
