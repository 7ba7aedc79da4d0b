"""Re-projected 2D ray walk over a triangle mesh, with the crease rule (I2 skin-sliding anchor update).

Source: the Incredibles 2 talk's "2D Ray-Tracing for Sliding" (Kautzman, Cameron, Kim 2018; seed text) and
its specification in the skin-sliding reference, §4 (QR face frame), §5.2 (algorithm, steps 0-13 quoted
below as "step k"), §7 (robustness rules). The algorithm is a reconstruction; tolerances and stop rules are
design choices named here once.

Each anchor (face f, barycentrics beta) is moved by a 3D displacement d (mode D). In every face the
remaining motion is *re-projected* into that face's plane (Q_f^T d), stepped in barycentric coordinates,
and carried across an exit edge by copying the barycentrics of the two shared vertices (no 3D
re-projection, so no drift). Stops:

- INSIDE      the step ended inside a face (normal end);
- BOUNDARY    the exit edge has no neighbour; the anchor is on that edge at the exact crossing point;
- CREASE      the re-projected direction points back through the entry edge (ping-pong across a sharp
              fold, step 6), or the next face was already visited (step 11); the anchor is on the edge;
              also when the drive is normal to a face reached mid-walk (a quarter turn, reference §5.3);
- DEGENERATE  the current face is (numerically) zero-area: the anchor is returned unchanged, never NaN;
- MAX_ITERS   the face budget was used up;
- NONFINITE   the start barycentrics or the displacement hold NaN or inf: the anchor is returned
              unchanged (the caller counts it; it is not a normal end).

What counts as a crease (step 6). The drive re-projected into a face includes its component
normal to the start face (the skin's normal offset); across a shallow convex edge that component
alone can tilt a direction that grazes the edge back through it, although the skin's tangential
motion crosses it. The walk therefore stops with CREASE only when the *tangential* part of the
drive in the caller's start face, re-projected here, also points back (a fold that reverses the
motion); otherwise the backward tilt is the normal offset seen over a ridge, and the step slides
along the entry edge (the 1D projection onto the ridge edge, reference §5.3) and goes on.

Two variants of mode D:

- ``preserve_length=False``: the remaining 3D displacement is scaled by (1 - t) at each exit (§5.2 step 9).
  Where the walk crosses a bent edge the re-projection foreshortens the step, so it falls short of the
  unfolded straight line.
- ``preserve_length=True`` (DEFAULT): keep the unit 3D direction d/|d| and the remaining 2D length L
  (initially |Q_f0^T d|, the tangential length in the caller's start face f0); in each face step L along
  normalize(Q_f^T d_hat) and subtract the 2D length travelled (§5.3). When the drive is perpendicular to a
  fold line (or to the generators of a cylinder) the re-projected direction stays perpendicular to it, so
  the walk reproduces the unfolded straight line / exact geodesic. The tests (test_raywalk.py) show it
  exact to 1e-12 across folds and cylinders where the scaled variant misses by O(1 - cos(angle)) of the
  step; on flat regions both variants are identical. The crease rule is unchanged (it depends on the
  direction only), so it is the default.

Vertex starts (step 0) choose the incident face whose wedge contains the re-projected direction (a
drive exactly along an edge belongs to the face on the edge's left; of equal scores the first face
wins: the tie rules of ``fem_skin.trimesh.barycentric``); when no wedge contains it (the normal
offset tilts it out of every incident face: a ridge through the vertex), the walk slides along the
incident edge most aligned with the drive, by the drive's component along it, so a vertex start
never sticks at zero length. Edge starts and mid-walk vertex hits are handled by exiting at t = 0
(clamp-and-nudge, reference §5.3/§7), a vertex passed on the line's left.
"""

from __future__ import annotations

import numba
import numpy as np

import fem_skin.trimesh.numba_cache  # noqa: F401 - cache=True keyed on the sources inlined
from fem_skin.trimesh.barycentric import (BOUNDARY, CREASE, DEFAULT_FACE_BUDGET_PER_FACE, DEGENERATE,
    ENDS_INSIDE, EPS_BARY, EPS_DELTA, EPS_LEN, INSIDE, MAX_ITERS, NO_EXIT, NONFINITE, WALK, AnchorWalker,
    WalkResult, advance_in_face, anchor_points, canonical_face_frame, cartesian_step_to_barycentric,
    chunk_bounds, cross_edge, denoised_barycentric_step, edge_direction_2d, end_anchor, prepare_walk_inputs,
    start_anchor, vector_into_face_plane, walk_copies)
from fem_skin.trimesh.topology import vertex_face_incidence

# --- tolerances of the walk's own stop rules (all relative, dimensionless; the shared ones are
# in fem_skin.trimesh.barycentric) -----------------------------------------------------------
EPS_GRAZE = 1e-9      # delta on the entry edge in [-EPS_GRAZE*max|delta|, 0): grazing, slide along the edge
EPS_NORMAL = 1e-12    # |Q_f^T d_hat| below this: the drive is normal to the face (no tangential direction)
T_MAX = 1.0           # the exact exit fraction is kept (no 1 - 1e-9 shortening) so that straight-line
                      # endpoints stay exact; progress past vertices is guaranteed by steps 11 and 13.


@numba.njit(cache=True)
def local_corner(faces, g, v):
    j = 0
    while faces[g, j] != v:
        j += 1
    return j


# wedge ranks (step 0), compared before the scores: a face containing the re-projected drive, one
# with the drive exactly along its edge (v, v+2) (it lies on that face's right, so by the left-shift
# tie rule it belongs to the face on the edge's other side), one the drive points out of
WEDGE_CONTAINS = 2
WEDGE_RIGHT_EDGE = 1
WEDGE_OUTSIDE = 0
EPS_WEDGE_TIE = 1e-12  # scores (or edge alignments) of one rank closer than this tie: the first face wins


@numba.njit(cache=True)
def wedge_score(frame, drive, j, delta):
    """(rank, score) of the wedge at local corner j of the face of ``frame`` for the re-projected drive:
    score = min of the two other corners' barycentric rates over max|rate| (>= 0 inside, exactly 0 on
    an edge: components of round-off size are zeroed first); rank as above. A drive normal to the
    face is outside with score -inf."""
    s0, s1 = vector_into_face_plane(frame, drive)
    scale = denoised_barycentric_step(frame, s0, s1, delta)
    if not (scale > 0.0):
        return WEDGE_OUTSIDE, -np.inf
    a, b = delta[(j + 1) % 3] / scale, delta[(j + 2) % 3] / scale
    if a == 0.0 and b > 0.0:
        return WEDGE_RIGHT_EDGE, 0.0
    score = min(a, b)
    return (WEDGE_CONTAINS if score >= 0.0 else WEDGE_OUTSIDE), score


@numba.njit(cache=True)
def choose_wedge_at_vertex(X, faces, vf_ptr, vf_idx, v, drive, frame, delta):
    """Step 0: among faces incident to vertex v, the one whose wedge best contains the re-projected drive.

    Best by ``wedge_score``: rank first, then score. Faces are tried in the incidence order (by face
    index); a later face of the same rank wins only by more than EPS_WEDGE_TIE, so equal scores (a
    symmetric fan) never depend on round-off. Returns (face, local index of v, rank), or
    (-1, -1, WEDGE_OUTSIDE) when every incident face is degenerate.
    """
    best_f, best_j, best_rank, best = -1, -1, WEDGE_OUTSIDE, -np.inf
    for k in range(vf_ptr[v], vf_ptr[v + 1]):
        g = vf_idx[k]
        if not canonical_face_frame(X, faces, g, frame):
            continue
        j = local_corner(faces, g, v)
        rank, score = wedge_score(frame, drive, j, delta)
        if best_f < 0 or rank > best_rank or (rank == best_rank and score > best + EPS_WEDGE_TIE):
            best_f, best_j, best_rank, best = g, j, rank, score
    return best_f, best_j, best_rank


@numba.njit(cache=True)
def best_edge_at_vertex(X, faces, vf_ptr, vf_idx, v, d, frame):
    """Step 0 fallback: the incident face and edge v -> w most aligned with the 3D drive d.

    Returns (face, local index of v, d . e_hat, e_hat (3,)) with e_hat the unit 3D edge direction;
    face -1 when no incident face is usable. Alignments within EPS_WEDGE_TIE |d| are a tie: the first
    face (by index) wins.
    """
    dn = np.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
    best_f, best_j, best_c = -1, -1, -np.inf
    best_e = np.zeros(3)
    for k in range(vf_ptr[v], vf_ptr[v + 1]):
        g = vf_idx[k]
        if not canonical_face_frame(X, faces, g, frame):
            continue
        j = local_corner(faces, g, v)
        for w in (faces[g, (j + 1) % 3], faces[g, (j + 2) % 3]):
            ex, ey, ez = X[w, 0] - X[v, 0], X[w, 1] - X[v, 1], X[w, 2] - X[v, 2]
            el = np.sqrt(ex * ex + ey * ey + ez * ez)
            c = (d[0] * ex + d[1] * ey + d[2] * ez) / el
            if best_f < 0 or c > best_c + EPS_WEDGE_TIE * dn:
                best_f, best_j, best_c = g, j, c
                best_e[0], best_e[1], best_e[2] = ex / el, ey / el, ez / el
    return best_f, best_j, best_c, best_e


@numba.njit(cache=True)
def walk_one(X, faces, neighbors, vf_ptr, vf_idx, f, beta, d, preserve_length, max_faces,
             stamp, tag, frame, delta, dhat, drem, utan, tdelta):
    """Walk a single anchor in place (beta is modified). Returns (face, stop, faces_crossed, length).

    dhat, drem, utan, tdelta: work arrays (3,) for the unit drive direction, the remaining displacement,
    the unit drive's tangential part in the start face and the crease test's barycentric step.
    """
    dn = np.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
    if not (dn > 0.0):
        return f, INSIDE, 0, 0.0
    for k in range(3):
        dhat[k] = d[k] / dn
        drem[k] = d[k]
    # the caller's start face: its tangential drive (crease test, vertex fallback) and length
    if not canonical_face_frame(X, faces, f, frame):
        return f, DEGENERATE, 0, 0.0
    p0, p1 = vector_into_face_plane(frame, dhat)
    for k in range(3):
        utan[k] = p0 * frame[k] + p1 * frame[3 + k]
    L = np.sqrt(p0 * p0 + p1 * p1) * dn if preserve_length else -1.0
    # step 0: start on a vertex -> pick the incident face whose wedge contains the direction
    nzero = 0
    vloc = -1
    for i in range(3):
        if beta[i] <= EPS_BARY:
            nzero += 1
        else:
            vloc = i
    fresh = True          # frame holds face f's frame (the start face's, computed above)
    if nzero >= 2 and vf_ptr.shape[0] > 1:
        fresh = False     # the wedge search overwrites it
        v = faces[f, vloc]
        g, j, rank = choose_wedge_at_vertex(X, faces, vf_ptr, vf_idx, v, d, frame, delta)
        if rank == WEDGE_OUTSIDE:
            # no wedge contains the re-projected drive (the normal offset tilts it out of every
            # face: a ridge through v); like the mid-walk ridge slide, move along the incident edge
            # by the drive's component along it (the 1D projection onto that edge)
            g, j, c, e3 = best_edge_at_vertex(X, faces, vf_ptr, vf_idx, v, d, frame)
            if g >= 0 and not (c > EPS_DELTA * dn):  # no motion along any edge (to round-off)
                return f, INSIDE, 0, 0.0
            if g >= 0:
                for k in range(3):
                    dhat[k] = e3[k]
                    drem[k] = c * e3[k]
                if preserve_length:
                    L = c
        if g >= 0:
            f = g
            beta[0] = beta[1] = beta[2] = 0.0
            beta[j] = 1.0
    ein = -1
    stamp[f] = tag
    crossed = 0
    length = 0.0
    while True:
        # step 2: frame (the start face's is already there on the first step)
        if not fresh and not canonical_face_frame(X, faces, f, frame):
            return f, DEGENERATE, crossed, length
        fresh = False
        # step 3: 2D step
        if preserve_length:
            p0, p1 = vector_into_face_plane(frame, dhat)
            pn = np.sqrt(p0 * p0 + p1 * p1)
            if L <= EPS_LEN * frame[6]:
                return f, INSIDE, crossed, length
            if pn <= EPS_NORMAL:  # drive normal to this face, reached mid-walk: quarter turn
                return f, CREASE, crossed, length
            s0, s1 = L * p0 / pn, L * p1 / pn
        else:
            s0, s1 = vector_into_face_plane(frame, drem)
        slen = np.sqrt(s0 * s0 + s1 * s1)
        if slen <= EPS_LEN * frame[6]:
            return f, INSIDE, crossed, length
        # step 4: barycentric step
        scale = denoised_barycentric_step(frame, s0, s1, delta)
        # step 6: immediate crease test / grazing along the entry edge
        if ein >= 0:
            if delta[ein] < -EPS_GRAZE * scale:
                # a crease only if the tangential motion reverses too (see the module docstring)
                t0, t1 = vector_into_face_plane(frame, utan)
                cartesian_step_to_barycentric(frame, t0, t1, tdelta)
                tscale = max(abs(tdelta[0]), abs(tdelta[1]), abs(tdelta[2]))
                if not (tscale > 0.0) or tdelta[ein] < -EPS_GRAZE * tscale:
                    return f, CREASE, crossed, length
                # normal offset over a ridge: slide along the entry edge by the along-edge component
                ex, ey = edge_direction_2d(frame, ein)
                c = s0 * ex + s1 * ey
                s0, s1 = c * ex, c * ey
                slen = abs(c)
                sign = 1.0 if c >= 0.0 else -1.0
                for k in range(3):
                    e3 = ex * frame[k] + ey * frame[3 + k]
                    dhat[k] = sign * e3
                    drem[k] = c * e3
                if preserve_length:
                    L = slen
                if slen <= EPS_LEN * frame[6]:
                    return f, INSIDE, crossed, length
                scale = denoised_barycentric_step(frame, s0, s1, delta)
            if delta[ein] < 0.0:
                delta[ein] = 0.0
        # steps 5, 7, 8: end inside, or advance onto the exit edge
        istar, t = advance_in_face(beta, delta, ein, T_MAX)
        if istar == ENDS_INSIDE:
            return f, INSIDE, crossed, length + slen
        if istar == NO_EXIT:  # stop in place rather than guess
            return f, INSIDE, crossed, length
        length += t * slen
        # step 9: update the drive
        if preserve_length:
            L = L - t * slen
        else:
            for k in range(3):
                drem[k] *= (1.0 - t)
        # step 10: boundary
        g = neighbors[f, istar]
        if g < 0:
            return f, BOUNDARY, crossed, length
        # step 11: face repeat
        if stamp[g] == tag:
            return f, CREASE, crossed, length
        # step 12: cross the edge by copying the shared vertices' barycentrics
        ein = cross_edge(faces, f, g, istar, beta)
        if ein < 0:  # adjacency does not match the faces: treat the edge as a boundary
            return f, BOUNDARY, crossed, length
        f = g
        stamp[g] = tag
        crossed += 1
        # step 13: budget
        if crossed >= max_faces:
            return f, MAX_ITERS, crossed, length


@numba.njit(cache=True)
def _walk_step(X, faces, neighbors, vf_ptr, vf_idx, f, beta, d, preserve_length, max_faces, stamp, tag, w):
    """``walk_one`` in the shape ``barycentric.walk_anchors`` drives (w: its scratch row)."""
    return walk_one(X, faces, neighbors, vf_ptr, vf_idx, f, beta, d, preserve_length, max_faces, stamp, tag,
                    w[0:9], w[15:18], w[18:21], w[21:24], w[24:27], w[27:30])


@numba.njit(cache=True, parallel=True)
def _walk_all(X, faces, neighbors, vf_ptr, vf_idx, flag, max_faces, face, bary, points, targets, normals, still,
             n_chunks, stamps, tag0, work, out_stop, out_crossed, out_length, failed):
    """Walk every anchor (face[a], bary[a]) by its drive (the ray walk, ``walk_one``), in place (the
    arguments: see ``fem_skin.trimesh.barycentric.start_anchor``; without ``normals`` rows every anchor
    is written back, as the array entry point ``walk`` returns them). Anchors are split into
    ``n_chunks`` contiguous chunks walked in parallel. Chunk c marks the faces walk a visits with the
    tag ``tag0 + a + 1`` in its own row ``stamps[c]`` (face-repeat, the crease rule), so the rows need
    no clearing between calls as long as each call's ``tag0`` is past the last call's tags, and no
    anchor ever sees another's marks: the result is the same for any thread count; ``work`` (n_chunks,
    WORK) is the chunks' scratch, so a call allocates nothing."""
    in_place = normals.shape[0] > 0
    for c in numba.prange(n_chunks):
        for a in range(*chunk_bounds(c, face.shape[0], n_chunks)):
            if start_anchor(a, bary, points, targets, normals, still, out_stop, out_crossed, out_length, failed,
                            work[c]) == WALK:
                end_anchor(a, _walk_step(X, faces, neighbors, vf_ptr, vf_idx, face[a], work[c, 9:12], work[c, 12:15],
                                     flag, max_faces, stamps[c], tag0 + a + 1, work[c]),
                           face, bary, in_place, out_stop, out_crossed, out_length, failed, work[c])


def walk(X, faces, neighbors, start_face, start_bary, displacement, *, preserve_length: bool = True,
         max_faces: int | None = None, incidence: tuple[np.ndarray, np.ndarray] | None = None
         ) -> WalkResult:
    """Walk every anchor (start_face[a], start_bary[a]) over the mesh by the 3D displacement[a].

    X (nv, 3) positions of the current frame; faces (nf, 3); neighbors (nf, 3) from
    ``fem_skin.trimesh.surface.face_neighbors`` (neighbors[f, i] across the edge opposite vertex i, -1 boundary).
    ``max_faces``: edges one walk may cross (default 10 * nf). ``incidence``: the
    ``vertex_face_incidence`` of ``faces``, for callers that walk the same topology every frame
    (built here, only when some anchor starts on a vertex, if not given).
    """
    X, faces, neighbors, start_face, start_bary, disp = prepare_walk_inputs(
        X, faces, neighbors, start_face, start_bary, displacement)
    if max_faces is None:
        max_faces = DEFAULT_FACE_BUDGET_PER_FACE * len(faces)
    at_vertex = np.count_nonzero(start_bary <= EPS_BARY, axis=1) >= 2
    if incidence is not None:
        vf_ptr, vf_idx = incidence
    elif np.any(at_vertex):
        vf_ptr, vf_idx = vertex_face_incidence(faces, len(X))
    else:  # step 0 is only needed for vertex starts; skip building the incidence otherwise
        vf_ptr, vf_idx = np.zeros(1, np.int64), np.zeros(0, np.int64)
    return walk_copies(_walk_all, X, faces, neighbors, vf_ptr, vf_idx, bool(preserve_length), max_faces,
                       start_face, start_bary, disp)


def anchor_walker(faces, neighbors, incidence, *, preserve_length: bool = True,
                  max_faces: int | None = None) -> AnchorWalker:
    """The walk of ``walk`` for anchor sets walked in place once per solve (``AnchorWalker.follow``)."""
    if max_faces is None:
        max_faces = DEFAULT_FACE_BUDGET_PER_FACE * len(faces)
    return AnchorWalker(_walk_all, faces, neighbors, incidence, bool(preserve_length), max_faces)


def walk_to(X, faces, neighbors, start_face, start_bary, targets, **kwargs) -> WalkResult:
    """Mode D with displacement = targets - S(anchor): walk each anchor toward its (off-surface) target."""
    start_face = np.atleast_1d(start_face)
    start_bary = np.atleast_2d(start_bary)
    disp = np.atleast_2d(targets) - anchor_points(X, faces, start_face, start_bary)
    return walk(X, faces, neighbors, start_face, start_bary, disp, **kwargs)
