"""Re-projected 2D ray walk (fem_skin.trimesh.raywalk): exact answers on flattenable surfaces and stop rules.

Ground truth comes from developable constructions (skin-sliding reference §10.2): a flat grid, a strip
folded about x = 0, a polyhedral cylinder section; their unfolded coordinates give the exact endpoint.
"""

import numpy as np
import pytest

from fem_skin.trimesh import raywalk as rw
from fem_skin.trimesh.surface import KinematicSurface
from fem_skin.trimesh.geometry import unit_face_normals
from fem_skin.trimesh.topology import face_neighbors
from tests.support.surfaces import cylinder_section, fold, grid, locate_on_grid, unfolded_coords


def end_points(X, F, res):
    assert np.isfinite(res.bary).all()
    return rw.anchor_points(X, F, res.face, res.bary)


# --- folded strip and cylinder: the walk reproduces the unfolded straight line -------------------------------

@pytest.mark.parametrize("bend_deg", [30.0, 60.0, -45.0, 80.0])
def test_length_preserving_walk_across_fold_matches_unfolded_straight_line(bend_deg):
    X2, F, U = grid(16, 7, -1.0, 1.0, 0.0, 1.0)
    X = fold(U[:, 0], U[:, 1], np.radians(bend_deg))
    N, _ = face_neighbors(F)
    starts = np.array([[-0.9, 0.13], [-0.55, 0.41], [-0.3, 0.77], [-0.71, 0.5]])
    travel = np.array([1.2, 1.0, 0.95, 1.5])  # perpendicular to the fold line (+x in leaf A)
    f0, b0 = locate_on_grid(U, F, starts)
    d = np.column_stack([travel, np.zeros(4), np.zeros(4)])
    res = rw.walk(X, F, N, f0, b0, d)
    assert (res.stop == rw.INSIDE).all()
    expected_u = starts + np.column_stack([travel, np.zeros(4)])
    np.testing.assert_allclose(unfolded_coords(U, F, res), expected_u, atol=1e-10)
    np.testing.assert_allclose(end_points(X, F, res), fold(expected_u[:, 0], expected_u[:, 1],
                                                           np.radians(bend_deg)), atol=1e-10)
    np.testing.assert_allclose(res.length, travel, atol=1e-10)


def test_scaled_displacement_variant_falls_short_across_a_bent_edge():
    """The (1 - t) variant foreshortens across the fold; that is why preserve_length=True is the default."""
    X2, F, U = grid(16, 7, -1.0, 1.0, 0.0, 1.0)
    bend = np.radians(60.0)
    X = fold(U[:, 0], U[:, 1], bend)
    N, _ = face_neighbors(F)
    f0, b0 = locate_on_grid(U, F, [[-0.5, 0.33]])
    d = [[1.0, 0.0, 0.0]]
    exact = rw.walk(X, F, N, f0, b0, d)
    scaled = rw.walk(X, F, N, f0, b0, d, preserve_length=False)
    u_exact, u_scaled = unfolded_coords(U, F, exact)[0, 0], unfolded_coords(U, F, scaled)[0, 0]
    assert abs(u_exact - 0.5) < 1e-12
    # after the fold the remaining 0.5 is projected onto leaf B: cos(60 deg) * 0.5
    assert abs(u_scaled - 0.5 * np.cos(bend)) < 1e-12


def test_length_preserving_walk_on_cylinder_below_quarter_turn_lands_on_exact_geodesic():
    X, F, Uu = cylinder_section(radius=1.0, arc=np.pi, n_arc=48, n_len=6)
    N, _ = face_neighbors(F)
    chord = Uu[1, 0]
    starts = np.array([[3.3 * chord, 0.21], [10.5 * chord, 0.63], [0.2 * chord, 0.5]])
    f0, b0 = locate_on_grid(Uu, F, starts)
    nrm = unit_face_normals(X, F)[f0]
    # circumferential drive in the start face's plane: tangent perpendicular to the generators (y)
    tangent = np.cross(np.array([0.0, 1.0, 0.0]), nrm)  # outward normal: +theta
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    arcs = np.array([0.9, 1.2, 1.45])  # all below a quarter turn (pi/2 of rotation of the face normal)
    res = rw.walk(X, F, N, f0, b0, tangent * arcs[:, None])
    assert (res.stop == rw.INSIDE).all()
    assert res.faces_crossed.min() >= 10  # fast motion: >= 10 edge lengths in one step
    np.testing.assert_allclose(unfolded_coords(Uu, F, res), starts + np.column_stack([arcs, 0 * arcs]),
                               atol=1e-10)


def test_walk_beyond_quarter_turn_on_cylinder_stops_with_crease():
    X, F, Uu = cylinder_section(radius=1.0, arc=np.pi, n_arc=48, n_len=4)
    N, _ = face_neighbors(F)
    f0, b0 = locate_on_grid(Uu, F, [[0.5 * Uu[1, 0], 0.5]])
    res = rw.walk(X, F, N, f0, b0, [[3.0, 0.0, 0.0]])  # three radii of travel along +x
    assert res.stop[0] == rw.CREASE
    theta_end = unfolded_coords(Uu, F, res)[0, 0] / Uu[1, 0] * np.pi / 48
    assert abs(theta_end - np.pi / 2) < np.pi / 48 + 1e-12  # it stops where the tangent turns normal to d


# --- fast motion, vertex and edge rays on a flat grid --------------------------------------------------------

def test_fast_motion_on_plane_lands_on_exact_straight_line_endpoint():
    X, F, U = grid(40, 40, 0.0, 4.0, 0.0, 4.0)
    N, _ = face_neighbors(F)
    rng = np.random.default_rng(0)
    n = 200
    start = rng.uniform(1.7, 2.3, (n, 2))
    ang = rng.uniform(0, 2 * np.pi, n)
    h_mean = np.mean(np.linalg.norm(X[F[:, [1, 2, 0]]] - X[F], axis=-1))
    dist = 1.55
    assert dist >= 10 * h_mean
    d2 = dist * np.column_stack([np.cos(ang), np.sin(ang)])
    f0, b0 = locate_on_grid(U, F, start)
    res = rw.walk(X, F, N, f0, b0, np.column_stack([d2, np.zeros(n)]))
    assert (res.stop == rw.INSIDE).all() and res.counts()["nan"] == 0
    np.testing.assert_allclose(end_points(X, F, res)[:, :2], start + d2, atol=1e-12)
    np.testing.assert_allclose(res.length, dist, atol=1e-12)


@pytest.mark.parametrize("direction", [(1, 1), (1, -1), (1, 0), (0, 1), (-1, 0), (1, 2), (-2, -1), (-1, 1)])
def test_rays_through_vertices_and_along_edges_give_exact_endpoints(direction):
    X, F, U = grid(10, 10)
    N, _ = face_neighbors(F)
    dvec = np.array(direction, float) * 0.05  # grid spacing 0.1: the lines pass through vertices
    # starts: vertices (exact zeros in bary), edge midpoints, an interior point on a vertex-hitting line
    vert = 5 * 11 + 5  # vertex (0.5, 0.5)
    f_v = np.flatnonzero((F == vert).any(axis=1))
    starts_f, starts_b, starts_p = [], [], []
    for f in f_v:
        b = (F[f] == vert).astype(float)
        starts_f.append(f), starts_b.append(b), starts_p.append(U[vert])
    for f in f_v[:3]:  # edge midpoints of faces around the vertex
        b = np.where(F[f] == vert, 0.5, 0.0)
        b[np.flatnonzero(F[f] != vert)[0]] = 0.5
        starts_f.append(f), starts_b.append(b), starts_p.append(b @ U[F[f]])
    starts_f, starts_b, starts_p = np.array(starts_f), np.array(starts_b), np.array(starts_p)
    for k in (1.0, 2.0, 2.5, 3.0):  # end inside faces, and exactly on vertices / edges
        res = rw.walk(X, F, N, starts_f, starts_b, np.tile(np.r_[k * dvec, 0.0], (len(starts_f), 1)))
        assert res.counts()["nan"] == 0
        assert (res.stop == rw.INSIDE).all(), res.stop_names()
        np.testing.assert_allclose(end_points(X, F, res)[:, :2], starts_p + k * dvec, atol=1e-12)
        assert np.all(res.bary >= 0) and np.allclose(res.bary.sum(axis=1), 1.0)


def test_ray_aimed_off_open_sheet_stops_on_boundary_edge_at_exact_intersection():
    X, F, U = grid(10, 10)
    N, B = face_neighbors(F)
    f0, b0 = locate_on_grid(U, F, [[0.3, 0.4], [0.55, 0.62], [0.5, 0.5]])
    d = np.array([[2.0, 0.5, 0.0], [-0.3, 1.0, 0.0], [-1.0, -1.0, 0.0]])
    res = rw.walk(X, F, N, f0, b0, d)
    assert (res.stop == rw.BOUNDARY).all()
    expected = np.array([[1.0, 0.4 + 0.5 * 0.35], [0.55 - 0.3 * 0.38, 1.0], [0.0, 0.0]])
    np.testing.assert_allclose(end_points(X, F, res)[:, :2], expected, atol=1e-12)
    np.testing.assert_allclose(res.length[:2], [0.35 * np.hypot(2.0, 0.5), 0.38 * np.hypot(0.3, 1.0)],
                               atol=1e-12)
    for f, b in zip(res.face[:2], res.bary[:2]):  # the anchor lies on a boundary edge of its face
        assert any(B[f, i] and b[i] == 0.0 for i in range(3))


@pytest.mark.parametrize("opening_deg", [2.0, 10.0, 30.0, 60.0])
def test_sharp_concave_fold_stops_on_fold_edge_with_crease(opening_deg):
    X2, F, U = grid(16, 7, -1.0, 1.0, 0.0, 1.0)
    bend = np.radians(180.0 - opening_deg)
    X = fold(U[:, 0], U[:, 1], bend)
    N, _ = face_neighbors(F)
    starts = np.array([[-0.5, 0.33], [-0.2, 0.71]])
    f0, b0 = locate_on_grid(U, F, starts)
    # skin driven across the fold: tangential motion in leaf A plus the pull toward leaf B
    for preserve in (True, False):
        res = rw.walk(X, F, N, f0, b0, [[1.5, 0.0, 0.0], [1.5, 0.0, 0.2]], preserve_length=preserve)
        assert (res.stop == rw.CREASE).all()
        np.testing.assert_allclose(unfolded_coords(U, F, res), [[0.0, 0.33], [0.0, 0.71]], atol=1e-12)


def test_degenerate_face_stops_with_degenerate_and_no_nan():
    X, F, U = grid(6, 6)
    N, _ = face_neighbors(F)
    a, b = 2 * 7 + 2, 2 * 7 + 3  # square (2, 2): faces [a, b, d] and [a, d, c]
    f_deg = int(np.flatnonzero((F[:, 0] == a) & (F[:, 1] == b))[0])
    X = X.copy()
    X[b] = 0.5 * (X[a] + X[F[f_deg, 2]])  # b onto the diagonal: face [a, b, d] has zero area
    f_other = f_deg + 1  # [a, d, c], the same square's other triangle, shares the diagonal
    start_f = np.array([f_deg, f_other, f_other])
    start_b = np.array([[0.2, 0.5, 0.3], [0.2, 0.5, 0.3], [0.2, 0.5, 0.3]])
    d = np.array([[0.05, 0.0, 0.0], [0.1, -0.05, 0.0], [-0.1, 0.0, 0.0]])
    res = rw.walk(X, F, N, start_f, start_b, d)
    assert res.counts()["nan"] == 0
    assert res.stop[0] == rw.DEGENERATE and res.face[0] == f_deg
    np.testing.assert_array_equal(res.bary[0], start_b[0])
    assert res.stop[1] == rw.DEGENERATE  # walked into the collapsed face: stopped on its edge
    assert res.stop[2] == rw.INSIDE      # a walk away from it is unaffected


def test_face_budget_stops_with_max_iters():
    X, F, U = grid(20, 20)
    N, _ = face_neighbors(F)
    f0, b0 = locate_on_grid(U, F, [[0.11, 0.13]])
    res = rw.walk(X, F, N, f0, b0, [[0.7, 0.6, 0.0]], max_faces=3)
    assert res.stop[0] == rw.MAX_ITERS and res.faces_crossed[0] == 3


# --- reversibility, drift oracle ----------------------------------------------------------------------------

def test_walk_by_d_then_minus_d_returns_to_start_on_irregular_mesh():
    X, F, U = grid(25, 25)
    rng = np.random.default_rng(1)
    interior = (U[:, 0] > 0) & (U[:, 0] < 1) & (U[:, 1] > 0) & (U[:, 1] < 1)
    X[interior, :2] += rng.uniform(-0.012, 0.012, (interior.sum(), 2))
    N, _ = face_neighbors(F)
    n = 300
    f0 = rng.integers(0, len(F), n)
    b0 = rng.dirichlet([2, 2, 2], n)
    p0 = rw.anchor_points(X, F, f0, b0)
    ang = rng.uniform(0, 2 * np.pi, n)
    d = 0.25 * np.column_stack([np.cos(ang), np.sin(ang), np.zeros(n)])
    inside = np.all((p0[:, :2] + d[:, :2] > 0.01) & (p0[:, :2] + d[:, :2] < 0.99), axis=1)
    fwd = rw.walk(X, F, N, f0[inside], b0[inside], d[inside])
    back = rw.walk(X, F, N, fwd.face, fwd.bary, -d[inside])
    assert (fwd.stop == rw.INSIDE).all() and (back.stop == rw.INSIDE).all()
    assert fwd.faces_crossed.mean() > 5
    np.testing.assert_array_equal(back.face, f0[inside])
    np.testing.assert_allclose(back.bary, b0[inside], atol=1e-11)


def test_walk_across_fold_and_back_along_leaf_b_returns_to_start():
    X2, F, U = grid(16, 7, -1.0, 1.0, 0.0, 1.0)
    bend = np.radians(50.0)
    X = fold(U[:, 0], U[:, 1], bend)
    N, _ = face_neighbors(F)
    f0, b0 = locate_on_grid(U, F, [[-0.6, 0.45]])
    fwd = rw.walk(X, F, N, f0, b0, [[0.9, 0.0, 0.0]])
    back_dir = -0.9 * np.array([[np.cos(bend), 0.0, np.sin(bend)]])  # -d expressed in leaf B's plane
    back = rw.walk(X, F, N, fwd.face, fwd.bary, back_dir)
    assert back.face[0] == f0[0]
    np.testing.assert_allclose(back.bary, b0, atol=1e-12)


def test_rigidly_moving_surface_keeps_anchors_fixed_in_barycentric_terms():
    """No-slide drift oracle (reference §11): skin at S_t(a0) + h n_face walked from the previous anchor."""
    X0, F, U = grid(24, 24, -1.0, 1.0, -1.0, 1.0)
    X0[:, 2] = 0.15 * np.sin(3 * X0[:, 0]) * np.cos(2 * X0[:, 1])  # curved, not flat

    def rigid(t):
        ax = np.array([1.0, 2.0, 0.5]) / np.linalg.norm([1.0, 2.0, 0.5])
        K = np.array([[0, -ax[2], ax[1]], [ax[2], 0, -ax[0]], [-ax[1], ax[0], 0]])
        th = 0.37 * t
        R = np.eye(3) + np.sin(th) * K + (1 - np.cos(th)) * K @ K
        return X0 @ R.T + np.array([0.3, -0.2, 0.5]) * t

    surf = KinematicSurface.from_arrays(F, rigid, source="rigid", frame_count=12)
    rng = np.random.default_rng(2)
    n = 500
    f0 = rng.integers(0, len(F), n)
    b0 = rng.dirichlet([1, 1, 1], n)
    h = 0.05
    f, b = f0.copy(), b0.copy()
    for t in range(1, surf.frame_count):
        X = surf.positions(t)
        skin = surf.point(f0, b0, X) + h * surf.face_normals(X)[f0]
        res = rw.walk_to(X, F, surf.neighbors, f, b, skin)
        f, b = res.face, res.bary
        assert (res.stop == rw.INSIDE).all()
    np.testing.assert_array_equal(f, f0)
    np.testing.assert_allclose(b, b0, atol=1e-8)


# --- self-intersection: projection jumps to the other leaf, the walk does not -----------------------------------

def over_closed_fold(n_y=5):
    """Connected strip whose profile (x, z) folds back through itself: leaf B passes through leaf A.

    Profile: leaf A (-1,0)->(0,0), connector (0,0)->(0.3,0.3), leaf B (0.3,0.3)->(-0.8,-0.3); leaf B crosses
    the plane of leaf A at x = -0.25. Extruded along y in [0, 1]. Face labels: 0 = A, 1 = connector, 2 = B.
    """
    corners = np.array([[-1.0, 0.0], [0.0, 0.0], [0.3, 0.3], [-0.8, -0.3]])
    counts = [7, 3, 9]
    prof, seg_of_cell = [corners[0]], []
    for s, m in enumerate(counts):
        for k in range(1, m + 1):
            prof.append(corners[s] + (corners[s + 1] - corners[s]) * k / m)
            seg_of_cell.append(s)
    prof = np.array(prof)
    _, F, U = grid(len(prof) - 1, n_y)
    iu = np.rint(U[:, 0] * (len(prof) - 1)).astype(int)
    X = np.column_stack([prof[iu, 0], U[:, 1], prof[iu, 1]])
    cell = np.arange(len(F)) // 2 % (len(prof) - 1)
    return X, F, np.array(seg_of_cell)[cell]


def test_self_intersecting_fold_projection_jumps_to_wrong_leaf_but_walk_stays_on_its_leaf():
    from fem_skin.trimesh.closest_point import closest_point

    X, F, leaf = over_closed_fold()
    surf = KinematicSurface.from_arrays(F, X, source="over-closed fold")  # valid: intersection is allowed
    rng = np.random.default_rng(7)
    n = 60
    a_faces = np.flatnonzero(leaf == 0)
    # anchors on leaf A where leaf B passes just above it
    x0 = np.column_stack([rng.uniform(-0.21, -0.15, n), rng.uniform(0.2, 0.8, n), np.zeros(n)])
    A_cells = [locate_on_grid(X[:, :2], F[a_faces], p) for p in x0[:, :2]]
    f0 = a_faces[np.array([c[0][0] for c in A_cells])]
    b0 = np.array([c[1][0] for c in A_cells])
    np.testing.assert_allclose(surf.point(f0, b0, 0), x0, atol=1e-14)
    slide = np.column_stack([rng.uniform(-0.03, 0.03, n), rng.uniform(-0.03, 0.03, n), np.zeros(n)])
    h = 0.04
    skin = x0 + slide + h * surf.face_normals(0)[f0]  # face normal of leaf A is +z
    walked = rw.walk_to(X, F, surf.neighbors, f0, b0, skin)
    projected = closest_point(X, F, skin)
    assert (leaf[projected.face] == 2).all()   # projection jumps to leaf B (closer than h)
    assert (projected.distance < h).all()
    assert (leaf[walked.face] == 0).all()      # the walk follows adjacency: stays on leaf A
    assert (walked.stop == rw.INSIDE).all()
    np.testing.assert_allclose(end_points(X, F, walked), x0 + slide, atol=1e-12)


def test_walk_starting_on_fold_edge_or_fold_vertex_matches_unfolded_straight_line():
    X2, F, U = grid(16, 7, -1.0, 1.0, 0.0, 1.0)
    bend = np.radians(55.0)
    X = fold(U[:, 0], U[:, 1], bend)
    N, _ = face_neighbors(F)
    on_fold = np.flatnonzero(np.abs(U[:, 0]) < 1e-15)
    leaf_a = np.flatnonzero(U[F].mean(axis=1)[:, 0] < 0)
    starts_f, starts_b = [], []
    for f in leaf_a:
        mask = np.isin(F[f], on_fold)
        if mask.sum() == 2:  # an edge on the fold line: start at its midpoint
            starts_f.append(f), starts_b.append(0.5 * mask)
        for i in np.flatnonzero(mask):  # a vertex on the fold line: start there
            starts_f.append(f), starts_b.append(np.eye(3)[i])
    starts_f, starts_b = np.array(starts_f), np.array(starts_b, dtype=float)
    starts_u = np.einsum("ni,nij->nj", starts_b, U[F[starts_f]])
    keep = (starts_u[:, 1] > 0) & (starts_u[:, 1] < 1)  # interior of the fold line
    starts_f, starts_b, starts_u = starts_f[keep], starts_b[keep], starts_u[keep]
    assert np.all(np.abs(starts_u[:, 0]) < 1e-15) and len(starts_f) > 10
    res = rw.walk(X, F, N, starts_f, starts_b, np.tile([0.6, 0.0, 0.0], (len(starts_f), 1)))
    assert (res.stop == rw.INSIDE).all() and res.counts()["nan"] == 0
    np.testing.assert_allclose(unfolded_coords(U, F, res), starts_u + [0.6, 0.0], atol=1e-12)
