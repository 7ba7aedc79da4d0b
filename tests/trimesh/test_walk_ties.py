"""Both surface walks take the same decision for inputs a few ulps apart (issue 17 §1).

Every case here sits exactly on a tie: a start on a vertex or an edge, a drive exactly along an edge
or through vertices, a drive that ends exactly on a vertex, an edge or a crease. Round-off of any
size may fall on either side of such a tie, and which side it falls on depends on the CPU's SIMD
kernels, so each case is walked again with every position, start barycentric and drive moved by a
random -4 .. +4 ulps (``np.nextafter``): the faces, stop codes and crossing counts must be the same
and the end points within 1e-12 h. The unperturbed answers are also checked against the exact
unfolded straight line, so a rule that is consistent but wrong fails too.
"""
import zlib

import numpy as np
import pytest

from fem_skin.trimesh import raywalk as rw
from fem_skin.trimesh import transport as tw
from fem_skin.trimesh.topology import face_neighbors, vertex_face_incidence
from tests.support.surfaces import cone_fan, cylinder_section, fold, grid, locate_on_grid, unfolded_coords

TRIALS = 12
ULPS = 4


def ulp_jitter(a, rng, ulps=ULPS):
    """a with every entry moved by a random whole number of ulps in [-ulps, ulps]."""
    a = np.array(a, dtype=np.float64)
    steps = rng.integers(-ulps, ulps + 1, a.shape)
    for k in range(1, ulps + 1):
        up, down = steps >= k, steps <= -k
        a[up] = np.nextafter(a[up], np.inf)
        a[down] = np.nextafter(a[down], -np.inf)
    return a


def mean_edge(X, F):
    return float(np.mean(np.linalg.norm(X[F[:, [1, 2, 0]]] - X[F], axis=-1)))


def vertex_starts(F, v):
    """Every (face, bary) naming vertex v: one start per incident face."""
    fs = np.flatnonzero((F == v).any(axis=1))
    return fs, (F[fs] == v).astype(float)


def edge_starts(F, a, b, w=0.5):
    """Every (face, bary) on the edge (a, b) at weight w of a: one start per face sharing it."""
    fs = np.flatnonzero((F == a).any(axis=1) & (F == b).any(axis=1))
    return fs, np.where(F[fs] == a, w, 0.0) + np.where(F[fs] == b, 1.0 - w, 0.0)


def assert_same_decisions(walker, X, F, f0, b0, d, seed, **kwargs):
    """The walk of the exact inputs and of TRIALS jittered copies agree; returns the exact result."""
    N, _ = face_neighbors(F)
    ref = walker(X, F, N, f0, b0, d, **kwargs)
    assert ref.counts()["nan"] == 0
    p_ref = rw.anchor_points(X, F, ref.face, ref.bary)
    h = mean_edge(X, F)
    rng = np.random.default_rng(seed)
    for trial in range(TRIALS):
        Xj = ulp_jitter(X, rng)
        res = walker(Xj, F, N, f0, ulp_jitter(b0, rng), ulp_jitter(d, rng), **kwargs)
        where = f"trial {trial}"
        np.testing.assert_array_equal(res.face, ref.face, err_msg=where)
        np.testing.assert_array_equal(res.stop, ref.stop, err_msg=where)
        np.testing.assert_array_equal(res.faces_crossed, ref.faces_crossed, err_msg=where)
        err = np.linalg.norm(rw.anchor_points(Xj, F, res.face, res.bary) - p_ref, axis=1)
        assert err.max() <= 1e-12 * h, (where, err.max() / h)
    return ref


WALKS = {
    "raywalk": (rw.walk, {}),
    "raywalk-scaled": (rw.walk, {"preserve_length": False}),
    "transport": (tw.trace, {}),
}


# --- a flat grid: vertex and edge starts, drives along edges and through vertices -------------------------

GRID_DIRECTIONS = [(1, 0), (0, 1), (-1, 0), (0, -1), (1, 1), (-1, -1), (1, -1), (-1, 1), (1, 2), (-2, -1)]


@pytest.mark.parametrize("walk_name", sorted(WALKS))
@pytest.mark.parametrize("direction", GRID_DIRECTIONS)
def test_grid_ties_take_the_same_decision_under_ulp_jitter(walk_name, direction):
    walker, kwargs = WALKS[walk_name]
    X, F, U = grid(10, 10)
    n = 11
    centre = 5 * n + 5                       # vertex (0.5, 0.5)
    fv, bv = vertex_starts(F, centre)
    fe, be = edge_starts(F, centre, centre + 1)        # horizontal edge midpoint
    fd, bd = edge_starts(F, centre, centre + n + 1)    # diagonal edge, a third of the way
    f0 = np.r_[fv, fe, fd]
    b0 = np.vstack([bv, be, edge_starts(F, centre, centre + n + 1, 2.0 / 3.0)[1]])
    p0 = np.einsum("ni,nij->nj", b0, U[F[f0]])
    for k in (1.0, 2.0, 2.5, 3.0):           # 0.1 grid: ends on vertices, on edges and inside faces
        step = 0.05 * k * np.array(direction, float)
        d = np.tile(np.r_[step, 0.0], (len(f0), 1))
        ref = assert_same_decisions(walker, X, F, f0, b0, d, seed=zlib.crc32(repr((walk_name, direction, k)).encode()),
                                    **kwargs)
        assert (ref.stop == rw.INSIDE).all(), ref.stop_names()
        np.testing.assert_allclose(unfolded_coords(U, F, ref), p0 + step, atol=1e-12)


# --- a folded strip: starts on the fold, drives across and along it, crease at the end of the drive --------

def folded(bend_deg):
    _, F, U = grid(16, 7, -1.0, 1.0, 0.0, 1.0)
    return fold(U[:, 0], U[:, 1], np.radians(bend_deg)), F, U


def fold_line_starts(F, U):
    """Every start on the fold line x = 0 (vertices and edge midpoints) from a face of leaf A."""
    on_fold = np.flatnonzero(np.abs(U[:, 0]) < 1e-15)
    leaf_a = np.flatnonzero(U[F].mean(axis=1)[:, 0] < 0)
    fs, bs = [], []
    for f in leaf_a:
        mask = np.isin(F[f], on_fold)
        if mask.sum() == 2:
            fs.append(f), bs.append(0.5 * mask)
        for i in np.flatnonzero(mask):
            fs.append(f), bs.append(np.eye(3)[i])
    fs, bs = np.array(fs), np.array(bs, dtype=float)
    u = np.einsum("ni,nij->nj", bs, U[F[fs]])
    keep = (u[:, 1] > 0) & (u[:, 1] < 1)
    return fs[keep], bs[keep], u[keep]


@pytest.mark.parametrize("walk_name", sorted(WALKS))
@pytest.mark.parametrize("bend_deg", [55.0, -40.0, 75.0])
def test_starts_on_a_fold_take_the_same_decision_under_ulp_jitter(walk_name, bend_deg):
    walker, kwargs = WALKS[walk_name]
    X, F, U = folded(bend_deg)
    f0, b0, u0 = fold_line_starts(F, U)
    # across the fold (the AVX-512 failure: 12 of 50 starts went 0.344 instead of 0.6) and along it
    for step in ((0.6, 0.0), (0.0, 0.25)):
        keep = u0[:, 1] + step[1] < 1.0       # the drive along the fold stays on the sheet
        d = np.tile(np.r_[step, 0.0], (keep.sum(), 1))
        ref = assert_same_decisions(walker, X, F, f0[keep], b0[keep], d, seed=int(abs(bend_deg)), **kwargs)
        assert (ref.stop == rw.INSIDE).all(), ref.stop_names()
        if walk_name != "raywalk-scaled" or step[0] == 0.0:  # the scaled variant falls short across a fold
            np.testing.assert_allclose(unfolded_coords(U, F, ref), u0[keep] + step, atol=1e-12)


@pytest.mark.parametrize("walk_name", ["raywalk", "raywalk-scaled"])
@pytest.mark.parametrize("opening_deg", [10.0, 60.0])
def test_drive_ending_exactly_on_a_crease_takes_the_same_decision_under_ulp_jitter(walk_name, opening_deg):
    walker, kwargs = WALKS[walk_name]
    X, F, U = folded(180.0 - opening_deg)
    starts = np.array([[-0.5, 0.33], [-0.25, 0.5], [-0.375, 0.25], [-0.125, 0.125 / 7 * 8]])
    f0, b0 = locate_on_grid(U, F, starts)
    for overshoot, stop in ((0.0, rw.INSIDE), (0.3, rw.CREASE)):
        d = np.column_stack([-starts[:, 0] + overshoot, np.zeros(4), np.zeros(4)])
        ref = assert_same_decisions(walker, X, F, f0, b0, d, seed=int(opening_deg), **kwargs)
        assert (ref.stop == stop).all(), ref.stop_names()
        np.testing.assert_allclose(unfolded_coords(U, F, ref), np.column_stack([0 * starts[:, 0], starts[:, 1]]),
                                   atol=1e-12)


@pytest.mark.parametrize("walk_name", sorted(WALKS))
def test_cylinder_starts_on_generators_take_the_same_decision_under_ulp_jitter(walk_name):
    walker, kwargs = WALKS[walk_name]
    X, F, Uu = cylinder_section(radius=1.0, arc=np.pi / 2, n_arc=12, n_len=4)
    chord = Uu[1, 0]
    v = 2 * 13 + 4                           # a vertex on a generator, inside the sheet
    fv, bv = vertex_starts(F, v)
    fe, be = edge_starts(F, v, v + 13)        # the generator edge above it
    f0, b0 = np.r_[fv, fe], np.vstack([bv, be])
    # along the generator (exactly along edges) and around the cylinder (through the edge midpoints)
    for d3 in ([0.0, 0.3, 0.0], [np.cos(4 * np.pi / 24), 0.0, -np.sin(4 * np.pi / 24)]):
        d = np.tile(np.array(d3) * (1.0 if d3[1] else 2.5 * chord), (len(f0), 1))
        ref = assert_same_decisions(walker, X, F, f0, b0, d, seed=3, **kwargs)
        assert (ref.stop == rw.INSIDE).all(), ref.stop_names()


# --- a cone vertex: exact ties between two faces, and lines through an apex with an angle defect ----------

def surface_point(X, F, p2):
    """(face, bary, 3D point) of the point of the fan above the horizontal position p2."""
    f, b = locate_on_grid(X[:, :2], F, [p2])
    return f[0], b[0], b[0] @ X[F[f[0]]]


@pytest.mark.parametrize("walk_name", sorted(WALKS))
def test_cone_apex_ties_take_the_same_decision_under_ulp_jitter(walk_name):
    """Starts on the apex with drives along the edges (two faces contain each such drive equally, by
    symmetry) and between them, and lines through the apex: passing it on one side or the other
    differs by the angle defect, so only a fixed tie rule gives one answer."""
    walker, kwargs = WALKS[walk_name]
    X, F = cone_fan()
    apex_faces, apex_bary = vertex_starts(F, 0)
    f0, b0, d = [], [], []
    for deg in np.arange(0.0, 360.0, 15.0):       # every 60 deg along an edge, 30 deg mid-face
        u = np.array([np.cos(np.radians(deg)), np.sin(np.radians(deg))])
        # horizontal and up (a ridge: no wedge contains the drive, it slides along the best edge),
        # down the slope (along the edges), steeper (two wedges contain it equally)
        for drop in (0.0, 0.5, -0.2, -0.3, -0.6):
            f0 += list(apex_faces)
            b0 += list(apex_bary)
            d += [np.r_[0.5 * u, drop]] * len(apex_faces)
        for back in (0.3, 0.45):                  # a line through the apex: from the far side, across it
            fs, bs, s = surface_point(X, F, -back * u)
            f0.append(fs), b0.append(bs), d.append((X[0] - s) * (1.0 + 0.4 / np.linalg.norm(X[0] - s)))
    f0, b0, d = np.array(f0), np.array(b0), np.array(d)
    ref = assert_same_decisions(walker, X, F, f0, b0, d, seed=zlib.crc32(walk_name.encode()), **kwargs)
    if walk_name == "transport":  # the ray walk may stop where the re-projected drive turns back (crease)
        assert (ref.stop == rw.INSIDE).all(), ref.stop_names()


@pytest.mark.parametrize("walk_name", ["raywalk", "raywalk-scaled"])
@pytest.mark.parametrize("direction", [(1, 0), (0, 1), (1, 1), (-1, 0), (0, -1), (-1, -1)])
def test_a_vertex_start_along_an_edge_ends_in_the_face_on_the_edges_left(walk_name, direction):
    """The tie rule itself: the drive is shifted to its left, so a start on a vertex driven exactly along
    an edge (v, w) walks in the face on the edge's left, the face listing w right after v."""
    walker, kwargs = WALKS[walk_name]
    X, F, U = grid(10, 10)
    N, _ = face_neighbors(F)
    v = 5 * 11 + 5
    w = v + direction[0] + 11 * direction[1]
    fs, bs = vertex_starts(F, v)
    res = walker(X, F, N, fs, bs, np.tile([0.04 * direction[0], 0.04 * direction[1], 0.0], (len(fs), 1)),
                 **kwargs)
    left = [f for f in fs if any(F[f, i] == v and F[f, (i + 1) % 3] == w for i in range(3))]
    assert len(left) == 1
    np.testing.assert_array_equal(res.face, left[0])
    np.testing.assert_allclose(unfolded_coords(U, F, res), np.tile(U[v] + 0.04 * np.array(direction), (len(fs), 1)),
                               atol=1e-12)


def test_ridge_fallback_edge_ties_take_the_first_face_under_ulp_jitter():
    """Step 0's fallback slides along the incident edge most aligned with the drive; a drive bisecting
    two edges is equally aligned with both, and the first incident face must win on every machine."""
    X, F, U = grid(10, 10)
    v = 5 * 11 + 5
    ptr, idx = vertex_face_incidence(F, len(X))
    frame = np.empty(9)
    rng = np.random.default_rng(5)
    for deg in (22.5, 67.5, 112.5 + 90.0):    # between the edges at 0/45, 45/90, 180/225 degrees
        d = np.array([np.cos(np.radians(deg)), np.sin(np.radians(deg)), 0.0])
        ref = rw.best_edge_at_vertex(X, F, ptr, idx, v, d, frame)[:2]
        for _ in range(3 * TRIALS):
            assert rw.best_edge_at_vertex(ulp_jitter(X, rng), F, ptr, idx, v, ulp_jitter(d, rng), frame)[:2] == ref


def left_shifted_crossings(P, F, start, d, tol=1e-9):
    """Edges of the flat mesh (2D positions P) that the segment start -> start + d crosses when it is
    shifted infinitesimally to its left: an independent count of the faces a walk crosses under the
    tie rule. A vertex on the line lies right of the shifted line; an edge met at the segment's very
    start (the start vertex's own edges) is not crossed."""
    edges = np.unique(np.sort(np.vstack([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1), axis=0)
    p, q = P[edges[:, 0]], P[edges[:, 1]]
    side = lambda x: d[0] * (x[:, 1] - start[1]) - d[1] * (x[:, 0] - start[0])  # noqa: E731
    left_p, left_q = side(p) > tol, side(q) > tol
    e = q - p
    denom = d[0] * e[:, 1] - d[1] * e[:, 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        s = ((p[:, 0] - start[0]) * e[:, 1] - (p[:, 1] - start[1]) * e[:, 0]) / denom
    return int(np.count_nonzero((left_p != left_q) & (s > tol) & (s < 1 - tol)))


@pytest.mark.parametrize("walk_name", sorted(WALKS))
def test_lines_through_vertices_of_an_irregular_mesh_pass_them_on_their_left(walk_name):
    """The tie rule checked against an independent count: on a flat irregular mesh, lines from a vertex
    or a face interior exactly through other vertices cross exactly the edges the left-shifted line
    crosses (passing on the right crosses a different number at an irregular vertex), and end at the
    exact straight-line end point."""
    walker, kwargs = WALKS[walk_name]
    X, F, U = grid(12, 12)
    rng = np.random.default_rng(11)
    interior = (U[:, 0] > 0) & (U[:, 0] < 1) & (U[:, 1] > 0) & (U[:, 1] < 1)
    X[interior, :2] += rng.uniform(-0.02, 0.02, (interior.sum(), 2))
    N, _ = face_neighbors(F)
    inner = np.flatnonzero((X[:, 0] > 0.3) & (X[:, 0] < 0.7) & (X[:, 1] > 0.3) & (X[:, 1] < 0.7))
    f0, b0, d, starts = [], [], [], []
    for _ in range(40):
        a, b = rng.choice(inner, 2, replace=False)
        u = X[b, :2] - X[a, :2]
        over = rng.uniform(0.05, 0.2) / np.linalg.norm(u)   # go past vertex b, end inside a face
        if rng.random() < 0.5:                              # from vertex a, in every face around it
            fs, bs = vertex_starts(F, a)
            s = X[a, :2]
        else:                                               # from a face interior on the line a -> b
            s = X[a, :2] - rng.uniform(0.01, 0.05) * u
            fs, bs = locate_on_grid(X[:, :2], F, [s])
        dd = np.r_[X[b, :2] + over * u - s, 0.0]
        f0 += list(fs)
        b0 += list(bs)
        d += [dd] * len(fs)
        starts += [s] * len(fs)
    f0, b0, d, starts = np.array(f0), np.array(b0), np.array(d), np.array(starts)
    if walk_name == "transport":  # a vertex start first rotates round its vertex to the drive's wedge
        keep = b0.max(axis=1) < 1.0 - 1e-9
        f0, b0, d, starts = f0[keep], b0[keep], d[keep], starts[keep]
    ref = walker(X, F, N, f0, b0, d, **kwargs)
    assert (ref.stop == rw.INSIDE).all(), ref.stop_names()
    np.testing.assert_allclose(rw.anchor_points(X, F, ref.face, ref.bary)[:, :2], starts + d[:, :2], atol=1e-12)
    expected = [left_shifted_crossings(X[:, :2], F, s, dd[:2]) for s, dd in zip(starts, d)]
    np.testing.assert_array_equal(ref.faces_crossed, expected)
