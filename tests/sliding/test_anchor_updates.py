"""Anchor updates behind one interface: the transport walk (exact unfolded straight line), the ray walk's
oblique crossings (its re-projected answer, computed here independently), the ray-walk fixes (vertex
starts on a ridge, grazed shallow edges, non-finite drives), and the anchor metrics on small meshes.

Meshes are the developable constructions of test_raywalk (skin-sliding reference §10.2): a strip folded
about x = 0 and a polyhedral cylinder, whose unfolded coordinates are the exact intrinsic answer.
"""
import numpy as np
import pytest

from fem_skin.trimesh import raywalk as rw
from fem_skin.trimesh import transport as tw
from fem_skin.sliding import metrics as M
from fem_skin.sliding.anchor_updates import UPDATERS
from fem_skin.trimesh.geometry import unit_face_normals
from fem_skin.trimesh.topology import face_neighbors
from tests.support.surfaces import cylinder_section, fold, grid, locate_on_grid, unfolded_coords


def folded_strip(bend_deg):
    _, F, U = grid(16, 7, -1.0, 1.0, 0.0, 1.0)
    X = fold(U[:, 0], U[:, 1], np.radians(bend_deg))
    return X, F, U, face_neighbors(F)[0]


# --- transport: the unfolded straight line, at any crossing angle -------------------------------------------

@pytest.mark.parametrize("bend_deg", [30.0, 60.0, 120.0])
def test_transport_across_fold_at_oblique_angles_equals_unfolded_straight_line(bend_deg):
    X, F, U, N = folded_strip(bend_deg)
    starts = np.array([[-0.6, 0.21], [-0.35, 0.82], [-0.8, 0.5], [-0.2, 0.15]])
    angles = np.radians([35.0, -50.0, 20.0, 62.0])  # from the fold's normal (+x in leaf A)
    lengths = np.array([1.1, 0.9, 1.3, 0.8])
    f0, b0 = locate_on_grid(U, F, starts)
    step = lengths[:, None] * np.column_stack([np.cos(angles), np.sin(angles)])
    # the drive's normal part (+z on leaf A) is dropped: only its projection into the start face counts
    d = np.column_stack([step, np.full(4, 0.3)])
    res = tw.trace(X, F, N, f0, b0, d)
    assert (res.stop == rw.INSIDE).all(), res.stop_names()
    np.testing.assert_allclose(unfolded_coords(U, F, res), starts + step, atol=1e-12)
    np.testing.assert_allclose(res.length, lengths, atol=1e-12)
    assert (U[F[res.face]].mean(axis=1)[:, 0] > 0).all()  # every end is on leaf B


def test_transport_on_cylinder_follows_the_helix_geodesic_past_a_quarter_turn():
    X, F, Uu = cylinder_section(radius=1.0, arc=np.pi, n_arc=48, n_len=6)
    N, _ = face_neighbors(F)
    chord = Uu[1, 0]
    starts = np.array([[2.3 * chord, 0.11], [5.5 * chord, 0.9], [0.4 * chord, 0.45]])
    f0, b0 = locate_on_grid(Uu, F, starts)
    nrm = unit_face_normals(X, F)[f0]
    circ = np.cross([0.0, 1.0, 0.0], nrm)  # in-face, perpendicular to the generators
    ang = np.radians([20.0, -25.0, 8.0])
    arcs = np.array([2.2, 1.9, 2.6])  # beyond a quarter turn (arc > pi/2): a straight line has no such limit
    d = arcs[:, None] * (np.cos(ang)[:, None] * circ + np.sin(ang)[:, None] * [0.0, 1.0, 0.0]) + 0.2 * nrm
    res = tw.trace(X, F, N, f0, b0, d)
    assert (res.stop == rw.INSIDE).all() and res.faces_crossed.min() > 40
    expected = starts + arcs[:, None] * np.column_stack([np.cos(ang), np.sin(ang)])
    np.testing.assert_allclose(unfolded_coords(Uu, F, res), expected, atol=1e-12)


def test_transport_aimed_off_an_open_sheet_stops_on_the_boundary_at_the_exact_intersection():
    X, F, U = grid(10, 10)
    N, B = face_neighbors(F)
    f0, b0 = locate_on_grid(U, F, [[0.3, 0.4], [0.55, 0.62]])
    res = tw.trace(X, F, N, f0, b0, [[2.0, 0.5, 0.0], [-0.3, 1.0, 0.0]])
    assert (res.stop == rw.BOUNDARY).all()
    np.testing.assert_allclose(rw.anchor_points(X, F, res.face, res.bary)[:, :2],
                               [[1.0, 0.4 + 0.5 * 0.35], [0.55 - 0.3 * 0.38, 1.0]], atol=1e-12)
    np.testing.assert_allclose(res.length, [0.35 * np.hypot(2.0, 0.5), 0.38 * np.hypot(0.3, 1.0)], atol=1e-12)
    for f, b in zip(res.face, res.bary):
        assert any(B[f, i] and b[i] == 0.0 for i in range(3))


# --- ray walk at oblique crossings: its own (re-projected) answer ------------------------------------------

def reprojected_end_on_fold(start, step, bend):
    """Preserve-length ray walk across the fold, by hand: straight in leaf A to the fold line, then the
    remaining length along the drive re-projected into leaf B's plane; None when it points back (crease)."""
    L = np.linalg.norm(step)
    tau = -start[0] / step[0] * L                       # distance to x = 0 in leaf A
    y_cross = start[1] + tau * step[1] / L
    dhat = np.r_[step, 0.0] / L
    b_dir = np.array([np.cos(bend), 0.0, np.sin(bend)])  # leaf B's in-plane direction away from the fold
    q = np.array([dhat @ b_dir, dhat[1]])
    if q[0] < 0:
        return np.array([0.0, y_cross]), False
    return np.array([0.0, y_cross]) + (L - tau) * q / np.linalg.norm(q), True


@pytest.mark.parametrize("bend_deg", [30.0, 60.0, 120.0])
def test_raywalk_across_fold_at_oblique_angles_equals_its_reprojected_answer(bend_deg):
    X, F, U, N = folded_strip(bend_deg)
    bend = np.radians(bend_deg)
    starts = np.array([[-0.6, 0.21], [-0.35, 0.82], [-0.2, 0.15]])
    angles = np.radians([35.0, -50.0, 62.0])
    lengths = np.array([1.1, 0.9, 0.8])
    step = lengths[:, None] * np.column_stack([np.cos(angles), np.sin(angles)])
    f0, b0 = locate_on_grid(U, F, starts)
    res = rw.walk(X, F, N, f0, b0, np.column_stack([step, np.zeros(3)]))
    for k in range(3):
        end, crossed = reprojected_end_on_fold(starts[k], step[k], bend)
        assert res.stop[k] == (rw.INSIDE if crossed else rw.CREASE)
        np.testing.assert_allclose(unfolded_coords(U, F, res)[k], end, atol=1e-12)
    if bend_deg < 90:  # oblique: not the unfolded straight line (that holds for perpendicular crossings)
        assert np.abs(unfolded_coords(U, F, res) - (starts + step)).max() > 1e-3


# --- ray-walk fixes ----------------------------------------------------------------------------------------

def test_raywalk_vertex_start_on_a_ridge_slides_along_the_ridge_edge_instead_of_sticking():
    """Drive along a generator plus a normal offset: re-projected, it leaves every incident wedge (the
    normal part tilts it across the generator in both neighbouring faces). Closest point: on the edge."""
    X, F, Uu = cylinder_section(radius=1.0, arc=np.pi, n_arc=48, n_len=6)
    N, _ = face_neighbors(F)
    v = 3 * 49 + 24  # generator 24 (theta = pi/2), y = 0.5
    theta = np.pi / 2
    f = int(np.flatnonzero((F == v).any(axis=1))[0])
    b = (F[f] == v).astype(float)
    n_v = np.array([np.sin(theta), 0.0, np.cos(theta)])
    d = np.array([[0.0, 0.05, 0.0]]) + 0.05 * n_v
    res = rw.walk(X, F, N, [f], [b], d)
    assert res.stop[0] == rw.INSIDE
    np.testing.assert_allclose(rw.anchor_points(X, F, res.face, res.bary), [X[v] + [0.0, 0.05, 0.0]],
                               atol=1e-12)
    np.testing.assert_allclose(res.length, [0.05], atol=1e-12)


def test_raywalk_grazing_a_shallow_ridge_with_a_normal_offset_slides_along_it_not_a_false_crease():
    n_arc = 75  # 2.4 degrees between neighbouring faces
    X, F, Uu = cylinder_section(radius=1.0, arc=np.pi, n_arc=n_arc, n_len=4)
    N, _ = face_neighbors(F)
    chord = Uu[1, 0]
    k = 40
    start = np.array([(k - 0.1) * chord, 0.3])
    f0, b0 = locate_on_grid(Uu, F, [start])
    va, vb, vc = 2 * (n_arc + 1) + k - 1, 2 * (n_arc + 1) + k, 2 * (n_arc + 1) + k + 1  # row y = 0.5
    m_a = (X[vb] - X[va]) / np.linalg.norm(X[vb] - X[va])  # leaf A's in-plane normal to generator k
    m_b = (X[vc] - X[vb]) / np.linalg.norm(X[vc] - X[vb])  # leaf B's
    n_a = unit_face_normals(X, F)[f0[0]]
    p, t, h = 0.02, 0.1, 0.6  # grazing: p < h tan(2.4 deg), so the offset tilts the drive back in B
    d = p * m_a + t * np.array([0.0, 1.0, 0.0]) + h * n_a
    res = rw.walk(X, F, N, f0, b0, [d])
    assert res.stop[0] == rw.INSIDE, res.stop_names()
    # by hand: straight in A to the generator, then the along-edge part of the re-projected remainder
    L = np.hypot(p, t)
    tau = 0.1 * chord * L / p
    y_cross = start[1] + tau * t / L
    dhat = d / np.linalg.norm(d)
    q = np.array([dhat[1], dhat @ m_b])
    assert q[1] < 0  # the re-projected drive points back into A: what used to stop as CREASE
    y_end = y_cross + (L - tau) * q[0] / np.linalg.norm(q)
    np.testing.assert_allclose(rw.anchor_points(X, F, res.face, res.bary)[0],
                               [X[vb, 0], y_end, X[vb, 2]], atol=1e-12)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_drive_returns_the_old_anchor_flagged_nonfinite(bad):
    X, F, U = grid(6, 6)
    N, _ = face_neighbors(F)
    f0 = np.array([3, 7, 9])
    b0 = np.array([[0.2, 0.3, 0.5], [0.6, 0.2, 0.2], [0.1, 0.1, 0.8]])
    d = np.array([[0.05, 0.0, 0.0], [bad, 0.0, 0.0], [0.0, 0.02, bad]])
    for result in (rw.walk(X, F, N, f0, b0, d), tw.trace(X, F, N, f0, b0, d)):
        np.testing.assert_array_equal(result.stop, [rw.INSIDE, rw.NONFINITE, rw.NONFINITE])
        np.testing.assert_array_equal(result.face[1:], f0[1:])
        np.testing.assert_array_equal(result.bary[1:], b0[1:])
        assert result.stop_names()[1] == "NONFINITE"


def test_transport_is_registered_behind_the_updater_interface():
    X, F, U, N = folded_strip(60.0)
    upd = UPDATERS["transport"](F, N, len(X), {})
    assert set(UPDATERS) >= {"raywalk", "projection", "transport"}
    f0, b0 = locate_on_grid(U, F, [[-0.5, 0.4]])
    p = rw.anchor_points(X, F, f0, b0)
    r = upd.update(X, f0, b0, p, p + [[0.5 * np.cos(0.4), 0.5 * np.sin(0.4), 0.1]])
    np.testing.assert_allclose(unfolded_coords(U, F, r), [[-0.5 + 0.5 * np.cos(0.4), 0.4 + 0.5 * np.sin(0.4)]],
                               atol=1e-12)


# --- anchor metrics: exact answers on small meshes ---------------------------------------------------------

def test_rest_length_undoes_the_stretch_of_the_current_face():
    X0 = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [1.0, 1.0, 0.0]])
    F = np.array([[0, 1, 2], [1, 3, 2]])
    X = X0 * [2.0, 3.0, 1.0]  # stretched 2x along x, 3x along y
    t = np.array([[2.0, 0.0, 0.0], [0.0, 3.0, 0.0], [4.0, 6.0, 0.0]])
    np.testing.assert_allclose(M.rest_length(X, X0, F, np.array([0, 1, 0]), t), [1.0, 1.0, np.hypot(2, 2)],
                               atol=1e-14)
    Xd = X.copy()
    Xd[2] = Xd[0] + 0.5 * (Xd[1] - Xd[0])  # face 0 collapses: the 3D length is kept
    np.testing.assert_allclose(M.rest_length(Xd, X0, F, np.array([0]), t[:1]), [2.0], atol=1e-14)


def strip(n, shift=0.0):
    """One row of 2n triangles; its dual graph is a path, ordered by centroid x."""
    X, F, U = grid(n, 1, shift, shift + n, 0.0, 1.0)
    order = np.argsort(X[F].mean(axis=1)[:, 0])
    pos = np.empty(len(F), int)
    pos[order] = np.arange(len(F))
    return X, F, pos


def test_face_rings_are_the_faces_within_k_hops_on_a_strip():
    X, F, pos = strip(8)
    adj = M.face_adjacency(face_neighbors(F)[0])
    start = np.array([int(np.flatnonzero(pos == 5)[0]), int(np.flatnonzero(pos == 0)[0])])
    ptr, faces = M.face_rings(adj, start, np.array([2, 3]))
    np.testing.assert_array_equal(np.sort(pos[faces[ptr[0]:ptr[1]]]), [3, 4, 5, 6, 7])
    np.testing.assert_array_equal(np.sort(pos[faces[ptr[1]:ptr[2]]]), [0, 1, 2, 3])


def test_max_hops_counts_dual_graph_hops_of_the_largest_jumps_and_minus_one_across_components():
    X, F, pos = strip(8)
    at = lambda k: int(np.flatnonzero(pos == k)[0])  # noqa: E731
    adj = M.face_adjacency(face_neighbors(F)[0])
    f_old = np.array([at(0), at(3), at(10)])
    f_new = np.array([at(5), at(5), at(3)])  # 5, 2 and 7 hops
    assert M.max_hops(adj, f_old, f_new, np.array([9.0, 8.0, 1.0]), samples=2) == 5
    assert M.max_hops(adj, f_old, f_new, np.array([9.0, 8.0, 1.0]), samples=3) == 7
    X2, F2, _ = strip(3, shift=20.0)  # a second component
    Fb = np.concatenate([F, F2 + len(X)])
    adj2 = M.face_adjacency(face_neighbors(Fb)[0])
    assert M.max_hops(adj2, np.array([at(0)]), np.array([len(F) + 1]), np.array([1.0]), samples=1) == -1


def test_segment_check_counts_only_anchors_past_the_seam_band():
    X, F, U = grid(10, 2, 0.0, 10.0, 0.0, 2.0)
    N, _ = face_neighbors(F)
    labels = (X[F].mean(axis=1)[:, 0] > 5.0).astype(int)
    check = M.SegmentCheck(X, F, N, labels, band=2.5)
    pts = np.array([[5.5, 0.9], [8.6, 0.5], [9.1, 1.7], [3.0, 1.0], [6.2, 1.3]])
    face, bary = locate_on_grid(U, F, pts)
    rest_face = np.full(len(pts), int(np.flatnonzero(labels == 0)[0]))
    # the seam vertices are those of the faces along x = 5 (x in {4, 5, 6}): (5.5, .9) and (6.2, 1.3)
    # are within the band, (8.6, .5) and (9.1, 1.7) past it (2.65, 3.11 from (6, 1), (6, 2)); (3, 1) stayed
    assert check.count(face, bary, rest_face) == 2
    rest_face[1] = face[1]  # this one was always on segment 1
    assert check.count(face, bary, rest_face) == 1
