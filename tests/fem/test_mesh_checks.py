"""Meshes that occupy the same space twice are refused naming the elements, before dolfinx
sees them (issue 17: a mesh file with a duplicated tet aborted the process in malloc, SIGABRT,
exit 134; duplicated triangles were a RuntimeError traceback), and every valid mesh passes:
grids in several sizes, perturbed by a few ulps and jittered, and the gmsh shapes."""
import subprocess
import sys

import meshio
import numpy as np
import pytest

from fem_skin.fem.mesh import MeshError, check_mesh, grid_box, grid_sheet, read_meshio
from fem_skin.trimesh.surface import KinematicSurface
from fem_skin.trimesh.topology import SurfaceError
from tests.support.paths import ROOT

SIZES = [(1, 1, 1), (2, 1, 1), (2, 2, 2), (3, 2, 4)]


def _jittered(n, seed, amount=0.2):
    """A grid box with interior vertices moved by up to ``amount`` of the spacing (still valid)."""
    d = grid_box(n)
    rng = np.random.default_rng(seed)
    h = 1.0 / max(n)
    inner = np.all((d.points > 1e-9) & (d.points < 1 - 1e-9), axis=1)
    d.points[inner] += rng.uniform(-amount, amount, (inner.sum(), 3)) * h
    return d


@pytest.mark.parametrize("n", SIZES)
def test_valid_grids_pass_also_jittered_and_a_few_ulps_off(n):
    rng = np.random.default_rng(7)
    for seed in range(3):
        d = _jittered(n, seed)
        check_mesh(d.points, d.cells, "grid")
        ulps = rng.integers(-4, 5, d.points.shape)
        p = d.points.copy()
        for _ in range(4):
            p = np.where(ulps > 0, np.nextafter(p, np.inf), np.where(ulps < 0, np.nextafter(p, -np.inf), p))
            ulps -= np.sign(ulps)
        check_mesh(p, d.cells, "grid")


@pytest.mark.parametrize("shape", ["box", "cylinder", "sphere", "bicep", "bipennate"])
def test_gmsh_shapes_pass(shape):
    from meshes import gmsh_shapes
    a = gmsh_shapes.load(gmsh_shapes.generate(shape))
    check_mesh(a.points, a.tets, shape)


@pytest.mark.parametrize("n", SIZES)
def test_a_duplicated_tet_is_named_in_any_vertex_order(n):
    rng = np.random.default_rng(sum(n))
    d = grid_box(n)
    for _ in range(3):
        k = int(rng.integers(len(d.cells)))
        copy = d.cells[k][rng.permutation(4)]
        at = int(rng.integers(len(d.cells) + 1))
        cells = np.insert(d.cells, at, copy, axis=0)
        first, second = sorted((k + (k >= at), at))
        with pytest.raises(MeshError, match=rf"elements {first} and {second} are duplicates"):
            check_mesh(d.points, cells, "m")


def test_a_tet_on_the_same_side_of_a_face_or_poking_into_others_is_named():
    from fem_skin.trimesh.topology import boundary_faces
    rng = np.random.default_rng(3)
    d = _jittered((3, 3, 3), 0)
    tris, cell_of = boundary_faces(d.cells)
    for _ in range(5):
        j = int(rng.integers(len(tris)))
        k, c = int(cell_of[j]), d.cells[cell_of[j]]
        # a new tet on the boundary face j of tet k, its apex inside tet k: the same side
        w = rng.dirichlet(np.ones(4))
        apex = w @ d.points[c]
        points = np.vstack([d.points, apex])
        cells = np.vstack([d.cells, [*tris[j], len(d.points)]])
        with pytest.raises(MeshError, match=rf"elements {k} and {len(d.cells)} lie on the same side"):
            check_mesh(points, cells, "m")
        # on an interior face of tet k: that face is then shared by three tets
        inner = [f for f in ([0, 1, 2], [0, 1, 3], [0, 2, 3], [1, 2, 3])
                 if not any(set(c[f]) == set(t) for t in tris[cell_of == k])][0]
        cells = np.vstack([d.cells, [*c[inner], len(d.points)]])
        with pytest.raises(MeshError, match=rf"is shared by 3 elements \(.*{k}.*{len(d.cells)}\): they overlap"):
            check_mesh(points, cells, "m")
        # a floating tet with all new vertices around that apex, inside tet k
        small = apex + 0.01 * (d.points[c] - apex)
        points = np.vstack([d.points, small])
        cells = np.vstack([d.cells, len(d.points) + np.arange(4)])
        with pytest.raises(MeshError, match=rf"lies inside element {k} "):
            check_mesh(points, cells, "m")


def test_a_tet_wrapping_an_interior_edge_twice_is_named():
    """Two copies of the fan of tets around an interior edge, the copy's outer vertices
    duplicated: no face is shared three times, but the edge is wrapped by 720 degrees."""
    d = grid_box((2, 2, 2))
    centre = int(np.argmin(np.linalg.norm(d.points - 0.5, axis=1)))
    fan = d.cells[np.any(d.cells == centre, axis=1)]
    other = next(v for v in fan[0] if v != centre)
    around = fan[np.any(fan == other, axis=1)]
    rim = np.setdiff1d(np.unique(around), [centre, other])
    new = {v: len(d.points) + i for i, v in enumerate(rim)}
    copy = np.vectorize(lambda v: new.get(v, v))(around)
    points = np.vstack([d.points, d.points[rim] + 1e-3 * (d.points[rim] - d.points[centre])])
    cells = np.vstack([d.cells, copy])
    with pytest.raises(MeshError, match=r"overlap"):
        check_mesh(points, cells, "m")


def test_duplicated_triangles_are_named_and_branching_or_folded_sheets_pass():
    s = grid_sheet((3, 3))
    check_mesh(s.points, s.cells, "sheet")
    folded = s.points.copy()
    folded[folded[:, 0] > 0.5, 2] = folded[folded[:, 0] > 0.5, 0] - 0.5     # a crease
    check_mesh(folded, s.cells, "sheet")
    branch = np.vstack([s.points, [[0.0, 0.0, 1.0]]])                        # a third sheet on an edge
    check_mesh(branch, np.vstack([s.cells, [[s.cells[0][0], s.cells[0][1], len(s.points)]]]), "sheet")
    with pytest.raises(MeshError, match=r"elements 4 and 18 are duplicates"):
        check_mesh(s.points, np.vstack([s.cells, s.cells[4][[2, 0, 1]]]), "sheet")


def test_a_mesh_file_with_a_duplicated_tet_is_exit_2_not_a_native_crash(tmp_path):
    d = grid_box((2, 2, 2))
    cells = np.vstack([d.cells, d.cells[5]])
    meshio.write(tmp_path / "dup.msh", meshio.Mesh(d.points, [("tetra", cells)],
                 cell_data={"gmsh:physical": [np.ones(len(cells), np.int32)],
                            "gmsh:geometrical": [np.ones(len(cells), np.int32)]}),
                 file_format="gmsh22", binary=False)
    scene = tmp_path / "s.toml"
    scene.write_text('[mesh]\nfile = "dup.msh"\n[[materials]]\nmodel = "snh"\nyoungs_modulus = 1.0\n'
                     'poisson_ratio = 0.3\n[effects.elasticity]\n[[effects.attachments]]\nwhere = "x[0] < 1e-9"\n')
    r = subprocess.run([sys.executable, "-m", "fem_skin", "run", str(scene), "--out", str(tmp_path / "o"),
                        "--quiet"], capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert r.returncode == 2, (r.returncode, r.stderr[-2000:])
    assert r.stderr.startswith("fem-skin: error: ") and r.stderr.count("\n") == 1
    assert "mesh.file" in r.stderr and "elements 5 and 48 are duplicates" in r.stderr


def _obj(tmp_path, name, cut_faces=None):
    s = grid_sheet((8, 8))
    path = tmp_path / name
    meshio.write(path, meshio.Mesh(s.points, [("triangle", s.cells)]))
    if cut_faces is not None:                  # the file cut after its first faces
        text = path.read_text()
        at = 0
        for _ in range(cut_faces + 1):
            at = text.index("\nf ", at) + 1
        path.write_text(text[:at - 1])
    return path, len(s.cells)


@pytest.mark.parametrize("kept", [1, 3, 64])
def test_a_truncated_obj_is_refused_as_a_mesh_and_as_a_kinematic_frame(tmp_path, kept):
    """Cut after ``kept`` of 128 faces: vertices no face holds. (Cut so late that every vertex
    is still used, a file is a valid mesh with a hole; cut inside a line, it is the next test.)"""
    full, n = _obj(tmp_path, "full.obj")
    assert len(read_meshio(full).cells) == n
    cut, _ = _obj(tmp_path, "cut.obj", kept)
    with pytest.raises(MeshError, match=rf"vertices belong to no triangle .*truncated\? \({kept} triangles read\)"):
        read_meshio(cut)
    frames = tmp_path / "frames"
    frames.mkdir()
    _obj(frames, "f_0000.obj", kept)
    with pytest.raises(SurfaceError, match=r"vertices belong to no face .*truncated"):
        KinematicSurface.from_folder(frames)


@pytest.mark.parametrize("extra", [4, 6, 9])
def test_an_obj_cut_inside_its_last_face_is_refused(tmp_path, extra):
    full, n = _obj(tmp_path, "full.obj")
    text = full.read_text()
    at = text.rindex("\nf ")
    (tmp_path / "cut.obj").write_text(text[:at + extra])
    with pytest.raises(MeshError, match=r"holds 1 polygon cells besides its 127 triangle cells"):
        read_meshio(tmp_path / "cut.obj")


def test_a_tet_xdmf_is_not_a_kinematic_surface(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)             # meshio writes the series' HDF5 file here
    d = grid_box((2, 2, 2))
    path = tmp_path / "tets.xdmf"
    with meshio.xdmf.TimeSeriesWriter(path.name) as w:
        w.write_points_cells(d.points, [("tetra", d.cells)])
        w.write_data(0.0, point_data={"position": d.points})
    with pytest.raises(SurfaceError, match=r"no triangle cells in the XDMF grid \(its cells: tetra"):
        KinematicSurface.from_xdmf(path)
    (tmp_path / "junk.xdmf").write_text("<Xdmf><Domain><Grid")
    with pytest.raises(SurfaceError, match=r"not a readable XDMF time series"):
        KinematicSurface.from_xdmf(tmp_path / "junk.xdmf")
