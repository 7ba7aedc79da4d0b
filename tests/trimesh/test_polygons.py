"""Polygon meshes to triangles (fem_skin/trimesh/polygons.py): every face split into n − 2
triangles of its own vertices, keeping its winding and area, the same split whatever a few ulps
or a rigid motion do to the points, and the face map back to the original faces."""
import numpy as np
import pytest

from fem_skin.trimesh.polygons import check_polygons, polygon_edge_check, triangulate
from fem_skin.trimesh.topology import SurfaceError
from fem_skin.trimesh.geometry import rotation_matrix
from tests.support.usd_files import grid_quads


def _newell(p):
    return np.cross(p, np.roll(p, -1, axis=0)).sum(axis=0)


def _check_split(points, counts, indices, tris, faces):
    """Against an independent reading of the faces: each face's triangles use its vertices only,
    there are n − 2 of them, they wind with the face, and their areas add up to the face's."""
    o = np.concatenate([[0], np.cumsum(counts)])
    assert len(tris) == int(np.sum(np.asarray(counts) - 2))
    assert np.array_equal(np.bincount(faces.triangle_face, minlength=len(counts)), np.asarray(counts) - 2)
    for k in range(len(counts)):
        face = indices[o[k]:o[k + 1]]
        mine = tris[faces.triangle_face == k]
        assert set(mine.ravel()) <= set(face)
        n = _newell(points[face])
        p = points[mine]
        cr = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
        assert np.all(cr @ n > 0), (k, face, mine)
        assert np.isclose(np.linalg.norm(cr, axis=1).sum(), np.linalg.norm(n), rtol=1e-12)


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("n", [(1, 1), (3, 2), (7, 5)])
def test_quad_sheets_split_within_each_face_keeping_winding_and_area(seed, n):
    rng = np.random.default_rng(seed)
    P, counts, idx = grid_quads(*n)
    P[:, :2] += rng.uniform(-0.3, 0.3, (len(P), 2)) / max(n)     # in-plane jitter: darts appear
    R = rotation_matrix(rng.normal(size=3), rng.uniform(0, np.pi))
    P = P @ R.T + rng.normal(size=3)
    tris, faces = triangulate(counts, idx, P)
    _check_split(P, counts, idx, tris, faces)
    # the same split after a rigid motion and after a few ulps of noise: the rule is geometric
    # only through the sign of the folds it avoids
    R2 = rotation_matrix(rng.normal(size=3), 1.0)
    assert np.array_equal(triangulate(counts, idx, P @ R2.T + 5.0)[0], tris)
    wiggle = P * (1 + rng.integers(-4, 5, P.shape) * np.finfo(float).eps)
    assert np.array_equal(triangulate(counts, idx, wiggle)[0], tris)


def test_convex_quads_take_the_diagonal_from_the_first_vertex_and_darts_the_other():
    P = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float)
    assert triangulate([4], [0, 1, 2, 3], P)[0].tolist() == [[0, 1, 2], [0, 2, 3]]
    for reflex in (1, 3):                       # vertex 1 or 3 pushed inside: 0–2 would fold over
        D = P.copy()
        D[reflex] = [0.6, 0.7, 0] if reflex == 1 else [0.7, 0.6, 0]   # past the 0–2 diagonal
        tris, faces = triangulate([4], [0, 1, 2, 3], D)
        assert sorted(map(sorted, tris.tolist())) == [[0, 1, 3], [1, 2, 3]]
        _check_split(D, [4], np.arange(4), tris, faces)


@pytest.mark.parametrize("seed", range(20))
def test_star_shaped_ngons_are_ear_clipped_and_convex_ones_fanned(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(5, 12))
    ang = np.sort(rng.uniform(0, 2 * np.pi, n))
    r = rng.uniform(0.3, 1.0, n)                # star-shaped about the origin: simple, often reflex
    P = np.column_stack([r * np.cos(ang), r * np.sin(ang), np.zeros(n)])
    tris, faces = triangulate([n], np.arange(n), P)
    _check_split(P, [n], np.arange(n), tris, faces)
    circle = np.column_stack([np.cos(ang), np.sin(ang), np.zeros(n)])
    fan = triangulate([n], np.arange(n), circle)[0]
    assert fan.tolist() == [[0, k, k + 1] for k in range(1, n - 1)]


def test_left_handed_faces_are_reversed_from_their_first_vertex():
    P, counts, idx = grid_quads(2, 2)
    right, _ = triangulate(counts, idx, P)
    # the same quads written clockwise (what orientation = "leftHanded" means)
    cw = np.concatenate([np.concatenate([q[:1], q[:0:-1]]) for q in idx.reshape(-1, 4)])
    left, faces = triangulate(counts, cw, P, left_handed=True)
    assert np.array_equal(left, right)
    assert faces.left_handed and np.array_equal(faces.indices, cw)


def test_a_mixed_mesh_keeps_the_map_back_to_its_faces():
    P = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [0, 1, 0], [1, 1, 0], [2, 1, 0], [3, 0.5, 0]], float)
    counts, idx = [4, 3, 4], np.array([0, 1, 4, 3, 2, 6, 5, 1, 2, 5, 4])
    tris, faces = triangulate(counts, idx, P)
    assert faces.triangle_face.tolist() == [0, 0, 1, 2, 2]
    assert [faces.face(k).tolist() for k in range(3)] == [[0, 1, 4, 3], [2, 6, 5], [1, 2, 5, 4]]
    _check_split(P, counts, idx, tris, faces)
    polygon_edge_check(faces, "mixed")


def test_bad_faces_are_named():
    with pytest.raises(SurfaceError, match="face 1 has 2 vertices"):
        check_polygons([3, 2], [0, 1, 2, 0, 1], 3, "m")
    with pytest.raises(SurfaceError, match="face 0 refers to vertex 7"):
        check_polygons([3], [0, 1, 7], 3, "m")
    with pytest.raises(SurfaceError, match="face 1 repeats vertex 2"):
        check_polygons([3, 4], [0, 1, 2, 0, 2, 3, 2], 4, "m")
    with pytest.raises(SurfaceError, match="add up to 6 but there are 5"):
        check_polygons([3, 3], [0, 1, 2, 0, 1], 3, "m")


def test_non_manifold_and_flipped_neighbours_are_named_by_original_face():
    P, counts, idx = grid_quads(2, 1)            # quads 0 = (0, 2, 3, 1), 1 = (2, 4, 5, 3)
    P = np.vstack([P, [[0.5, 0.5, 1.0]]])
    fin = np.array([2, 3, 6])                    # a third face on the shared edge (2, 3)
    _, faces = triangulate([4, 4, 3], np.concatenate([idx, fin]), P)
    with pytest.raises(SurfaceError, match=r"non-manifold edge \(2, 3\) is shared by 3 faces \[0, 1, 2\]"):
        polygon_edge_check(faces, "m")
    flipped = idx.copy()
    flipped[4:] = flipped[4:][::-1]
    _, faces = triangulate(counts, flipped, P[:6])
    with pytest.raises(SurfaceError, match="inconsistent orientation: faces 0 and 1"):
        polygon_edge_check(faces, "m")
