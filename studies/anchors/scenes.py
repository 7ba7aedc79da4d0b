"""The anchor study's synthetic scenes: surfaces whose leaves are known (a folded sheet, an
over-closed fold, a bent tube, a hairpin, two interpenetrating sheets), and anchors started on the
correct leaf with their skin points, so the correct-leaf closest point is an exact oracle.

Each scene is (X, faces, face labels, leaf, region, drive_h, offset_h): the anchors start on
faces of ``leaf`` whose centroid lies in ``region``, driven tangentially by up to drive_h and
lifted by offset_h mean edges (``scene_anchors``).
"""
from __future__ import annotations

import numpy as np

from fem_skin.trimesh.barycentric import anchor_points
from fem_skin.trimesh.geometry import mean_edge_length, unit_face_normals
from meshes import procedural as P

N_ANCHORS = 3000


def _strip_from_profile(profile: np.ndarray, labels_of_segment: np.ndarray, n_y: int, width: float = 1.0):
    """Extrude a polyline (x, z) along y in [0, width]: vertices, faces, per-face label."""
    m = len(profile)
    faces = P.grid_faces(m - 1, n_y)
    i = np.repeat(np.arange(m), n_y + 1)
    y = np.tile(np.linspace(0.0, width, n_y + 1), m)
    X = np.column_stack([profile[i, 0], y, profile[i, 1]])
    cell_i = faces.min(axis=1) // (n_y + 1)
    return X, faces, labels_of_segment[cell_i]


def hairpin(gap: float, n: int = 60):
    """Sheet A (z = 0, x in [-1, 0]), a U-bend of diameter ``gap``, sheet B (z = gap) back to x = -1.
    Labels: 0 sheet A, 1 bend, 2 sheet B. Normals of A point into the gap (+z)."""
    xa = np.linspace(-1.0, 0.0, n + 1)
    ang = np.linspace(-np.pi / 2, np.pi / 2, 13)[1:-1]
    bend = np.column_stack([0.5 * gap * np.cos(ang), 0.5 * gap + 0.5 * gap * np.sin(ang)])
    prof = np.concatenate([np.column_stack([xa, 0 * xa]), bend, np.column_stack([xa[::-1], gap + 0 * xa])])
    seg = np.concatenate([np.zeros(n), np.ones(len(bend) + 1), np.full(n, 2)]).astype(int)
    X, F, lab = _strip_from_profile(prof, seg, n_y=n // 2)
    return X, F, lab


def two_sheets(n: int = 40):
    """Sheet A (z = 0 on [-1, 1]²) and a separate sheet B tilted 25° through it along x = 0.1."""
    X0, F0 = _grid_sheet(n)
    tilt = np.radians(25.0)
    XB = np.column_stack([0.1 + X0[:, 0] * np.cos(tilt), X0[:, 1], X0[:, 0] * np.sin(tilt)])
    X = np.concatenate([X0, XB])
    F = np.concatenate([F0, F0 + len(X0)])
    return X, F, np.repeat([0, 1], len(F0))


def _grid_sheet(n):
    x = np.linspace(-1.0, 1.0, n + 1)
    Xg, Yg = np.meshgrid(x, x, indexing="ij")
    return np.column_stack([Xg.ravel(), Yg.ravel(), 0 * Xg.ravel()]), P.grid_faces(n, n)


def scene_anchors(X, F, labels, leaf, rng, region, drive_h, offset_h):
    """N_ANCHORS anchors on faces of ``leaf`` whose centroid satisfies ``region``; skin point =
    anchor point + a tangential drive of up to drive_h·h + offset_h·h along the face normal (the
    regions keep the drive on the leaf)."""
    h = mean_edge_length(X, F)
    cand = np.flatnonzero((labels == leaf) & region(X[F].mean(axis=1)))
    f0 = rng.choice(cand, N_ANCHORS)
    b0 = rng.dirichlet([2, 2, 2], N_ANCHORS)
    p = anchor_points(X, F, f0, b0)
    nrm = unit_face_normals(X, F)[f0]
    t = rng.normal(size=p.shape)
    t -= np.einsum("ij,ij->i", t, nrm)[:, None] * nrm
    t *= (rng.uniform(0.0, drive_h, N_ANCHORS) * h / np.linalg.norm(t, axis=1))[:, None]
    x = p + t + offset_h * h * nrm
    return f0, b0, p, x


def synthetic_scenes(rng):
    out = {}
    for theta in (120.0, 60.0, 30.0, 10.0, 2.0):
        s = P.folded_sheet(n=30, angles=[theta])
        X, F = s.frames[0], s.faces
        # leaf 0 near the hinge, where the wedge is narrowest (flat distance 0.1-0.3 from it), away
        # from the sheet's open edges
        flat = s.info["rest_uv"][F].mean(axis=1)
        out[f"fold_{theta:g}deg"] = (X, F, s.labels, 0, _rest_region(flat[:, 0], -0.3, -0.1, flat[:, 1]),
                                     1.5, 0.5)
    Xo, Fo, lo = over_closed_fold()
    out["overclosed_fold"] = (Xo, Fo, lo, 0, lambda c: (c[:, 0] > -0.32) & (c[:, 0] < -0.18)
                              & (c[:, 1] > 0.15) & (c[:, 1] < 0.85), 1.0, 1.0)
    t = P.bent_tube(radius=0.25, bend_radius=0.15, angles=[150.0], n_around=48, n_along=120)
    rest_x = t.info["rest"][t.faces].mean(axis=1)[:, 0]
    out["bent_tube_150deg"] = (t.frames[0], t.faces, t.labels, 0,
                               _rest_region(rest_x, -0.5, -0.25), 1.5, 0.5)
    Xh, Fh, lh = hairpin(gap=0.04)
    out["hairpin_gap"] = (Xh, Fh, lh, 0, lambda c: (c[:, 0] > -0.5) & (c[:, 0] < -0.05) & (np.abs(c[:, 1] - 0.5) < 0.35), 1.0, 0.7 * 0.04 / mean_edge_length(Xh, Fh))
    Xs, Fs, ls = two_sheets()
    out["two_sheets"] = (Xs, Fs, ls, 0, lambda c: (np.abs(c[:, 0] - 0.1) < 0.3) & (np.abs(c[:, 1]) < 0.8), 1.5, 0.5)
    return out


def _rest_region(rest_x, lo, hi, rest_y=None):
    mask = (rest_x > lo) & (rest_x < hi)
    if rest_y is not None:
        mask &= (rest_y > 0.15) & (rest_y < 0.85)
    return lambda c: mask


def over_closed_fold(k: int = 6):
    """A connected strip whose profile folds back through itself (skin-sliding reference §10.2 item 2):
    leaf A (-1,0)->(0,0), connector ->(0.3,0.3), leaf B ->(-0.8,-0.3), crossing leaf A at x = -0.25.
    Labels: 0 leaf A, 1 connector, 2 leaf B; leaf A's normal is +z."""
    corners = np.array([[-1.0, 0.0], [0.0, 0.0], [0.3, 0.3], [-0.8, -0.3]])
    prof, seg = [corners[:1]], []
    for i, m in enumerate((7 * k, 3 * k, 9 * k)):
        u = np.arange(1, m + 1)[:, None] / m
        prof.append(corners[i] + (corners[i + 1] - corners[i]) * u)
        seg += [i] * m
    return _strip_from_profile(np.concatenate(prof), np.array(seg), n_y=5 * k)
