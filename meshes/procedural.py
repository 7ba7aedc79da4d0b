"""Procedural animated triangle surfaces: kinematic surfaces for the skin-sliding hard cases.

Every generator is analytic numpy and returns an :class:`AnimatedSurface` with fixed topology
(``faces``) and one vertex array per frame (``frames``). Faces are consistently oriented: for the
open sheet the normal is +z in the flat pose; for tubes and closed surfaces it points outward.
The constructions follow skin-sliding.md section 10.2 (folded sheet, over-closed fold, bent
tube, fast motion); :func:`raccoon_limb` combines them into the default demo surface, the
raccoon-class hind leg of section 2 whose kinematic mesh self-intersects at the hip.

:func:`intersecting_face_pairs` counts real self-intersections of one frame, so the claims about
folds and over-closure can be checked numerically.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from fem_skin.trimesh.geometry import rotation_matrix, smoothstep
from fem_skin.trimesh.topology import unique_edges

# Segment-triangle test tolerance (barycentric / segment parameter), relative to unit edges.
_HIT_EPS = 1e-12


@dataclass
class AnimatedSurface:
    """A triangle mesh with fixed connectivity moving over frames.

    ``faces`` (nf, 3) int64; ``frames`` (nframes, nv, 3) float64; ``labels`` (nf,) int64 or None,
    the part each face belongs to (leaf, segment) for wrong-part counts; ``info`` the
    generator's parameters and per-frame schedules (angles, peak frames, rest coordinates).
    """

    faces: np.ndarray
    frames: np.ndarray
    labels: np.ndarray | None = None
    info: dict = field(default_factory=dict)

    @property
    def nframes(self) -> int:
        return self.frames.shape[0]

    @property
    def nverts(self) -> int:
        return self.frames.shape[1]

    def edges(self) -> np.ndarray:
        return unique_edges(self.faces)

# ----------------------------------------------------------------------------------------------
# Small geometric helpers
# ----------------------------------------------------------------------------------------------


def signed_volume(faces: np.ndarray, points: np.ndarray) -> float:
    """Enclosed volume of a closed surface; positive when its normals point outward."""
    p = points[faces]
    return float(np.einsum("ij,ij->i", p[:, 0], np.cross(p[:, 1], p[:, 2])).sum() / 6.0)


def _rotations_about_z(angles: np.ndarray) -> np.ndarray:
    """(n, 3, 3) rotations about +z; vectorised over per-vertex angles."""
    c, s = np.cos(angles), np.sin(angles)
    R = np.zeros(angles.shape + (3, 3))
    R[..., 0, 0], R[..., 0, 1], R[..., 1, 0], R[..., 1, 1] = c, -s, s, c
    R[..., 2, 2] = 1.0
    return R


def grid_faces(nx: int, ny: int) -> np.ndarray:
    """Triangles of an (nx+1) x (ny+1) vertex grid indexed ``i * (ny + 1) + j`` (i along x).

    Both triangles of each cell are counter-clockwise seen from +z, so the flat normal is +z.
    """
    i, j = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    a = (i * (ny + 1) + j).ravel()
    b = a + (ny + 1)
    c = b + 1
    d = a + 1
    return np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)]).astype(np.int64)


def tube_faces(n_rings: int, n_around: int) -> np.ndarray:
    """Triangles of ``n_rings`` rings of ``n_around`` vertices (vertex ``ring * n_around + k``).

    The rings run along +x and each ring counter-clockwise about +x (angle from +y toward +z);
    with that layout the triangles below have outward normals.
    """
    r, k = np.meshgrid(np.arange(n_rings - 1), np.arange(n_around), indexing="ij")
    a = (r * n_around + k).ravel()
    b = (r * n_around + (k + 1) % n_around).ravel()
    c = b + n_around
    d = a + n_around
    return np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)]).astype(np.int64)


# ----------------------------------------------------------------------------------------------
# Self-intersection check
# ----------------------------------------------------------------------------------------------


def intersecting_face_pairs(faces: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Unordered pairs (k, 2) of faces that cross each other, excluding faces sharing a vertex.

    Two non-coplanar triangles intersect exactly when an edge of one pierces the other, so each
    mesh edge is tested against nearby triangles (Moller-Trumbore segment test); a hit pairs the
    pierced triangle with every face that owns the edge. Touching neighbours (shared vertex) are
    ignored; coplanar overlaps are not detected (they do not arise in these analytic surfaces).
    """
    from scipy.spatial import cKDTree

    faces = np.asarray(faces, dtype=np.int64)
    all_e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    all_e = np.sort(all_e, axis=1)
    edges, edge_of = np.unique(all_e, axis=0, return_inverse=True)
    edge_of = edge_of.ravel()
    owner = np.tile(np.arange(len(faces)), 3)

    tri = points[faces]
    centroid = tri.mean(axis=1)
    tri_radius = np.linalg.norm(tri - centroid[:, None], axis=2).max(axis=1)
    p0, p1 = points[edges[:, 0]], points[edges[:, 1]]
    mid = 0.5 * (p0 + p1)
    half = 0.5 * np.linalg.norm(p1 - p0, axis=1)

    # Broad phase: an edge can only pierce a triangle whose bounding sphere meets the edge's.
    tree = cKDTree(centroid)
    reach = half.max() + tri_radius.max()
    lists = tree.query_ball_point(mid, reach)
    counts = np.fromiter((len(l) for l in lists), dtype=np.int64, count=len(lists))
    ei = np.repeat(np.arange(len(edges)), counts)
    ti = np.fromiter((t for l in lists for t in l), dtype=np.int64, count=int(counts.sum()))
    near = np.linalg.norm(mid[ei] - centroid[ti], axis=1) <= half[ei] + tri_radius[ti]
    ei, ti = ei[near], ti[near]
    shares = (faces[ti] == edges[ei, :1]).any(axis=1) | (faces[ti] == edges[ei, 1:]).any(axis=1)
    ei, ti = ei[~shares], ti[~shares]

    # Narrow phase: p0 + s (p1 - p0) = v0 + u e1 + v e2 with s in [0, 1], u, v >= 0, u + v <= 1.
    v0, e1, e2 = tri[ti, 0], tri[ti, 1] - tri[ti, 0], tri[ti, 2] - tri[ti, 0]
    d = p1[ei] - p0[ei]
    pvec = np.cross(d, e2)
    det = np.einsum("ij,ij->i", e1, pvec)
    ok = np.abs(det) > _HIT_EPS * np.linalg.norm(e1, axis=1) * np.linalg.norm(e2, axis=1) * \
        np.linalg.norm(d, axis=1)
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    tvec = p0[ei] - v0
    u = np.einsum("ij,ij->i", tvec, pvec) * inv
    qvec = np.cross(tvec, e1)
    v = np.einsum("ij,ij->i", d, qvec) * inv
    s = np.einsum("ij,ij->i", e2, qvec) * inv
    hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (s >= 0) & (s <= 1)
    ei, ti = ei[hit], ti[hit]

    # Each hit edge pairs its owning faces with the pierced triangle.
    order = np.argsort(edge_of, kind="stable")
    starts = np.searchsorted(edge_of[order], np.arange(len(edges)))
    ends = np.searchsorted(edge_of[order], np.arange(len(edges)), side="right")
    pairs = []
    for e, t in zip(ei, ti):
        for f in owner[order[starts[e]:ends[e]]]:
            if not np.isin(faces[f], faces[t]).any():
                pairs.append((min(f, t), max(f, t)))
    if not pairs:
        return np.zeros((0, 2), np.int64)
    return np.unique(np.array(pairs, dtype=np.int64), axis=0)


# ----------------------------------------------------------------------------------------------
# Generators
# ----------------------------------------------------------------------------------------------


def rigid_motion(base_faces, base_points, nframes: int = 30, axis=(0.0, 0.0, 1.0),
                 angle_per_frame: float = 0.1, velocity=(0.05, 0.0, 0.0),
                 center=None) -> AnimatedSurface:
    """Any surface moved rigidly: frame k is rotated by k*angle_per_frame (radians) about
    ``axis`` through ``center`` (default: the centroid) and translated by k*velocity.

    The exact oracle for the no-slide drift metric: every pairwise distance is preserved.
    """
    faces = np.asarray(base_faces, dtype=np.int64)
    X = np.asarray(base_points, dtype=np.float64)
    c = X.mean(axis=0) if center is None else np.asarray(center, dtype=float)
    v = np.asarray(velocity, dtype=float)
    frames = np.empty((nframes,) + X.shape)
    for k in range(nframes):
        frames[k] = (X - c) @ rotation_matrix(axis, k * angle_per_frame).T + c + k * v
    info = dict(axis=tuple(axis), angle_per_frame=angle_per_frame, velocity=tuple(v),
                center=tuple(c))
    return AnimatedSurface(faces, frames, None, info)


def folded_sheet(n: int = 70, angles=None, nframes: int = 61,
                 angle_per_frame: float | None = None) -> AnimatedSurface:
    """Grid on [-1, 1] x [0, 1] folded about the line x = 0 (the armpit / hinge case).

    ``angles`` are opening angles in degrees, one per frame: 180 is flat, small angles a tight
    wedge, negative angles over-closed (the leaves have passed through each other, as the
    raccoon's leg through its torso). Default: ``angle_per_frame`` degrees per frame from 180
    if given, else 180 down to -30 over ``nframes``. The grid has 2n x n cells (4 n^2
    triangles), with x = 0 a grid line, so each leaf folds rigidly and every edge length is
    preserved: the sheet is developable and ``info["rest_uv"]`` (the flat coordinates) is the
    exact intrinsic ground truth.

    Labels: 0 for the left leaf (x < 0), 1 for the right leaf. Normals point into the wedge.
    """
    if angles is None:
        if angle_per_frame is not None:
            angles = 180.0 - angle_per_frame * np.arange(nframes)
        else:
            angles = np.linspace(180.0, -30.0, nframes)
    angles = np.asarray(angles, dtype=float)
    x = np.linspace(-1.0, 1.0, 2 * n + 1)
    y = np.linspace(0.0, 1.0, n + 1)
    X, Y = np.meshgrid(x, y, indexing="ij")
    X, Y = X.ravel(), Y.ravel()
    faces = grid_faces(2 * n, n)

    # Each leaf turns up by beta = (pi - theta)/2 about the hinge; the leaves' directions
    # (+-cos beta, 0, sin beta) then make the opening angle theta, and cross over for theta < 0.
    beta = 0.5 * (np.pi - np.radians(angles))
    frames = np.empty((len(angles), len(X), 3))
    frames[:, :, 0] = X[None] * np.cos(beta)[:, None]
    frames[:, :, 1] = Y[None]
    frames[:, :, 2] = np.abs(X)[None] * np.sin(beta)[:, None]

    centroid_x = X[faces].mean(axis=1)
    labels = (centroid_x > 0).astype(np.int64)
    info = dict(angles_deg=angles, rest_uv=np.stack([X, Y], axis=1), hinge_x=0.0)
    return AnimatedSurface(faces, frames, labels, info)


def bent_tube(radius: float = 0.25, length: float = 4.0, bend_radius: float = 0.5,
              angles=None, n_around: int = 64, n_along: int = 150,
              nframes: int = 41) -> AnimatedSurface:
    """Open cylinder along x in [-length/2, length/2] bent at mid-length (the elbow/knee case).

    Frame k wraps the tube's centre line round a circle of ``bend_radius`` over the bend angle
    ``angles[k]`` (degrees; default 0 to 180 over ``nframes``), centred at mid-length and
    bending toward +y; the left end stays put. Cross sections stay rigid and perpendicular to
    the centre line, so material at offset y toward the bend centre is stretched by
    (bend_radius - y) / bend_radius along the tube. For ``bend_radius < radius`` that factor
    turns negative on the inner side: the inner side folds over and self-intersects.

    Labels: 0 for the left half (x < 0), 1 for the right half. Normals point outward.
    """
    if angles is None:
        angles = np.linspace(0.0, 180.0, nframes)
    phi = np.radians(np.asarray(angles, dtype=float))
    xs = np.linspace(-length / 2, length / 2, n_along + 1)
    alpha = 2 * np.pi * np.arange(n_around) / n_around
    x = np.repeat(xs, n_around)
    oy = np.tile(radius * np.cos(alpha), len(xs))  # offset toward the bend centre (+y)
    oz = np.tile(radius * np.sin(alpha), len(xs))
    faces = tube_faces(len(xs), n_around)

    frames = np.empty((len(phi), len(x), 3))
    for k, ph in enumerate(phi):
        frames[k] = _wrap_round_circle(x, oy, oz, bend_radius, ph)
    labels = (x[faces].mean(axis=1) > 0).astype(np.int64)
    info = dict(angles_deg=np.degrees(phi), radius=radius, bend_radius=bend_radius,
                rest=_wrap_round_circle(x, oy, oz, bend_radius, 0.0))
    return AnimatedSurface(faces, frames, labels, info)


def _wrap_round_circle(x, oy, oz, bend_radius, phi):
    """Centre line x (arc length) bent by ``phi`` round a circle of ``bend_radius`` centred at
    x = 0; (oy, oz) are each point's offsets from the centre line in its cross section."""
    half = 0.5 * bend_radius * phi
    theta = np.clip((x + half) / bend_radius, 0.0, phi)  # accumulated turn at each section
    tangent = np.stack([np.cos(theta), np.sin(theta), np.zeros_like(theta)], axis=1)
    inward = np.stack([-np.sin(theta), np.cos(theta), np.zeros_like(theta)], axis=1)
    centre_arc = np.array([-half, bend_radius, 0.0])
    c = centre_arc + bend_radius * np.stack(
        [np.sin(theta), -np.cos(theta), np.zeros_like(theta)], axis=1)
    before, after = x < -half, x > half
    c[before] = np.stack([x[before], np.zeros(before.sum()), np.zeros(before.sum())], axis=1)
    c[after] += (x[after] - half)[:, None] * tangent[after]  # straight on past the arc's end
    return c + oy[:, None] * inward + oz[:, None] * np.array([0.0, 0.0, 1.0])


def _capsule_profile(torso_length, leg_length, torso_radius, leg_radius, blend):
    """Dense (x, r) samples of the raccoon limb's profile, from the torso pole to the leg pole:
    hemispherical ends, torso radius for x < -blend, leg radius for x > blend."""
    xa, xb = -torso_length + torso_radius, leg_length - leg_radius
    psi0 = np.linspace(np.pi, np.pi / 2, 400)
    psi1 = np.linspace(np.pi / 2, 0.0, 400)
    xm = np.linspace(xa, xb, 4000)
    rm = leg_radius + (torso_radius - leg_radius) * (1 - smoothstep((xm + blend) / (2 * blend)))
    x = np.concatenate([xa + torso_radius * np.cos(psi0), xm[1:-1], xb + leg_radius * np.cos(psi1)])
    r = np.concatenate([torso_radius * np.sin(psi0), rm[1:-1], leg_radius * np.sin(psi1)])
    return x, r


def raccoon_limb(n_triangles: int = 19000, nframes: int = 181, bend_deg: float = 160.0,
                 kicks: int = 2, speed: float = 4.0, spin_deg: float = 2.5,
                 torso_length: float = 2.4, leg_length: float = 2.2, torso_radius: float = 0.5,
                 leg_radius: float = 0.22, joint_blend: float = 0.35) -> AnimatedSurface:
    """The default demo kinematic surface: a raccoon-class torso + hind leg that self-intersects.

    One closed capsule along x: a torso (x < 0, radius ``torso_radius``) joined at the hip
    (x = 0) to a thinner hind leg (x > 0, ``leg_radius``), about ``n_triangles`` triangles. The
    hip bends the leg about the z axis through the hip toward +y by ``bend_deg`` at each of
    ``kicks`` peaks (angle bend_deg * sin^2(kicks pi k / (nframes - 1))). The skinning is
    dual-quaternion style: every vertex turns rigidly about the hip by w(x) times the bend, with
    a smoothstep weight w over |x| < ``joint_blend``; this keeps the mesh valid (fixed topology,
    no candy-wrapper collapse). Past about 90 degrees the inner side of the hip folds into a
    crease and the leg passes into the torso: a genuinely self-intersecting kinematic mesh, as
    on the Incredibles 2 raccoon (skin-sliding.md section 2; 18,929 triangles, 181 frames).

    On top, the whole character moves fast: it translates ``speed`` mean edge lengths per frame
    on a weaving path and yaws ``spin_deg`` degrees per frame.

    Labels: 0 torso (upper segment, rest x < 0), 1 leg (lower segment). ``info`` holds the bend
    schedule (``bend_deg``), ``peak_frames``, the bind pose ``rest`` and the ``mean_edge`` length.
    """
    x_prof, r_prof = _capsule_profile(torso_length, leg_length, torso_radius, leg_radius,
                                      joint_blend)
    seg = np.hypot(np.diff(x_prof), np.diff(r_prof))
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    # Near-square quads: n_around * n_rings * 2 ~ n_triangles with spacing arc/n_rings equal to
    # the mean circumference / n_around.
    mean_circ = 2 * np.pi * np.trapz(r_prof, arc) / arc[-1]
    n_around = max(8, int(round(np.sqrt(n_triangles / 2 * mean_circ / arc[-1]))))
    n_rings = max(3, int(round(n_triangles / (2 * n_around))))  # rings strictly between poles
    s = arc[-1] * np.arange(1, n_rings + 1) / (n_rings + 1)
    xr, rr = np.interp(s, arc, x_prof), np.interp(s, arc, r_prof)

    alpha = 2 * np.pi * np.arange(n_around) / n_around
    ring_pts = np.stack([np.repeat(xr, n_around), np.outer(rr, np.cos(alpha)).ravel(),
                         np.outer(rr, np.sin(alpha)).ravel()], axis=1)
    pole0 = np.array([[x_prof[0], 0.0, 0.0]])
    pole1 = np.array([[x_prof[-1], 0.0, 0.0]])
    rest = np.concatenate([ring_pts, pole0, pole1])
    i0, i1 = len(ring_pts), len(ring_pts) + 1
    k = np.arange(n_around)
    last = (n_rings - 1) * n_around
    cap0 = np.stack([np.full(n_around, i0), (k + 1) % n_around, k], axis=1)
    cap1 = np.stack([np.full(n_around, i1), last + k, last + (k + 1) % n_around], axis=1)
    faces = np.concatenate([tube_faces(n_rings, n_around), cap0, cap1]).astype(np.int64)
    labels = (rest[faces].mean(axis=1)[:, 0] > 0).astype(np.int64)

    u = np.arange(nframes) / max(nframes - 1, 1)
    bend = bend_deg * np.sin(kicks * np.pi * u) ** 2
    weight = smoothstep((rest[:, 0] + joint_blend) / (2 * joint_blend))

    e = unique_edges(faces)
    mean_edge = float(np.linalg.norm(rest[e[:, 1]] - rest[e[:, 0]], axis=1).mean())
    # Weaving path: heading swings +-35 degrees, 1.5 cycles over the clip, at constant speed;
    # a small vertical bob makes the motion fully 3D.
    heading = np.radians(35.0) * np.sin(3 * np.pi * u)
    step = speed * mean_edge * np.stack(
        [np.cos(heading), np.sin(heading), 0.3 * np.cos(4 * np.pi * u)], axis=1)
    step /= np.linalg.norm(step, axis=1, keepdims=True) / (speed * mean_edge)
    translation = np.concatenate([np.zeros((1, 3)), np.cumsum(step[1:], axis=0)])

    frames = np.empty((nframes, len(rest), 3))
    for f in range(nframes):
        hip = _rotations_about_z(np.radians(bend[f]) * weight)
        posed = np.einsum("nij,nj->ni", hip, rest)
        yaw = rotation_matrix((0.0, 0.0, 1.0), np.radians(spin_deg) * f)
        frames[f] = posed @ yaw.T + translation[f]

    peaks = [int(round((2 * m + 1) / (2 * kicks) * (nframes - 1))) for m in range(kicks)]
    info = dict(bend_deg=bend, peak_frames=peaks, rest=rest, mean_edge=mean_edge,
                n_around=n_around, n_rings=n_rings, speed=speed, spin_deg=spin_deg,
                joint_blend=joint_blend, weights=weight)
    return AnimatedSurface(faces, frames, labels, info)


def _rigid(R: np.ndarray, pivot: np.ndarray) -> np.ndarray:
    """4x4 homogeneous transform: rotation R about the point ``pivot``."""
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = pivot - R @ pivot
    return T


def lbs_limb(n_triangles: int = 19000, nframes: int = 12, bend1_deg: float = 160.0,
             bend2_deg: float = 150.0, twist_deg: float = 120.0, speed: float = 4.0,
             spin_deg: float = 3.0, lengths=(1.2, 1.1, 0.7), radii=(0.5, 0.45, 0.4, 0.3),
             blend: float = 0.3) -> AnimatedSurface:
    """A linear-blend-skinned limb with two joints and a twist: the held-out hard skin scene.

    An open tube along +x (thigh, shin, foot of ``lengths``, radius tapering linearly through
    ``radii`` at the root, the two joints and the tip), about ``n_triangles`` triangles. Three
    bones: the thigh carries the root motion; the shin turns about the knee (x = lengths[0]) by
    bend1 about z; the foot turns about the ankle by bend2 about an axis 30 degrees off z and
    twists by ``twist`` about its own axis. Schedules (frame u in [0, 1]), linear ramps that start
    at full speed (about 20 degrees a frame at 12 frames): bend1 = ``bend1_deg`` min(u / 0.7, 1),
    bend2 = ``bend2_deg`` min(u / 0.8, 1), twist = ``twist_deg`` min(u / 0.9, 1); frame 0 is the
    rest pose.

    Unlike :func:`raccoon_limb` (every vertex turns rigidly), the skinning here is plain linear
    blending: x = sum_b w_b(X) T_b X with smoothstep weights over ``blend`` on each side of a
    joint. Blended rotations are not rotations: past 150 degrees the inner side of each bent
    joint collapses and folds through itself, and the twist pinches the ankle (the
    candy-wrapper), so the kinematic mesh self-intersects at both joints and its faces shear
    and shrink there, as production LBS rigs do. On top, the whole limb translates ``speed`` mean
    edge lengths per frame on a weaving path and yaws ``spin_deg`` per frame.

    Labels: 0 thigh, 1 shin, 2 foot (the bone of largest weight). ``info``: the schedules, the
    bind pose ``rest``, ``mean_edge``, ``weights`` (n_vertices, 3) and the joint positions.
    """
    L0, L1, L2 = lengths
    knee, ankle, tip = L0, L0 + L1, L0 + L1 + L2
    mean_r = float(np.mean(radii))
    # near-square quads: n_around * (n_rings - 1) * 2 ~ n_triangles
    n_around = max(8, int(round(np.sqrt(n_triangles / 2 * 2 * np.pi * mean_r / tip))))
    n_rings = max(3, int(round(n_triangles / (2 * n_around))) + 1)
    xs = np.linspace(0.0, tip, n_rings)
    rs = np.interp(xs, [0.0, knee, ankle, tip], radii)
    alpha = 2 * np.pi * np.arange(n_around) / n_around
    rest = np.stack([np.repeat(xs, n_around), np.outer(rs, np.cos(alpha)).ravel(),
                     np.outer(rs, np.sin(alpha)).ravel()], axis=1)
    faces = tube_faces(n_rings, n_around)

    x = rest[:, 0]
    w_knee = smoothstep((x - knee + blend) / (2 * blend))
    w_ankle = smoothstep((x - ankle + blend) / (2 * blend))
    weights = np.stack([1.0 - w_knee, w_knee - w_ankle, w_ankle], axis=1)
    labels = np.argmax(weights[faces].mean(axis=1), axis=1).astype(np.int64)

    u = np.arange(nframes) / max(nframes - 1, 1)
    bend1 = bend1_deg * np.clip(u / 0.7, 0.0, 1.0)
    bend2 = bend2_deg * np.clip(u / 0.8, 0.0, 1.0)
    twist = twist_deg * np.clip(u / 0.9, 0.0, 1.0)
    ankle_axis = np.array([0.0, np.sin(np.radians(30.0)), np.cos(np.radians(30.0))])

    e = unique_edges(faces)
    mean_edge = float(np.linalg.norm(rest[e[:, 1]] - rest[e[:, 0]], axis=1).mean())
    heading = np.radians(40.0) * np.sin(2 * np.pi * u)
    step = np.stack([np.cos(heading), np.sin(heading), 0.4 * np.sin(3 * np.pi * u)], axis=1)
    step *= speed * mean_edge / np.linalg.norm(step, axis=1, keepdims=True)
    translation = np.concatenate([np.zeros((1, 3)), np.cumsum(step[1:], axis=0)])

    Xh = np.concatenate([rest, np.ones((len(rest), 1))], axis=1)
    frames = np.empty((nframes, len(rest), 3))
    for f in range(nframes):
        root = _rigid(rotation_matrix((0.0, 0.0, 1.0), np.radians(spin_deg) * f), np.zeros(3))
        root[:3, 3] += translation[f]
        shin = root @ _rigid(rotation_matrix((0.0, 0.0, 1.0), np.radians(bend1[f])), np.array([knee, 0.0, 0.0]))
        foot = shin @ _rigid(rotation_matrix(ankle_axis, np.radians(bend2[f]))
                             @ rotation_matrix((1.0, 0.0, 0.0), np.radians(twist[f])),
                             np.array([ankle, 0.0, 0.0]))
        blended = np.einsum("nb,bij->nij", weights, np.stack([root, shin, foot]))   # linear blend
        frames[f] = np.einsum("nij,nj->ni", blended, Xh)[:, :3]
    info = dict(bend1_deg=bend1, bend2_deg=bend2, twist_deg=twist, rest=rest, mean_edge=mean_edge,
                weights=weights, joints=(knee, ankle), n_around=n_around, n_rings=n_rings,
                speed=speed, spin_deg=spin_deg)
    return AnimatedSurface(faces, frames, labels, info)
