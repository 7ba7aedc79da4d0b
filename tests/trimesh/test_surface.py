"""KinematicSurface (fem_skin.trimesh.surface): adjacency, evaluation, and validation errors that name the culprit."""

import meshio
import numpy as np
import pytest

from fem_skin.trimesh.surface import KinematicSurface
from fem_skin.trimesh.topology import SurfaceError, face_neighbors


def grid(nx, ny):
    xs, ys = np.linspace(0, 1, nx + 1), np.linspace(0, 1, ny + 1)
    X = np.array([[x, y, 0.0] for y in ys for x in xs])
    F = []
    for j in range(ny):
        for i in range(nx):
            a = j * (nx + 1) + i
            F += [[a, a + 1, a + nx + 2], [a, a + nx + 2, a + nx + 1]]
    return X, np.array(F)


def test_neighbor_is_the_face_across_the_edge_opposite_each_vertex():
    X = np.array([[0.0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]])
    F = np.array([[0, 1, 2], [0, 2, 3]])
    s = KinematicSurface.from_arrays(F, X)
    np.testing.assert_array_equal(s.neighbors, [[-1, 1, -1], [-1, -1, 0]])
    np.testing.assert_array_equal(s.boundary_edge, s.neighbors < 0)


def test_grid_adjacency_is_symmetric_and_shares_the_opposite_edge():
    X, F = grid(7, 5)
    s = KinematicSurface.from_arrays(F, X)
    nb = 0
    for f in range(len(F)):
        for i in range(3):
            g = s.neighbors[f, i]
            if g < 0:
                nb += 1
                continue
            edge = {F[f, (i + 1) % 3], F[f, (i + 2) % 3]}
            assert edge <= set(F[g])
            j = int(np.flatnonzero(~np.isin(F[g], list(edge)))[0])
            assert s.neighbors[g, j] == f
    assert nb == 2 * (7 + 5)  # boundary edges of the 7 x 5 grid


def test_point_and_face_normals_evaluate_anchors_per_frame():
    X, F = grid(3, 3)
    frames = np.stack([X, X * 2.0 + [0, 0, 1.0]])
    s = KinematicSurface.from_arrays(F, frames, source="scaled")
    b = np.array([[0.2, 0.3, 0.5], [1.0, 0.0, 0.0]])
    f = np.array([4, 7])
    p0 = s.point(f, b, 0)
    np.testing.assert_allclose(s.point(f, b, 1), 2 * p0 + [0, 0, 1.0], atol=1e-15)
    np.testing.assert_allclose(s.point(f, b, s.positions(1)), s.point(f, b, 1))
    np.testing.assert_allclose(s.face_normals(1), np.tile([0, 0, 1.0], (len(F), 1)))
    assert s.frame_count == 2
    with pytest.raises(IndexError):
        s.positions(2)


def test_non_manifold_edge_error_names_edge_and_faces():
    X = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1]])
    F = np.array([[0, 1, 2], [1, 0, 3], [0, 1, 4]])
    with pytest.raises(SurfaceError, match=r"fin: non-manifold edge \(0, 1\).*\[0, 1, 2\]"):
        KinematicSurface.from_arrays(F, X, source="fin")


def test_inconsistent_orientation_error_names_both_faces():
    X = np.array([[0.0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]])
    F = np.array([[0, 1, 2], [0, 3, 2]])  # second face flipped
    with pytest.raises(SurfaceError, match=r"orientation: faces 0 and 1 .*edge \(2, 0\)"):
        KinematicSurface.from_arrays(F, X, source="flip")


def test_nan_coordinate_error_names_frame_and_vertex():
    X, F = grid(3, 3)
    frames = np.stack([X, X, X])
    frames[2, 5, 1] = np.nan
    with pytest.raises(SurfaceError, match=r"anim \(frame 2\): non-finite coordinate at vertex 5"):
        KinematicSurface.from_arrays(F, frames, source="anim")


def test_callable_frames_are_validated_before_use():
    X, F = grid(3, 3)

    def frame(k):
        Y = X.copy()
        if k == 3:
            Y[7, 2] = np.inf
        return Y

    s = KinematicSurface.from_arrays(F, frame, source="rig", frame_count=5)
    s.positions(2)
    with pytest.raises(SurfaceError, match=r"rig \(frame 3\): non-finite coordinate at vertex 7"):
        s.positions(3)
    with pytest.raises(SurfaceError, match=r"frame 1\): positions have shape \(15, 3\)"):
        KinematicSurface.from_arrays(F, lambda k: X[1:] if k == 1 else X, frame_count=2).positions(1)


def test_zero_area_face_at_rest_error_names_the_face():
    X, F = grid(3, 3)
    X[4] = 0.5 * (X[0] + X[5])  # vertex 4 onto the diagonal 0-5: face [0, 5, 4] has zero area
    k = int(np.flatnonzero((F == [0, 5, 4]).all(axis=1))[0])
    with pytest.raises(SurfaceError, match=rf"collapsed \(frame 0\): zero-area face {k} \[0, 5, 4\]"):
        KinematicSurface.from_arrays(F, X, source="collapsed")


def test_zero_area_face_after_rest_is_accepted():
    X, F = grid(3, 3)
    Y = X.copy()
    Y[4] = 0.5 * (X[0] + X[5])
    s = KinematicSurface.from_arrays(F, np.stack([X, Y]))
    assert s.frame_count == 2


def write_obj_frames(folder, X, F, numbers):
    for k in numbers:
        meshio.write(folder / f"skin_{k}.obj", meshio.Mesh(X + [0.0, 0.0, 0.1 * k], [("triangle", F)]))


def test_folder_of_obj_files_loads_in_numeric_order(tmp_path):
    X, F = grid(4, 3)
    write_obj_frames(tmp_path, X, F, [10, 2, 1])
    (tmp_path / "notes.txt").write_text("not a mesh")
    s = KinematicSurface.from_folder(tmp_path)
    assert s.frame_count == 3
    np.testing.assert_allclose(s.positions(2)[:, 2], 1.0)  # skin_10 is last, not second
    np.testing.assert_allclose(s.positions(1)[:, 2], 0.2)
    np.testing.assert_array_equal(s.faces, F)


def test_topology_change_in_a_file_names_file_frame_and_face(tmp_path):
    X, F = grid(4, 3)
    write_obj_frames(tmp_path, X, F, [1, 2])
    G = F.copy()
    G[6] = G[6, [0, 2, 1]]  # same vertices, different face
    meshio.write(tmp_path / "skin_3.obj", meshio.Mesh(X, [("triangle", G)]))
    with pytest.raises(SurfaceError, match=r"skin_3\.obj \(frame 2\): topology change at face 6"):
        KinematicSurface.from_folder(tmp_path)


def test_nan_in_obj_file_names_the_file_and_frame(tmp_path):
    X, F = grid(2, 2)
    write_obj_frames(tmp_path, X, F, [0, 1])
    Y = X.copy()
    Y[4, 0] = np.nan
    meshio.write(tmp_path / "skin_2.obj", meshio.Mesh(Y, [("triangle", F)]))
    with pytest.raises(SurfaceError, match=r"skin_2\.obj \(frame 2\): non-finite coordinate at vertex 4"):
        KinematicSurface.from_folder(tmp_path)


@pytest.mark.parametrize("field", ["position", "displacement"])
def test_xdmf_time_series_positions_from_position_or_displacement(tmp_path, monkeypatch, field):
    monkeypatch.chdir(tmp_path)  # meshio 5.0's TimeSeriesWriter puts the .h5 file in the working directory
    X, F = grid(3, 2)
    path = tmp_path / "surface.xdmf"
    shifts = [np.array([0.0, 0.0, 0.1 * k]) for k in range(3)]
    with meshio.xdmf.TimeSeriesWriter(str(path)) as w:
        w.write_points_cells(X, [("triangle", F)])
        for k, s in enumerate(shifts):
            value = X + s if field == "position" else np.tile(s, (len(X), 1))
            w.write_data(float(k), point_data={field: value})
    surf = KinematicSurface.from_xdmf(path)
    assert surf.frame_count == 3
    for k, s in enumerate(shifts):
        np.testing.assert_allclose(surf.positions(k), X + s)


def test_face_neighbors_works_on_bare_face_arrays():
    _, F = grid(2, 1)
    N, B = face_neighbors(F)
    assert N.shape == (4, 3) and B.sum() == 6
