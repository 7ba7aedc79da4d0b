"""USD in (fem_skin/usd/): animated meshes as kinematic surfaces and skin rest meshes, TetMeshes as
flesh with regions, groups and fibers, units and time codes honoured; every bad input stops with
exit 2 and one line naming the file, the prim and the time code."""
import json

import numpy as np
import pytest

pytest.importorskip("pxr")

from fem_skin.cli import main                                     # noqa: E402
from fem_skin.fem.mesh import grid_box                            # noqa: E402
from fem_skin.run.simulation import Simulation                    # noqa: E402
from tests.support.scenes import make_scene                       # noqa: E402
from tests.support.usd_files import grid_quads, write_mesh, write_tetmesh  # noqa: E402

ARAP = [{"model": "arap", "youngs_modulus": 1.0, "poisson_ratio": 0.3}]
CODES = [1001.0, 1002.0, 1003.0, 1004.0]


def sheet_frames(P, codes=CODES, step=(0.02, 0.0, 0.01)):
    return {t: P + np.multiply(k, step) for k, t in enumerate(codes)}


def skin_scene(tmp_path, surface=None, mesh=None, **extra):
    """A skin on a.usda's /Character/body ([mesh] from the same file unless given)."""
    skin = {} if surface is None else {"surface": surface}
    return make_scene(tmp_path, {"mesh": mesh or {"usd": "a.usda", "prim": "/Character/body"},
                                 "materials": ARAP, "time": {"frames": 4},
                                 "effects": {"skin": skin},
                                 "output": {"xdmf": False, "png_frames": []}, **extra})


def run_cli(capsys, *argv):
    code = main([str(a) for a in argv])
    return code, capsys.readouterr().err


def assert_refused(capsys, scene, out, *names):
    code, err = run_cli(capsys, "run", scene, "--out", out, "--quiet")
    assert code == 2, err
    assert "Traceback" not in err and err.startswith("fem-skin: error: ") and err.count("\n") == 1, err
    for n in names:
        assert str(n) in err, (n, err)
    return err


# -- what is read --------------------------------------------------------------------------------

def test_an_animated_quad_mesh_drives_a_skin_in_world_space_and_metres(tmp_path):
    """Points are the file's float32 values, moved by the parent's animated translate and scaled
    by metersPerUnit; the stage's rates are recorded in stats.json."""
    P, c, i = grid_quads(4, 3)
    frames = sheet_frames(P * 100.0)                              # centimetres
    write_mesh(tmp_path / "a.usda", frames, c, i, meters_per_unit=0.01, time_codes_per_second=30.0,
               translate={1001.0: (0, 0, 10.0), 1004.0: (0, 0, 40.0)})
    scene = skin_scene(tmp_path, time={"frames": 4, "mode": "dynamic", "dt": 1.0 / 30.0},
                       effects={"skin": {}, "inertia": {}})
    sim = Simulation(scene)
    S = sim.effects["skin"].skin.surface
    for k, t in enumerate(CODES):
        lift = 10.0 + 10.0 * k                                    # the translate, interpolated
        expect = (frames[t].astype(np.float32).astype(float) + [0, 0, lift]) * 0.01
        assert np.array_equal(S.positions(k), expect)
    assert np.array_equal(sim.mesh.data.points, S.positions(0))   # skin rest = kinematic rest
    assert len(sim.mesh.data.cells) == 2 * len(c)                 # quads → two triangles each
    sim.run(tmp_path / "out", progress=False)
    rec = json.loads((tmp_path / "out" / "stats.json").read_text())["build"]["usd_input"]
    assert rec["meters_per_unit"] == 0.01 and rec["time_codes_per_second"] == 30.0
    assert rec["time_codes"] == [1001.0, 1004.0] and rec["first_time_code"] == 1001.0
    assert rec["up_axis"] == "Z" and rec["prim"] == "/Character/body"


@pytest.mark.parametrize("rest", [1000.0, "rest"])
def test_the_rest_pose_comes_from_a_time_code_or_a_primvar(tmp_path, rest):
    P, c, i = grid_quads(3, 3)
    frames = sheet_frames(P + [0, 0, 0.5])
    rest_pts = (P * [1.0, 1.0, 0.0]).astype(np.float32).astype(float)    # as the file holds them
    if rest == 1000.0:
        frames = {1000.0: rest_pts, **frames}
        write_mesh(tmp_path / "a.usda", frames, c, i)
    else:
        write_mesh(tmp_path / "a.usda", frames, c, i, primvars={"rest": (rest_pts, "vertex")})
    surface = {"usd": "a.usda", "prim": "/Character/body", "frames": [1001, 1004], "rest": rest}
    sim = Simulation(skin_scene(tmp_path, surface, mesh={"usd": "a.usda", "prim": "/Character/body",
                                                         "rest": rest}))
    skin = sim.effects["skin"].skin
    assert np.array_equal(skin.K0, rest_pts) and np.array_equal(sim.mesh.data.points, rest_pts)
    assert np.array_equal(skin.surface.positions(0), frames[1001.0].astype(np.float32))
    assert all(r.ok for r in sim.frames(0, 2))


def test_face_subsets_are_skin_regions_and_segments(tmp_path):
    P, c, i = grid_quads(4, 2)
    write_mesh(tmp_path / "a.usda", sheet_frames(P), c, i,
               subsets={"torso": [0, 1, 2, 3], "leg": [4, 5, 6, 7]})
    sim = Simulation(skin_scene(tmp_path))
    d = sim.mesh.data
    assert d.names == {"torso": 1, "leg": 2}
    # quads 0-3 are x < 0.5 (grid_quads runs x outermost), two triangles each
    centre_x = d.points[d.cells].mean(axis=1)[:, 0]
    assert np.array_equal(d.cell_tags, np.where(centre_x < 0.5, 1, 2))
    assert np.array_equal(sim.effects["skin"].skin.labels, d.cell_tags - 1)


def test_a_tetmesh_gives_regions_groups_and_fibers(tmp_path):
    """A bar of two materials pulled by its face and point groups splits the pull as
    E2/(E1 + E2) (springs in series), and both fiber primvars reach the activation."""
    data = grid_box((16, 2, 2), (2.0, 0.2, 0.2))
    centre = data.points[data.cells].mean(axis=1)
    soft, stiff = np.flatnonzero(centre[:, 0] < 1.0), np.flatnonzero(centre[:, 0] >= 1.0)
    X = data.points
    ends = {"left": np.flatnonzero(X[:, 0] < 1e-9), "right": np.flatnonzero(X[:, 0] > 2 - 1e-9)}
    from pxr import Usd, UsdGeom
    probe = Usd.Stage.Open(str(write_tetmesh(tmp_path / "probe.usda", X, data.cells)))
    surf = np.asarray(UsdGeom.TetMesh(probe.GetPrimAtPath("/Rig/muscle"))
                      .GetSurfaceFaceVertexIndicesAttr().Get()).reshape(-1, 3)
    right_faces = np.flatnonzero(np.all(X[surf][:, :, 0] > 2 - 1e-9, axis=1))
    per_tet = np.tile([0.0, 0.0, 2.0], (len(data.cells), 1))
    per_tet[::7] = 0.0                                   # unpainted tets: filled from neighbours
    write_tetmesh(tmp_path / "rig.usda", X, data.cells, subsets={
        "soft": ("tetrahedron", soft), "stiff": ("tetrahedron", stiff),
        "origin": ("point", ends["left"]), "insertion": ("face", right_faces)},
        primvars={"fiber_tet": (per_tet, "uniform"), "fiber_pt": (np.tile([0, 3.0, 0], (len(X), 1)), "vertex"),
                  "weight": (np.ones(len(X)), "vertex")})
    E1, E2, pull = 1.0e4, 4.0e4, 2.0e-4
    mats = [{"region": "soft", "model": "snh", "youngs_modulus": E1, "poisson_ratio": 0.0},
            {"region": "stiff", "model": "snh", "youngs_modulus": E2, "poisson_ratio": 0.0}]
    att = [{"group": "origin", "components": [0]}, {"where": "x[1] < 1e-9", "components": [1]},
           {"where": "x[2] < 1e-9", "components": [2]},
           {"group": "insertion", "components": [0], "displacement": [pull]}]
    sim = Simulation(make_scene(tmp_path, {"mesh": {"usd": "rig.usda", "prim": "/Rig/muscle"},
                                           "materials": mats, "effects": {"attachments": att}}))
    d = sim.mesh.data
    assert d.names["soft"] == 1 and d.names["stiff"] == 2 and "insertion" in d.names
    assert np.array_equal(np.sort(d.vertex_groups["origin"]), ends["left"])
    assert np.array_equal(d.group_vertices("insertion"), ends["right"])
    assert set(d.point_data) == {"fiber_pt", "weight"} and set(d.cell_data) == {"fiber_tet"}
    sim.step(0)
    Xl, U = sim.mesh.X, sim.problem.u_blocks
    mid = np.abs(Xl[:, 0] - 1.0) < 1e-9
    assert U[mid, 0].mean() == pytest.approx(pull * E2 / (E1 + E2), rel=1e-3)
    for key, axis in (("cell_data", [0, 0, 1.0]), ("point_data", [0, 1.0, 0])):
        name = "fiber_tet" if key == "cell_data" else "fiber_pt"
        sim = Simulation(make_scene(tmp_path, {
            "mesh": {"usd": "rig.usda", "prim": "/Rig/muscle"},
            "materials": [{"model": "snh", "youngs_modulus": E1, "poisson_ratio": 0.3}],
            "effects": {"activation": {"level": 0.1, "fibers": {"source": "painted", key: name}}}},
            name=f"act_{key}"))
        d_local = sim.effects["activation"].d_local
        assert np.allclose(np.abs(d_local @ axis), 1.0, atol=1e-12)


def test_a_left_handed_tetmesh_is_turned_right_handed(tmp_path):
    data = grid_box((2, 1, 1))
    write_tetmesh(tmp_path / "rig.usda", data.points, data.cells[:, [0, 2, 1, 3]], orientation="leftHanded")
    sim = Simulation(make_scene(tmp_path, {"mesh": {"usd": "rig.usda", "prim": "/Rig/muscle"}}))
    assert sim.build["mesh"]["reoriented"] == 0
    assert np.array_equal(sim.mesh.data.cells, data.cells)


# -- what is refused -----------------------------------------------------------------------------

def _quads_file(tmp_path, **kw):
    P, c, i = grid_quads(3, 3)
    frames = kw.pop("frames", sheet_frames(P))
    return write_mesh(tmp_path / "a.usda", frames, c, i, **kw), P, c, i


def test_a_missing_prim_and_a_prim_that_is_not_a_mesh(tmp_path, capsys):
    f, *_ = _quads_file(tmp_path)
    for prim, words in (("/Character/arm", ["no prim </Character/arm>", "Mesh prims in the file: /Character/body"]),
                        ("/Character", ["prim </Character> is a Xform, not a Mesh"])):
        sc = skin_scene(tmp_path, {"usd": "a.usda", "prim": prim},
                        mesh={"generator": "grid_sheet", "params": {"n": [3, 3]}})
        assert_refused(capsys, sc, tmp_path / "o", f, *words, "effects.skin.surface")
        sc = skin_scene(tmp_path, mesh={"usd": "a.usda", "prim": prim})
        assert_refused(capsys, sc, tmp_path / "o", f, *words, "mesh.usd")


def test_topology_that_changes_over_time(tmp_path, capsys):
    P, c, i = grid_quads(3, 3)
    j = i.copy()
    j[:4] = j[[1, 2, 3, 0]]                          # face 0 starts at another vertex at 1003
    f = write_mesh(tmp_path / "a.usda", sheet_frames(P), c, i, topology_at={1001.0: (c, i), 1003.0: (c, j)})
    assert_refused(capsys, skin_scene(tmp_path), tmp_path / "o", f, "</Character/body>",
                   "at time code 1003", "topology change: faceVertexIndices")
    frames = sheet_frames(P)
    frames[1002.0] = np.vstack([frames[1002.0], [[9.0, 9.0, 9.0]]])   # a point more at 1002
    f = write_mesh(tmp_path / "a.usda", frames, c, i)
    assert_refused(capsys, skin_scene(tmp_path), tmp_path / "o", f, "at time code 1002",
                   "topology change: 17 points")


def test_a_time_code_with_no_sample(tmp_path, capsys):
    P, c, i = grid_quads(3, 3)
    frames = sheet_frames(P)
    del frames[1003.0]
    f = write_mesh(tmp_path / "a.usda", frames, c, i)
    sc = skin_scene(tmp_path, {"usd": "a.usda", "prim": "/Character/body", "frames": [1001, 1004]})
    assert_refused(capsys, sc, tmp_path / "o", f, "</Character/body> at time code 1003", "no time sample")
    sc = skin_scene(tmp_path, {"usd": "a.usda", "prim": "/Character/body", "frames": [1001, 1002],
                               "rest": 990})
    assert_refused(capsys, sc, tmp_path / "o", f, "at time code 990", "rest pose")


def test_non_finite_points_name_the_time_code_and_vertex(tmp_path, capsys):
    P, c, i = grid_quads(3, 3)
    frames = sheet_frames(P)
    frames[1003.0] = frames[1003.0].copy()
    frames[1003.0][5, 1] = np.nan
    f = write_mesh(tmp_path / "a.usda", frames, c, i)
    assert_refused(capsys, skin_scene(tmp_path), tmp_path / "o", f, "</Character/body> at time code 1003",
                   "non-finite coordinate at vertex 5")


def test_non_manifold_edges_name_the_original_faces(tmp_path, capsys):
    P, c, i = grid_quads(2, 1)                        # quads (0, 2, 3, 1) and (2, 4, 5, 3)
    P = np.vstack([P, [[0.5, 0.5, 1.0]]])
    counts, idx = np.append(c, 3), np.concatenate([i, [2, 3, 6]])
    f = write_mesh(tmp_path / "a.usda", sheet_frames(P), counts, idx)
    assert_refused(capsys, skin_scene(tmp_path), tmp_path / "o", f, "non-manifold edge (2, 3)",
                   "faces [0, 1, 2]")


def test_overlapping_region_subsets(tmp_path, capsys):
    f, *_ = _quads_file(tmp_path, subsets={"a": [0, 1, 2], "b": [2, 3]})
    assert_refused(capsys, skin_scene(tmp_path), tmp_path / "o", f, "face 2 is in GeomSubsets 'a' and 'b'")


def test_unreadable_files_and_composition_errors(tmp_path, capfd):
    """(capfd: USD prints warnings to file descriptor 2 itself; they are held back, one line.)"""
    (tmp_path / "a.usda").write_text("#usda 1.0\nthis is not usd {\n")
    assert_refused(capfd, skin_scene(tmp_path), tmp_path / "o", tmp_path / "a.usda", "not a USD file")
    (tmp_path / "a.usda").write_text('#usda 1.0\n(\n    subLayers = [@./gone.usda@]\n)\n')
    assert_refused(capfd, skin_scene(tmp_path), tmp_path / "o", tmp_path / "a.usda", "composition error",
                   "gone.usda")


def test_scene_keys_are_checked_before_any_file_is_opened(tmp_path, capsys):
    _quads_file(tmp_path)
    cases = [({"usd": "a.usda"}, "mesh.prim' is required"),
             ({"usd": "a.usda", "prim": "Character/body"}, "not an absolute prim path"),
             ({"usd": "nope.usda", "prim": "/x"}, "does not exist"),
             ({"usd": "a.obj", "prim": "/x"}, "is not a USD file"),
             ({"usd": "a.usda", "prim": "/x", "frames": [1, 2]}, "unknown key 'mesh.frames'"),
             ({"usd": "a.usda", "prim": "/x", "rest": True}, "key 'mesh.rest'"),
             ({"generator": "grid_sheet", "prim": "/x"}, "'mesh.prim' goes with 'mesh.usd'"),
             ({"generator": "grid_sheet", "usd": "a.usda", "prim": "/x"}, "exactly one of")]
    for mesh, words in cases:
        assert_refused(capsys, skin_scene(tmp_path, mesh=mesh), tmp_path / "o", words)
    grid = {"generator": "grid_sheet", "params": {"n": [3, 3]}}
    for surface, words in (({"usd": "a.usda", "prim": "/Character/body", "frames": [5, 1]}, "last 1 is before first 5"),
                           ({"usd": "a.usda", "prim": "/Character/body", "frames": [1, 2, 3]}, "[first, last]"),
                           ({"usd": "a.usda", "prim": "/Character/body", "params": {}}, "unknown key 'effects.skin.surface.params'"),
                           ({"usd": "a.usda", "prim": "/Character/body", "rest": ""}, "rest' must be")):
        assert_refused(capsys, skin_scene(tmp_path, surface, mesh=grid), tmp_path / "o", words)


def test_a_dynamic_skin_steps_at_the_stage_rate(tmp_path, capsys):
    f, *_ = _quads_file(tmp_path, time_codes_per_second=30.0)
    sc = skin_scene(tmp_path, time={"frames": 4, "mode": "dynamic"}, effects={"skin": {}, "inertia": {}})
    assert_refused(capsys, sc, tmp_path / "o", "time.dt", "(the default)", "30 time codes per second",
                   f"set time.dt = {1 / 30!r}")


def test_a_missing_rest_primvar_and_unused_points(tmp_path, capsys):
    f, P, c, i = _quads_file(tmp_path)
    sc = skin_scene(tmp_path, mesh={"usd": "a.usda", "prim": "/Character/body", "rest": "Pref"})
    assert_refused(capsys, sc, tmp_path / "o", f, "no primvar 'Pref' for the rest pose")
    frames = {t: np.vstack([p, [[5.0, 5.0, 5.0]]]) for t, p in sheet_frames(P).items()}
    f = write_mesh(tmp_path / "a.usda", frames, c, i)
    assert_refused(capsys, skin_scene(tmp_path), tmp_path / "o", f, "points [16] belong to no face")


def test_tetmesh_refusals(tmp_path, capsys):
    data = grid_box((2, 1, 1))
    pts = np.vstack([data.points, [[3.0, 3.0, 3.0]]])
    f = write_tetmesh(tmp_path / "rig.usda", pts, data.cells)
    sc = make_scene(tmp_path, {"mesh": {"usd": "rig.usda", "prim": "/Rig/muscle"}})
    assert_refused(capsys, sc, tmp_path / "o", f, "</Rig/muscle>", "points [12] belong to no tetrahedron")
    f = write_tetmesh(tmp_path / "rig.usda", data.points, data.cells, surface_faces=False,
                      subsets={"top": ("face", [0])})
    assert_refused(capsys, sc, tmp_path / "o", f, "GeomSubset 'top' names faces but surfaceFaceVertexIndices")
    f = write_tetmesh(tmp_path / "rig.usda", data.points, data.cells, subsets={"a": ("tetrahedron", [0, 99])})
    assert_refused(capsys, sc, tmp_path / "o", f, "GeomSubset 'a' names tetrahedron 99")
