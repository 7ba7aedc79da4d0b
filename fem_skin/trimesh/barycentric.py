"""Barycentric kernels shared by the surface walks (``raywalk``, ``transport``): the QR face frame,
2D <-> barycentric steps, advancing inside a face, crossing an edge, and what a walk returns.

One face frame for every walk (skin-sliding reference §4): Q (3x2, orthonormal) and R (2x2, upper
triangular) of the edge matrix [e1, e2], with the face's corners at v0 -> (0,0), v1 -> (R00, 0),
v2 -> (R01, R11). Tolerances are named once here; each walk's own stop rules live in its file.

Ties (issue 17). A walk meets exact ties whenever a mesh is regular: a start on a vertex or an edge,
a drive exactly along an edge, a line through a vertex. Which side round-off puts such an input on
depends on the CPU (numpy's SIMD kernels, FMA contraction), so no decision here reads the sign of
round-off: a value within its tolerance below is the tie itself, and a tie is resolved by one
symbolic rule, the same in every face and both walks: **the drive line is shifted infinitesimally to
its left** (in the face's own counter-clockwise orientation). A line through a vertex therefore
passes it on its left, leaving the face through the edge (k, k+1) at its corner k; a drive exactly
along an edge out of a vertex belongs to the face on the edge's left. The rule needs no geometry,
only the local corner order, so every machine takes the same decision.
"""
from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

import fem_skin.trimesh.numba_cache  # noqa: F401 - cache=True keyed on the sources inlined

# --- tolerances (all relative, dimensionless) ----------------------------------------------------------------
EPS_LEN = 1e-13       # a 2D step shorter than EPS_LEN * |e1| of the face is negligible -> INSIDE
EPS_BARY = 1e-12      # barycentric slack of the inside test (beta + delta >= -EPS_BARY), then clamp; it
                      # must exceed the round-off of a step that ends exactly on an edge or vertex (a
                      # few ulps of the positions, over the edge length: about 1e-14 on a 0.1 grid)
EPS_DELTA = 1e-13     # barycentric step components below EPS_DELTA * max|delta| are rounding noise -> 0
EPS_VERTEX = 1e-12    # an exit that leaves another barycentric within EPS_VERTEX of 0 passes a vertex
DEGEN_TAU = 1e-12     # face is degenerate when |R[1,1]| <= DEGEN_TAU * max(R[0,0], |e2|) (reference §4.6)
DEFAULT_FACE_BUDGET_PER_FACE = 10  # max_faces default: 10 * nFaces (reference §7)
MIN_CHUNK = 2048      # anchors per parallel chunk at least

# --- stop codes ---------------------------------------------------------------------------------------------
INSIDE = 0
BOUNDARY = 1
CREASE = 2
DEGENERATE = 3
MAX_ITERS = 4
NONFINITE = 5
STOP_NAMES = {INSIDE: "INSIDE", BOUNDARY: "BOUNDARY", CREASE: "CREASE", DEGENERATE: "DEGENERATE",
              MAX_ITERS: "MAX_ITERS", NONFINITE: "NONFINITE"}


@dataclass
class WalkResult:
    """End anchors and why each walk stopped (one entry per anchor)."""
    face: np.ndarray           # (n,) int64 end face
    bary: np.ndarray           # (n, 3) end barycentrics (>= 0, sum 1)
    stop: np.ndarray           # (n,) int8 stop code (INSIDE, BOUNDARY, CREASE, DEGENERATE, MAX_ITERS)
    faces_crossed: np.ndarray  # (n,) int64 number of edges crossed
    length: np.ndarray         # (n,) 2D length travelled over the surface

    def counts(self) -> dict:
        """Walk-health summary (reference §11): stops by kind, NaN count, faces crossed."""
        out = {f"{name.lower()}_stops": int(np.count_nonzero(self.stop == code))
               for code, name in STOP_NAMES.items()}
        out["nan"] = int(np.count_nonzero(~np.isfinite(self.bary).all(axis=1)))
        out["faces_crossed_total"] = int(self.faces_crossed.sum())
        out["faces_crossed_max"] = int(self.faces_crossed.max()) if len(self.faces_crossed) else 0
        return out

    def stop_names(self) -> list[str]:
        return [STOP_NAMES[int(s)] for s in self.stop]


# --- geometry helpers (numba) ----------------------------------------------------------------------------------

@numba.njit(cache=True)
def canonical_face_frame(X, faces, f, frame):
    """Thin QR of the edge matrix [e1, e2] of face f (reference §4).

    Writes frame = [q1(3), q2(3), R00, R01, R11] and returns False when the face is degenerate.
    Warning: bakes in the layout v0 -> (0,0), v1 -> (R00, 0), v2 -> (R01, R11).
    """
    a, b, c = faces[f, 0], faces[f, 1], faces[f, 2]
    e1x = X[b, 0] - X[a, 0]
    e1y = X[b, 1] - X[a, 1]
    e1z = X[b, 2] - X[a, 2]
    e2x = X[c, 0] - X[a, 0]
    e2y = X[c, 1] - X[a, 1]
    e2z = X[c, 2] - X[a, 2]
    r00 = np.sqrt(e1x * e1x + e1y * e1y + e1z * e1z)
    le2 = np.sqrt(e2x * e2x + e2y * e2y + e2z * e2z)
    if not (r00 > 0.0) or not (le2 > 0.0):
        return False
    q1x, q1y, q1z = e1x / r00, e1y / r00, e1z / r00
    r01 = q1x * e2x + q1y * e2y + q1z * e2z
    wx, wy, wz = e2x - r01 * q1x, e2y - r01 * q1y, e2z - r01 * q1z
    r11 = np.sqrt(wx * wx + wy * wy + wz * wz)
    if not (r11 > DEGEN_TAU * max(r00, le2)):
        return False
    frame[0], frame[1], frame[2] = q1x, q1y, q1z
    frame[3], frame[4], frame[5] = wx / r11, wy / r11, wz / r11
    frame[6], frame[7], frame[8] = r00, r01, r11
    return True


@numba.njit(cache=True)
def vector_into_face_plane(frame, v):
    """2D coordinates Q^T v of a 3D vector (its normal component is dropped)."""
    s0 = frame[0] * v[0] + frame[1] * v[1] + frame[2] * v[2]
    s1 = frame[3] * v[0] + frame[4] * v[1] + frame[5] * v[2]
    return s0, s1


@numba.njit(cache=True)
def cartesian_step_to_barycentric(frame, s0, s1, delta):
    """Barycentric displacement of a 2D step: back-substitute R (d1, d2) = s, d0 = -d1 - d2 (§4 item 4)."""
    d2 = s1 / frame[8]
    d1 = (s0 - frame[7] * d2) / frame[6]
    delta[0] = -d1 - d2
    delta[1] = d1
    delta[2] = d2


@numba.njit(cache=True)
def clamp_renormalise(beta):
    s = 0.0
    for i in range(3):
        if beta[i] < 0.0:
            beta[i] = 0.0
        s += beta[i]
    if s > 0.0:
        for i in range(3):
            beta[i] /= s
    else:
        beta[0] = beta[1] = beta[2] = 1.0 / 3.0


@numba.njit(cache=True)
def finite3(v):
    return np.isfinite(v[0]) and np.isfinite(v[1]) and np.isfinite(v[2])


@numba.njit(cache=True)
def corner_2d(frame, k):
    """2D position of local corner k in the face frame (v0 -> (0,0), v1 -> (R00,0), v2 -> (R01,R11))."""
    if k == 0:
        return 0.0, 0.0
    if k == 1:
        return frame[6], 0.0
    return frame[7], frame[8]


@numba.njit(cache=True)
def edge_direction_2d(frame, i):
    """Unit 2D direction of edge i (opposite corner i, from corner i+1 to corner i+2)."""
    ax, ay = corner_2d(frame, (i + 1) % 3)
    bx, by = corner_2d(frame, (i + 2) % 3)
    ex, ey = bx - ax, by - ay
    el = np.sqrt(ex * ex + ey * ey)
    return ex / el, ey / el


@numba.njit(cache=True)
def denoised_barycentric_step(frame, s0, s1, delta):
    """Step 4: barycentric step of the 2D step s, components of rounding size zeroed; returns max|delta|."""
    cartesian_step_to_barycentric(frame, s0, s1, delta)
    scale = max(abs(delta[0]), abs(delta[1]), abs(delta[2]))
    for i in range(3):
        if abs(delta[i]) < EPS_DELTA * scale:
            delta[i] = 0.0
    return scale


# advance_in_face results besides an exit edge index
ENDS_INSIDE = -1
NO_EXIT = -2


@numba.njit(cache=True)
def left_exit_at_vertex(k):
    """The edge a line through corner k leaves by when it passes the corner on its left: (k, k+1),
    the edge opposite corner k+2. Both edges at k are exits of the line there (their barycentrics
    reach 0 together); the line shifted to its left meets the one on its left side, and in a
    counter-clockwise face that is the edge towards corner k+1 (corner k+1 lies left of any line
    leaving the face at k)."""
    return (k + 2) % 3


@numba.njit(cache=True)
def advance_in_face(beta, delta, ein, t_max):
    """Steps 5, 7, 8: if beta + delta stays in the face, move there (ENDS_INSIDE, t = 1); otherwise
    move to the first edge (not the entry edge) the step leaves through and return (its index, t).
    When a second exit edge is reached at the same point (within EPS_VERTEX), the step passes a
    vertex: the point snaps onto it and leaves by ``left_exit_at_vertex``, whatever the round-off
    of the two crossing times. NO_EXIT (unreachable when sum(delta) = 0) leaves beta in place."""
    inside = True
    for i in range(3):
        if beta[i] + delta[i] < -EPS_BARY:
            inside = False
    if inside:
        for i in range(3):
            beta[i] += delta[i]
        clamp_renormalise(beta)
        return ENDS_INSIDE, 1.0
    istar = -1
    t = np.inf
    for i in range(3):
        if i != ein and delta[i] < 0.0:
            ti = -beta[i] / delta[i]
            if ti < t:
                t, istar = ti, i
    if istar < 0:
        clamp_renormalise(beta)
        return NO_EXIT, 0.0
    t = min(max(t, 0.0), t_max)
    for i in range(3):
        beta[i] += t * delta[i]
    beta[istar] = 0.0
    for j in range(3):
        if j != istar and j != ein and delta[j] < 0.0 and beta[j] <= EPS_VERTEX:
            beta[j] = 0.0
            istar = left_exit_at_vertex(3 - istar - j)
            break
    clamp_renormalise(beta)
    return istar, t


@numba.njit(cache=True)
def cross_edge(faces, f, g, istar, beta):
    """Step 12: express the point on edge istar of f in the neighbour g by copying the two shared
    vertices' barycentrics. Returns g's local index of the entry edge, or -1 if g does not share it."""
    va = faces[f, (istar + 1) % 3]
    vb = faces[f, (istar + 2) % 3]
    ja = -1
    jb = -1
    for j in range(3):
        if faces[g, j] == va:
            ja = j
        elif faces[g, j] == vb:
            jb = j
    if ja < 0 or jb < 0:
        return -1
    ba, bb = beta[(istar + 1) % 3], beta[(istar + 2) % 3]
    ein = 3 - ja - jb
    beta[ja] = ba
    beta[jb] = bb
    beta[ein] = 0.0
    return ein


def prepare_walk_inputs(X, faces, neighbors, start_face, start_bary, displacement):
    """Contiguous float64/int64 copies of a walk's inputs, with shapes and face indices checked."""
    X = np.ascontiguousarray(X, dtype=np.float64)
    faces = np.ascontiguousarray(faces, dtype=np.int64)
    neighbors = np.ascontiguousarray(neighbors, dtype=np.int64)
    start_face = np.ascontiguousarray(np.atleast_1d(start_face), dtype=np.int64)
    start_bary = np.ascontiguousarray(np.atleast_2d(start_bary), dtype=np.float64)
    disp = np.ascontiguousarray(np.atleast_2d(displacement), dtype=np.float64)
    n = len(start_face)
    if start_bary.shape != (n, 3) or disp.shape != (n, 3):
        raise ValueError(f"walk: start_bary {start_bary.shape} and displacement {disp.shape} "
                         f"must be ({n}, 3)")
    if neighbors.shape != faces.shape:
        raise ValueError(f"walk: neighbors {neighbors.shape} must match faces {faces.shape}")
    if n and (start_face.min() < 0 or start_face.max() >= len(faces)):
        raise ValueError("walk: start_face out of range")
    return X, faces, neighbors, start_face, start_bary, disp


def chunk_count(n: int) -> int:
    """Parallel chunks for n anchors: one per thread, none of fewer than MIN_CHUNK (thread start-up)."""
    return max(1, min(numba.get_num_threads(), n // MIN_CHUNK))


# --- what both walk drivers do per anchor ------------------------------------------------------------------
# The drivers (``raywalk._walk_all``, ``transport._trace_all``) are a chunk loop each around the same two
# steps, ``start_anchor`` and ``end_anchor``, with their own walk between. One driver taking the walk as a
# numba function does not cache in numba 0.56 (measured): as an argument, the function sits in the cache
# index's key and a later process fails to save the index ("underlying object has vanished"); as a
# closure constant, every process misses the cache and compiles the parallel driver again (30 s loaded).
# Scratch per chunk: a face frame (9), the walked barycentrics (3), the drive (3) and six 3-vectors for
# the walk's own work arrays (``raywalk._walk_step``, ``transport._trace_step``).
WORK = 33
WALK = 0              # start_anchor: walk this anchor
STILL = 1             # its drive is round-off along the surface: not walked, not renormalised
NOT_FINITE = 2        # its barycentrics or its drive are not finite


@numba.njit(cache=True)
def chunk_bounds(c, n, n_chunks):
    """The anchors of chunk c of n_chunks contiguous chunks of n."""
    per = (n + n_chunks - 1) // n_chunks
    return c * per, min(n, (c + 1) * per)


@numba.njit(cache=True)
def start_anchor(a, bary, points, targets, normals, still, out_stop, out_crossed, out_length, failed, w):
    """Anchor a's drive into w[12:15] (targets[a] − points[a], or targets[a] when ``points`` has no
    rows) and its barycentrics into w[9:12], clamped and renormalised when it is walked. With
    ``normals`` (rows): an anchor whose drive has a tangential part of norm at most ``still`` is not
    walked (round-off, not motion: ``fem_skin.sliding.anchors.moving``) and gets stop INSIDE, no
    faces, no length. Returns WALK, STILL or NOT_FINITE (stop NONFINITE and ``failed`` written)."""
    d, beta = w[12:15], w[9:12]
    for k in range(3):
        d[k] = targets[a, k] - points[a, k] if points.shape[0] > 0 else targets[a, k]
    failed[a] = False
    if normals.shape[0] > 0:
        dn = d[0] * normals[a, 0] + d[1] * normals[a, 1] + d[2] * normals[a, 2]
        t0 = d[0] - dn * normals[a, 0]
        t1 = d[1] - dn * normals[a, 1]
        t2 = d[2] - dn * normals[a, 2]
        if np.sqrt(t0 * t0 + t1 * t1 + t2 * t2) <= still:
            out_stop[a], out_crossed[a], out_length[a] = INSIDE, 0, 0.0
            return STILL
    for i in range(3):
        beta[i] = bary[a, i]
    if not (finite3(beta) and finite3(d)):
        out_stop[a], out_crossed[a], out_length[a] = NONFINITE, 0, 0.0
        failed[a] = not finite3(beta)     # a finite anchor with a non-finite drive stays, not failed
        return NOT_FINITE
    clamp_renormalise(beta)
    return WALK


@numba.njit(cache=True)
def end_anchor(a, walked, face, bary, in_place, out_stop, out_crossed, out_length, failed, w):
    """Anchor a's walk ended as ``walked`` = (face, stop, faces crossed, length) with the barycentrics
    in w[9:12]: its stop, crossings and length, and the anchor written back (in place: only where the
    barycentrics are finite, else ``failed[a]`` and the caller keeps the old anchor)."""
    f, stop, crossed, length = walked
    beta = w[9:12]
    out_stop[a], out_crossed[a], out_length[a] = stop, crossed, length
    if in_place and not finite3(beta):
        failed[a] = True
        return
    face[a] = f
    bary[a, 0], bary[a, 1], bary[a, 2] = beta[0], beta[1], beta[2]


NO_ROWS = np.zeros((0, 3))


def walk_copies(driver, X, faces, neighbors, vf_ptr, vf_idx, flag, max_faces, start_face, start_bary,
                disp) -> WalkResult:
    """The walk ``driver`` (``raywalk._walk_all``, ``transport._trace_all``) on copies of the (prepared)
    start anchors by the drives ``disp``: what the walks' array entry points (``raywalk.walk``,
    ``transport.trace``) return."""
    n = len(start_face)
    res = WalkResult(start_face.copy(), start_bary.copy(), np.empty(n, np.int8), np.empty(n, np.int64),
                     np.empty(n))
    if n:
        chunks = chunk_count(n)
        driver(X, faces, neighbors, vf_ptr, vf_idx, flag, int(max_faces), res.face, res.bary, NO_ROWS, disp,
               NO_ROWS, 0.0, chunks, np.zeros((chunks, len(faces)), np.int64), 0, np.empty((chunks, WORK)),
               res.stop, res.faces_crossed, res.length, np.empty(n, np.bool_))
    return res


class AnchorWalker:
    """One walk (its ``driver`` with its options) of a fixed topology, called once per solve for anchor sets of
    fixed sizes, in place: the stamps, scratch and per-anchor outputs are allocated once, not per call
    (``follow``)."""

    def __init__(self, driver, faces, neighbors, incidence, flag, max_faces):
        self.driver, self.flag, self.max_faces = driver, flag, int(max_faces)
        self.faces = np.ascontiguousarray(faces, np.int64)
        self.neighbors = np.ascontiguousarray(neighbors, np.int64)
        self.vf_ptr, self.vf_idx = incidence
        rows = numba.get_num_threads()
        self.stamps = np.zeros((rows, len(self.faces)), np.int64)
        self.work = np.empty((rows, WORK))
        self.tag0 = 0
        self._out: dict[int, tuple] = {}

    def follow(self, X, face, bary, points, targets, normals, still, slot: int = 0):
        """Walk the anchors (face, bary: int64 and float64, C-contiguous, changed in place) at
        ``points`` toward ``targets``; anchors whose tangential drive is at most ``still`` stay.
        Returns (WalkResult viewing ``face``/``bary`` and the output buffers of anchor set ``slot``,
        which the next call for that slot overwrites; failed mask)."""
        n = len(face)
        if self._out.get(slot, (np.empty(0),))[0].shape[0] != n:
            self._out[slot] = (np.empty(n, np.int8), np.empty(n, np.int64), np.empty(n), np.empty(n, np.bool_))
        stop, crossed, length, failed = self._out[slot]
        if n:
            chunks = min(chunk_count(n), len(self.stamps))
            self.driver(np.ascontiguousarray(X, np.float64), self.faces, self.neighbors, self.vf_ptr,
                         self.vf_idx, self.flag, self.max_faces, face, bary, np.ascontiguousarray(points),
                         np.ascontiguousarray(targets), np.ascontiguousarray(normals), float(still), chunks,
                         self.stamps, self.tag0, self.work, stop, crossed, length, failed)
            self.tag0 += n
        return WalkResult(face, bary, stop, crossed, length), failed


def anchor_points(X, faces, anchor_faces, bary) -> np.ndarray:
    """S(f, beta) = sum_i beta_i X[faces[f, i]], vectorised over anchors."""
    tri = np.asarray(X)[np.asarray(faces)[np.asarray(anchor_faces)]]  # (n, 3, 3)
    return np.einsum("ni,nij->nj", np.asarray(bary, dtype=np.float64), tri)
