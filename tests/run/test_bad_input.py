"""Every bad input stops with exit 2 and one message naming the file and the key or element,
never a traceback, before any work (issue 8 part 2). Each case runs the real command line."""
import errno
import logging
import pathlib

import meshio
import numpy as np
import pytest

from fem_skin.cli import main
from fem_skin.fem.mesh import orient, read_meshio
from fem_skin.run.scene import SceneError, load_scene

GOOD = """
name = "t"
[mesh]
generator = "grid_box"
params = { n = [1, 1, 1] }
[[materials]]
model = "snh"
youngs_modulus = 10.0
poisson_ratio = 0.3
[time]
frames = 1
[output]
xdmf = false
png_frames = []
[effects.elasticity]
[[effects.attachments]]
where = "x[0] < 1e-9"
[[effects.attachments]]
where = "x[0] > 1 - 1e-9"
components = [0]
displacement = ["0.1 * t"]
"""
UNIT_TET = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])


def run_cli(capsys, *argv):
    """(exit code, stderr) of ``fem-skin ...``."""
    code = main([str(a) for a in argv])
    err = capsys.readouterr().err
    return code, err


def assert_clean(err, *names):
    assert "Traceback" not in err
    assert err.startswith("fem-skin: error: ") and err.count("\n") == 1, err
    for n in names:
        assert str(n) in err, (n, err)


def scene_file(tmp_path, text=GOOD, name="scene.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def with_mesh_file(tmp_path, mesh_name):
    return scene_file(tmp_path, GOOD.replace('generator = "grid_box"\nparams = { n = [1, 1, 1] }',
                                             f'file = "{mesh_name}"'))


def write_tets(path, points, tets):
    meshio.write(path, meshio.Mesh(points, [("tetra", np.asarray(tets))],
                                   cell_data={"gmsh:physical": [np.ones(len(tets), np.int32)],
                                              "gmsh:geometrical": [np.ones(len(tets), np.int32)]}),
                 file_format="gmsh22", binary=False)


# -- the scene file itself ----------------------------------------------------------------------

def test_scene_not_utf8(tmp_path, capsys):
    p = tmp_path / "scene.toml"
    p.write_bytes(GOOD.encode().replace(b'name = "t"', b'name = "\xff\xfe"'))
    code, err = run_cli(capsys, "run", p, "--out", tmp_path / "o")
    assert code == 2
    assert_clean(err, p, "UTF-8", "line 2")


def test_scene_path_is_folder(tmp_path, capsys):
    code, err = run_cli(capsys, "run", tmp_path, "--out", tmp_path / "o")
    assert code == 2
    assert_clean(err, tmp_path, "folder")


# -- mesh files ---------------------------------------------------------------------------------

@pytest.mark.parametrize("name,content", [
    ("bad.msh", b"$MeshFormat\nthis is not a mesh\n"),
    ("empty.msh", b""),
    ("bad.vtu", b"<VTKFile garbage"),
    ("random.msh", bytes(range(256)) * 4),
])
def test_unreadable_mesh_file(tmp_path, capsys, name, content):
    (tmp_path / name).write_bytes(content)
    code, err = run_cli(capsys, "run", with_mesh_file(tmp_path, name), "--out", tmp_path / "o")
    assert code == 2
    assert_clean(err, "mesh.file", tmp_path / name)


def test_mesh_path_is_folder_or_toml(tmp_path, capsys):
    (tmp_path / "meshdir").mkdir()
    code, err = run_cli(capsys, "run", with_mesh_file(tmp_path, "meshdir"), "--out", tmp_path / "o")
    assert code == 2
    assert_clean(err, "mesh.file", tmp_path / "meshdir", "folder")
    code, err = run_cli(capsys, "run", with_mesh_file(tmp_path, "scene.toml"), "--out", tmp_path / "o")
    assert code == 2
    assert_clean(err, "mesh.file", tmp_path / "scene.toml")


@pytest.mark.parametrize("points,tets,message", [
    # tet 1 is flat: its fourth vertex lies in the plane of the first three
    (np.vstack([UNIT_TET, [[0.5, 0.5, 0.0]]]), [[0, 1, 2, 3], [0, 1, 2, 4]], "element 1 has zero volume"),
    (UNIT_TET, [[0, 1, 2, 3], [0, 1, 1, 3]], "element 1 repeats a vertex"),
    (np.vstack([UNIT_TET, [[np.nan, 0.0, 1.0]]]), [[0, 1, 2, 3], [1, 2, 3, 4]], "vertex 4"),
])
def test_bad_tets_named(tmp_path, capsys, points, tets, message):
    write_tets(tmp_path / "m.msh", points, tets)
    code, err = run_cli(capsys, "run", with_mesh_file(tmp_path, "m.msh"), "--out", tmp_path / "o")
    assert code == 2
    assert_clean(err, "mesh.file", tmp_path / "m.msh", message)


def test_inverted_tet_is_reoriented_loudly(tmp_path, caplog):
    """An inverted tet in a file is flipped by the one orientation rule (fem_skin.fem.mesh.orient)
    shared by both readers, counted on MeshData.reoriented and named in a warning."""
    from meshes import gmsh_shapes
    # tet 1 is inverted (det < 0); tets 0 and 2 share faces with it and with each other from
    # opposite sides (an inverted duplicate of tet 1 would be refused as a duplicate)
    pts = np.vstack([UNIT_TET, [[1.0, 1.0, 1.0], [-1.0, 0.0, 0.0]]])
    tets = np.array([[0, 1, 2, 3], [1, 3, 2, 4], [0, 2, 5, 3]])
    det = lambda c: np.linalg.det(pts[c[:, 1:]] - pts[c[:, :1]])  # noqa: E731
    assert (det(tets) < 0).tolist() == [False, True, False]
    write_tets(tmp_path / "inv.msh", pts, tets)
    with caplog.at_level(logging.WARNING):
        data = read_meshio(tmp_path / "inv.msh")
    assert data.reoriented == 1
    assert "1 inverted tetrahedra re-oriented (elements 1)" in caplog.text
    assert (det(data.cells) > 0).all()
    assert sorted(data.cells[1]) == [1, 2, 3, 4]
    arrays = gmsh_shapes.load(tmp_path / "inv.msh")
    assert arrays.reoriented == 1
    np.testing.assert_array_equal(arrays.tets, data.cells)       # the same rule in both readers
    np.testing.assert_array_equal(arrays.tets, orient(pts, tets)[0])


# -- generators ---------------------------------------------------------------------------------

@pytest.mark.parametrize("params,message", [
    ("n = [0, 3, 3]", "parameter 'n'"),
    ("n = [-2, 3, 3]", "parameter 'n'"),
    ("n = [2, 2]", "parameter 'n'"),
    ("n = [1, 1, 1], size = [1.0, 0.0, 1.0]", "parameter 'size'"),
    ("n = [1, 1, 1], origin = [nan, 0.0, 0.0]", "parameter 'origin'"),
])
def test_grid_counts_and_sizes(tmp_path, capsys, params, message):
    p = scene_file(tmp_path, GOOD.replace("n = [1, 1, 1]", params))
    code, err = run_cli(capsys, "run", p, "--out", tmp_path / "o")
    assert code == 2
    assert_clean(err, p, "mesh.params", message)


@pytest.mark.parametrize("params,message", [
    ("h = 0.0", "'h' must be a positive length"),
    ("h = -0.1", "'h' must be a positive length"),
    ("h = 1e-9", "'h' = 1e-09 is below"),
    ("lx = inf", "'lx' must be a finite number"),
    ("hh = 0.1", "unknown parameter 'hh'"),
])
def test_gmsh_parameters_checked_before_gmsh(tmp_path, capsys, monkeypatch, params, message):
    from meshes import gmsh_shapes
    monkeypatch.setattr(gmsh_shapes, "_write_mesh", lambda *a: pytest.fail("gmsh was called"))
    p = scene_file(tmp_path, GOOD.replace('"grid_box"', '"box"').replace("n = [1, 1, 1]", params))
    code, err = run_cli(capsys, "run", p, "--out", tmp_path / "o")
    assert code == 2
    assert_clean(err, p, "mesh.params", message)


# -- expressions, regions -----------------------------------------------------------------------

def test_where_of_wrong_shape(tmp_path, capsys, monkeypatch):
    """A bare vector is refused by the compiler; a value of another shape (a guard: the grammar
    gives one value per point) is refused by fields.at_points, naming the key."""
    p = scene_file(tmp_path, GOOD.replace('where = "x[0] < 1e-9"', 'where = "x"'))
    code, err = run_cli(capsys, "run", p, "--out", tmp_path / "o")
    assert code == 2
    assert_clean(err, p, "effects.attachments[0].where", "'x' is a point")
    from fem_skin.config import expressions
    from fem_skin.config import fields
    monkeypatch.setattr(expressions, "evaluate", lambda expr, where, names, x, **kw: x)
    with pytest.raises(SceneError, match=r"key 'w': 'x\[0\]' gives shape \(3, 4\), expected one value per point \(4,\)"):
        fields.at_points("x[0]", "key 'w'", np.zeros((4, 3)), dtype=bool)


@pytest.mark.parametrize("region,message", [('"belly"', "has no region 'belly'"), ("7", "region 7 has no cells")])
def test_region_without_cells(tmp_path, capsys, region, message):
    p = scene_file(tmp_path, GOOD.replace("poisson_ratio = 0.3", f"poisson_ratio = 0.3\nregion = {region}"))
    code, err = run_cli(capsys, "run", p, "--out", tmp_path / "o")
    assert code == 2
    assert_clean(err, p, "materials[0].region", message)


# -- --set, solver and time keys ----------------------------------------------------------------

@pytest.mark.parametrize("setting,names", [
    ('effects.attachments.where="x[1] < 0"', ["effects.attachments", "effects.attachments[0].where"]),
    ('materials.model="arap"', ["materials", "materials[0].model"]),
    ('materials[3].model="arap"', ["materials[3]", "1 element"]),
    ('materials[0].youngs_modulus=-1.0', ["materials[0].youngs_modulus"]),
    ('materials[x].model="arap"', ["materials[x]", "not a key"]),
    ('time.frames', ["KEY=VALUE"]),
])
def test_set_through_arrays(tmp_path, capsys, setting, names):
    p = scene_file(tmp_path)
    code, err = run_cli(capsys, "run", p, "--out", tmp_path / "o", "--set", setting)
    assert code == 2
    assert_clean(err, *names)


def test_set_indexes_one_array_element(tmp_path):
    scene = load_scene(scene_file(tmp_path), {"materials[0]": {"model": "arap"},
                                              "effects": {"attachments[1]": {"components": [1]}}})
    assert scene.materials[0]["model"] == "arap"
    att = scene.effects["attachments"]
    assert len(att) == 2 and att[0]["where"] == "x[0] < 1e-9" and att[1]["components"] == [1]
    assert att[1]["where"] == "x[0] > 1 - 1e-9"                  # the rest of the element kept


def test_cli_set_parses_indices():
    from fem_skin.cli import _parse_set
    assert _parse_set(["materials[0].model=\"arap\"", "solver.rtol=1e-6"]) == \
        {"materials[0]": {"model": "arap"}, "solver": {"rtol": 1e-6}}


@pytest.mark.parametrize("edit,names", [
    (("[time]", '[solver]\npetsc_options = { ksp = { type = "cg" } }\n[time]'),
     ["solver.petsc_options", "option 'ksp' is a table"]),
    (("[time]", '[solver]\npetsc_options = { ksp_type = ["cg"] }\n[time]'),
     ["solver.petsc_options", "option 'ksp_type' is a list"]),
    (("frames = 1", "frames = 1000000"), ["time.frames", "100000"]),
    (("frames = 1", "frames = 1\nsubsteps = 100000"), ["time.substeps", "1000"]),
])
def test_solver_and_time_bounds(tmp_path, capsys, edit, names):
    p = scene_file(tmp_path, GOOD.replace(*edit))
    code, err = run_cli(capsys, "run", p, "--out", tmp_path / "o")
    assert code == 2
    assert_clean(err, p, *names)


def test_unknown_petsc_option_value(tmp_path, capsys):
    p = scene_file(tmp_path, GOOD.replace("[time]", '[solver]\npetsc_options = { ksp_type = "nosuchksp" }\n[time]'))
    code, err = run_cli(capsys, "run", p, "--out", tmp_path / "o")
    assert code == 2
    assert_clean(err, p, "nosuchksp")


# -- the output folder --------------------------------------------------------------------------

def test_out_is_a_file_or_under_a_file(tmp_path, capsys):
    p = scene_file(tmp_path)
    f = tmp_path / "taken"
    f.write_text("x")
    for out, names in ((f, [f, "is a file"]), (f / "sub" / "dir", [f, "is a file"])):
        code, err = run_cli(capsys, "run", p, "--out", out)
        assert code == 2
        assert_clean(err, "--out", *names)
    assert f.read_text() == "x"


def test_out_on_read_only_file_system(tmp_path, capsys, monkeypatch):
    p = scene_file(tmp_path)

    def read_only(self, data):
        raise OSError(errno.EROFS, "Read-only file system", str(self))
    monkeypatch.setattr(pathlib.Path, "write_bytes", read_only)
    code, err = run_cli(capsys, "run", p, "--out", tmp_path / "ro")
    assert code == 2
    assert_clean(err, "--out", tmp_path / "ro", "Read-only file system")


# -- help ---------------------------------------------------------------------------------------

def test_study_help_lists_the_studies(capsys):
    from studies import registry
    with pytest.raises(SystemExit) as e:
        main(["study", "--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    for name in registry.STUDIES:
        assert name in out


def test_load_scene_errors_are_scene_errors(tmp_path):
    with pytest.raises(SceneError, match="is a folder"):
        load_scene(tmp_path)
