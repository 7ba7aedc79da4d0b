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
from tests.support.scenes import ONE_CELL_BAR, edited, make_scene, scene_text, with_effects

GOOD = ONE_CELL_BAR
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


def scene_file(tmp_path, scene=GOOD, name="scene"):
    """``scene`` (a dict, or the text of one) as tmp_path/NAME.toml."""
    if isinstance(scene, str):
        p = tmp_path / f"{name}.toml"
        p.write_text(scene)
        return p
    return make_scene(tmp_path, scene, name)


def with_mesh_file(tmp_path, mesh_name):
    return scene_file(tmp_path, edited(GOOD, {"mesh": {"file": mesh_name}}))


def write_tets(path, points, tets):
    meshio.write(path, meshio.Mesh(points, [("tetra", np.asarray(tets))],
                                   cell_data={"gmsh:physical": [np.ones(len(tets), np.int32)],
                                              "gmsh:geometrical": [np.ones(len(tets), np.int32)]}),
                 file_format="gmsh22", binary=False)


# -- the scene file itself ----------------------------------------------------------------------

def test_scene_not_utf8(tmp_path, capsys):
    p = tmp_path / "scene.toml"
    p.write_bytes(scene_text(GOOD).encode().replace(b'name = "t"', b'name = "\xff\xfe"'))
    code, err = run_cli(capsys, "run", p, "--out", tmp_path / "o")
    assert code == 2
    assert_clean(err, p, "UTF-8", "line 1")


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
    ({"n": [0, 3, 3]}, "parameter 'n'"),
    ({"n": [-2, 3, 3]}, "parameter 'n'"),
    ({"n": [2, 2]}, "parameter 'n'"),
    ({"n": [1, 1, 1], "size": [1.0, 0.0, 1.0]}, "parameter 'size'"),
    ({"n": [1, 1, 1], "origin": [float("nan"), 0.0, 0.0]}, "parameter 'origin'"),
])
def test_grid_counts_and_sizes(tmp_path, capsys, params, message):
    p = scene_file(tmp_path, edited(GOOD, {"mesh.params": params}))
    code, err = run_cli(capsys, "run", p, "--out", tmp_path / "o")
    assert code == 2
    assert_clean(err, p, "mesh.params", message)


@pytest.mark.parametrize("params,message", [
    ({"h": 0.0}, "'h' must be a positive length"),
    ({"h": -0.1}, "'h' must be a positive length"),
    ({"h": 1e-9}, "'h' = 1e-09 is below"),
    ({"lx": float("inf")}, "'lx' must be a finite number"),
    ({"hh": 0.1}, "unknown parameter 'hh'"),
])
def test_gmsh_parameters_checked_before_gmsh(tmp_path, capsys, monkeypatch, params, message):
    from meshes import gmsh_shapes
    monkeypatch.setattr(gmsh_shapes, "_write_mesh", lambda *a: pytest.fail("gmsh was called"))
    p = scene_file(tmp_path, edited(GOOD, {"mesh": {"generator": "box", "params": params}}))
    code, err = run_cli(capsys, "run", p, "--out", tmp_path / "o")
    assert code == 2
    assert_clean(err, p, "mesh.params", message)


# -- expressions, regions -----------------------------------------------------------------------

def test_where_of_wrong_shape(tmp_path, capsys, monkeypatch):
    """A bare vector is refused by the compiler; a value of another shape (a guard: the grammar
    gives one value per point) is refused by fields.at_points, naming the key."""
    p = scene_file(tmp_path, edited(GOOD, {"effects.attachments[0].where": "x"}))
    code, err = run_cli(capsys, "run", p, "--out", tmp_path / "o")
    assert code == 2
    assert_clean(err, p, "effects.attachments[0].where", "'x' is a point")
    from fem_skin.config import expressions
    from fem_skin.config import fields
    monkeypatch.setattr(expressions, "evaluate", lambda expr, where, names, x, **kw: x)
    with pytest.raises(SceneError, match=r"key 'w': 'x\[0\]' gives shape \(3, 4\), expected one value per point \(4,\)"):
        fields.at_points("x[0]", "key 'w'", np.zeros((4, 3)), dtype=bool)


@pytest.mark.parametrize("region,message", [("belly", "has no region 'belly'"), (7, "region 7 has no cells")])
def test_region_without_cells(tmp_path, capsys, region, message):
    p = scene_file(tmp_path, edited(GOOD, {"materials[0].region": region}))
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
    ({"solver.petsc_options": {"ksp": {"type": "cg"}}}, ["solver.petsc_options", "option 'ksp' is a table"]),
    ({"solver.petsc_options": {"ksp_type": ["cg"]}}, ["solver.petsc_options", "option 'ksp_type' is a list"]),
    ({"time.frames": 1000000}, ["time.frames", "100000"]),
    ({"time.substeps": 100000}, ["time.substeps", "1000"]),
])
def test_solver_and_time_bounds(tmp_path, capsys, edit, names):
    p = scene_file(tmp_path, edited(GOOD, edit))
    code, err = run_cli(capsys, "run", p, "--out", tmp_path / "o")
    assert code == 2
    assert_clean(err, p, *names)


def test_unknown_petsc_option_value(tmp_path, capsys):
    p = scene_file(tmp_path, edited(GOOD, {"solver.petsc_options": {"ksp_type": "nosuchksp"}}))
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


# -- issue 17: input that crashed, escaped or slipped through (each case failed before its fix) ----

ACTIVATED = with_effects(GOOD, activation={"level": 0.2, "fibers": {"source": "axis", "axis": [1.0, 0.0, 0.0]}})
DYNAMIC = with_effects(edited(GOOD, {"time.frames": 2, "time.mode": "dynamic", "time.dt": 0.01}), inertia={}, gravity={})
CONSTRAINED = with_effects(GOOD, constraints=[{"where": "x[2] > 1 - 1e-9", "stiffness": 10.0,
                                               "rotation": {"axis": [0.0, 0.0, 1.0], "angle": "0.1 * t"}}])
RETARGETED = with_effects(GOOD, retarget={"displacement": ["0.1 * x[0]", "0.0", "0.0"]})
BONE = with_effects(GOOD, contact={"dhat": 0.01, "bones": [{
    "capsule": {"length": 0.5, "radius": 0.1},
    "motion": {"angle": "0.5 * t", "translation": ["0", "0", "0.1 * t"]}}]})

ISSUE17_CASES = [
    # tracebacks (exit 1) before: OverflowError, UFL errors, RecursionError, IndexError, ...
    (GOOD, "materials[0].youngs_modulus=1e308", ["materials[0].youngs_modulus", "1e+150"]),
    (edited(GOOD, {"materials[0].youngs_modulus": 1e140}), "materials[0].poisson_ratio=0.4999999999999999",
     ["[materials[0]]", "lambda", "overflow"]),
    (GOOD, "time.frames=" + "7" * 400, ["time.frames", "64-bit"]),
    (GOOD, "materials[0].youngs_modulus=" + "9" * 400, ["materials[0].youngs_modulus", "64-bit"]),
    (GOOD, "materials=[]", ["'materials'", "at least 1"]),
    (GOOD, "name=" + "[" * 3000 + "]" * 3000, ["--set", "nested too deeply"]),
    (GOOD, "mesh.params.n=" + "[" * 20 + "1" + "]" * 20, ["mesh.params.n", "nested more than 16"]),
    (edited(ACTIVATED, {"effects.activation.level": None}), "effects.activation.curve=[]", ["effects.activation.curve", "empty"]),
    (ACTIVATED, 'effects.activation.fibers={ source = "painted", samples = [[0.5, 0.5, 0.5, 0.0, 0.0, 0.0]] }',
     ["effects.activation.fibers.samples[0]", "direction"]),
    (ACTIVATED, 'effects.activation.fibers={ source = "painted", samples = [] }',
     ["effects.activation.fibers.samples", "empty"]),
    (GOOD, 'mesh.file="a\\u0000b.msh"', ["mesh.file", "NUL"]),
    # path escape: the name is a file name inside --out
    (GOOD, 'name="../escape"', ["'name'", "plain file name"]),
    (GOOD, 'name="/tmp/escape"', ["'name'", "plain file name"]),
    (GOOD, 'name="sub/escape"', ["'name'", "plain file name"]),
    (GOOD, 'name=".hidden"', ["'name'", "plain file name"]),
    # silent wrong results before (exit 0)
    (GOOD, 'effects.attachments[0].where="sqrt(-1.0)"', ["effects.attachments[0].where", "finite"]),
    (GOOD, 'effects.attachments[0].where="0/0"', ["effects.attachments[0].where", "finite"]),
    (GOOD, 'effects.attachments[0].where="sqrt(x[0] - 0.5)"', ["effects.attachments[0].where", "nan at"]),
    (GOOD, 'effects.attachments[0].where="ｘ[0] < 1e-9"', ["effects.attachments[0].where", "U+FF58"]),
    (GOOD, 'effects.attachments[0].where="𝐱[0] < 1e-9"', ["effects.attachments[0].where", "U+1D431"]),
    (GOOD, 'effects.attachments[0].components=[]', ["effects.attachments[0].components", "empty"]),
    (GOOD, 'effects.attachments[1]={ where = "x[2] > 1 - 1e-9", components = [1], displacement = ["0.0"] }',
     ["effects.attachments[1] and effects.attachments[0] both set component 1 of vertex"]),
    (GOOD, 'effects.attachments[1].where="x[0] < 1e-9"', ["effects.attachments[1]", "both set component 0"]),
    (GOOD, 'effects.attachments[1].displacement=["sqrt(-t)"]',
     ["effects.attachments[1].displacement[0]", "nan at t = 1"]),
    (GOOD, 'effects.attachments[1].displacement=["1 / (t - 1)"]',
     ["effects.attachments[1].displacement[0]", "inf at t = 1"]),
    (GOOD, 'effects.attachments[1].displacement=[nan]', ["effects.attachments[1].displacement", "not a finite"]),
    (GOOD, 'solver.petsc_options={ ksp_rtol = "abc" }', ["solver.petsc_options", "'ksp_rtol' takes a number"]),
    (GOOD, 'solver.petsc_options={ ksp_max_it = 2.5 }', ["solver.petsc_options", "'ksp_max_it' takes an integer"]),
    (GOOD, 'time.mode="dynamic"', ["time.mode", "effects.inertia"]),
    (with_effects(GOOD, inertia={}), 'time.frames=1',
     ["[effects.inertia]", "time.mode = 'dynamic'"]),
    (DYNAMIC, "materials[0].density=1e308", ["materials[0].density", "1e+150"]),
    (DYNAMIC, "time.dt=1e308", ["time.dt", "1e+150"]),
    (DYNAMIC, "time.dt=1e-300", ["time.dt", "density / (dt / substeps)^2"]),
    (DYNAMIC, "effects.gravity.g=[0.0, 0.0, -1e308]", ["effects.gravity.g", "overflow"]),
    (CONSTRAINED, 'effects.constraints[0].rotation.angle="0/0"', ["effects.constraints[0].rotation.angle", "nan"]),
    (CONSTRAINED, 'effects.constraints[0].rotation.angle="log(t - 0.5)"',
     ["effects.constraints[0].rotation.angle", "nan at t = 0"]),
    (CONSTRAINED, 'effects.constraints[0].rotation.axis=[nan, 0.0, 1.0]', ["effects.constraints[0].rotation.axis"]),
    # NaN or inf in a contact bone's motion (an IndexError traceback before)
    (BONE, 'effects.contact.bones[0].motion.angle=nan', ["effects.contact.bones[0].motion", "not a finite"]),
    (BONE, 'effects.contact.bones[0].motion.angle="sqrt(-t)"', ["effects.contact.bones[0].motion", "nan at t"]),
    (BONE, 'effects.contact.bones[0].motion.translation=["0", inf, "0"]',
     ["effects.contact.bones[0].motion", "finite"]),
    (BONE, 'effects.contact.bones[0].motion.translation=["0", "1 / (t - 1)", "0"]',
     ["effects.contact.bones[0].motion", "inf at t = 1"]),
    (RETARGETED, 'effects.retarget.displacement=["0/0", "0", "0"]', ["effects.retarget.displacement", "finite"]),
    (RETARGETED, 'effects.retarget.displacement=["sqrt(x[0] - 0.5)", "0", "0"]',
     ["effects.retarget.displacement", "nan at"]),
]


@pytest.mark.parametrize("scene,setting,names", ISSUE17_CASES, ids=[c[1][:50] for c in ISSUE17_CASES])
def test_issue17_inputs_are_refused_naming_the_key(tmp_path, capsys, scene, setting, names):
    p = scene_file(tmp_path, scene)
    code, err = run_cli(capsys, "run", p, "--out", tmp_path / "o", "--set", setting)
    assert code == 2, err
    assert_clean(err, *names)
    assert str(p) in err or "--set" in err
    assert not (tmp_path / "o" / "stats.json").exists()         # refused before any work


def test_expression_nesting_counts_expressions_not_parser_nodes():
    """48 leading minus signs are below the documented nesting limit of 50 (they raised an
    AttributeError); 49 and more are refused with the limit and a column."""
    from fem_skin.config.expressions import POSITION, compile_expression
    x = np.ones((3, 2))
    for n in range(0, 49):
        assert compile_expression("-" * n + "x[0]", "k", POSITION)(x=x)[0] == (-1.0) ** n
    for n in (49, 50, 64, 200):
        with pytest.raises(SceneError, match=r"nested more than 50 deep \(col \d+\)"):
            compile_expression("-" * n + "x[0]", "k", POSITION)


@pytest.mark.parametrize("text", ["ｘ[0]", "x[0] + ｔ", "𝐱[0]", "x[0] < ¹", "x[0]\u00a0< 1", "x[0] < 1\x00"])
def test_expressions_are_printable_ascii(text):
    """Python folds identifiers by NFKC, so 'ｘ' and '𝐱' were read as x: every character outside
    printable ASCII is refused, naming it and its column."""
    from fem_skin.config.expressions import POSITION_TIME, check
    with pytest.raises(SceneError, match=r"character .* \(U\+[0-9A-F]{4,5}, col \d+\) is not allowed"):
        check(text, "k", POSITION_TIME)


def test_scene_file_nested_too_deeply_or_with_huge_numbers(tmp_path, capsys):
    good = scene_text(GOOD)
    assert good.count("\nframes = 1\n") == 1
    for text, names in ((good + "x = " + "[" * 3000 + "]" * 3000 + "\n", ["not readable TOML", "nested"]),
                        # past Python's 4,300 digits of int(str): only as text
                        (good.replace("\nframes = 1\n", "\nframes = " + "1" * 5000 + "\n"), ["not readable TOML"]),
                        (edited(GOOD, {"time.frames": int("1" * 300)}), ["time.frames", "64-bit"])):
        p = scene_file(tmp_path, text)
        code, err = run_cli(capsys, "run", p, "--out", tmp_path / "o")
        assert code == 2
        assert_clean(err, p, *names)


def test_surface_generator_parameters_checked_before_the_generator_runs(tmp_path, capsys, monkeypatch):
    """nframes = 0 was an IndexError; a surface that cannot fit in memory is refused before one
    vertex is allocated (the estimate: fem_skin.config.memory)."""
    from fem_skin.sliding import sources
    monkeypatch.setattr(sources, "generate_surface", lambda *a: pytest.fail("the generator ran"))
    raccoon = pathlib.Path(__file__).parents[2] / "scenes" / "raccoon.toml"
    for setting, names in (("mesh.params.nframes=0", ["mesh.params", "'nframes' must be an integer >= 1"]),
                           ("mesh.params.n_triangles=-5", ["mesh.params", "'n_triangles'"]),
                           ("mesh.params.bend_deg=nan", ["mesh.params", "'bend_deg' must be a finite number"]),
                           ("mesh.params.n_triangles=1000000000", ["mesh.params", "GiB of memory"]),
                           ("mesh.params.nframes=10000000", ["mesh.params", "GiB of memory"])):
        code, err = run_cli(capsys, "run", raccoon, "--out", tmp_path / "o", "--set", setting)
        assert code == 2, err
        assert_clean(err, raccoon, *names)


def test_a_grid_that_cannot_fit_in_memory_is_refused_before_allocation(tmp_path, capsys, monkeypatch):
    from fem_skin.config import memory
    from fem_skin.io import meshing
    monkeypatch.setattr(memory, "available_bytes", lambda: 2 ** 30)          # a 1 GiB machine
    monkeypatch.setattr(meshing, "grid_box", lambda *a: pytest.fail("the grid was allocated"))
    p = scene_file(tmp_path, edited(GOOD, {"mesh.params.n": [100, 100, 100]}))
    code, err = run_cli(capsys, "run", p, "--out", tmp_path / "o")
    assert code == 2
    assert_clean(err, p, "mesh.params", "6,000,000 cells", "GiB of memory")
    assert memory.available_bytes() == 2 ** 30 and memory.check_fits(2 ** 29, "half") is None


def test_png_frames_past_the_end_are_named_in_a_warning(tmp_path, capsys):
    p = scene_file(tmp_path, edited(GOOD, {"output.png_frames": [0, 100]}))
    code, err = run_cli(capsys, "run", p, "--out", tmp_path / "o", "--quiet")
    assert code == 0
    assert err.count("\n") == 1 and err.startswith("fem-skin: warning: ")
    assert "output.png_frames" in err and "frame 100 past the last frame (0)" in err


def test_krylov_options_with_a_direct_solver_are_named_in_a_warning(tmp_path, capsys):
    p = scene_file(tmp_path, edited(GOOD, {"solver": {"linear_solver": "mumps", "petsc_options": {"ksp_rtol": 1e-3}}}))
    code, err = run_cli(capsys, "run", p, "--out", tmp_path / "o", "--quiet")
    assert code == 0
    assert err.startswith("fem-skin: warning: ") and "ksp_rtol is not read by a direct solve" in err


def test_number_validators_refuse_what_no_float_holds():
    """A Python int past 1.8e308 (TOML reads any length) made math.isfinite raise OverflowError;
    scenes refuse it earlier (64-bit integers), the validators on their own too."""
    from fem_skin.config.schema import coefficient, finite, number
    for check in (number(), number(0, integer=True), coefficient()):
        with pytest.raises(ValueError, match="must be finite"):
            check(10 ** 400)
    assert not finite(10 ** 400) and finite(10 ** 300) and not finite(float("nan"))


def test_a_tet_xdmf_given_as_the_skin_surface_is_named(tmp_path, capsys):
    """A tet mesh written by meshio (no time series: a ReadError traceback before) and the XDMF
    a box run writes (tets, fields in frames/*.h5) as effects.skin.surface."""
    meshio.write(tmp_path / "tets.xdmf", meshio.Mesh(UNIT_TET, [("tetra", np.array([[0, 1, 2, 3]]))]))
    box = scene_file(tmp_path, edited(GOOD, {"output.xdmf": True}), "box")
    code, err = run_cli(capsys, "run", box, "--out", tmp_path / "box", "--quiet")
    assert code == 0, err
    raccoon = pathlib.Path(__file__).parents[2] / "scenes" / "raccoon.toml"
    for xdmf, said in ((tmp_path / "tets.xdmf", "not a readable XDMF time series"),
                       (tmp_path / "box" / "t.xdmf", "no triangle cells in the XDMF grid (its cells: tetra")):
        code, err = run_cli(capsys, "run", raccoon, "--out", tmp_path / "skin", "--quiet",
                            "--set", "mesh.params.n_triangles=300", "--set", "mesh.params.nframes=2",
                            "--set", "time.frames=1", "--set", "output.png_frames=[]",
                            "--set", f'effects.skin.surface={{ xdmf = "{xdmf}" }}')
        assert code == 2
        assert_clean(err, raccoon, "effects.skin.surface", said)
