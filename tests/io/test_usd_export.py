"""USD out (fem_skin/io/usd_export.py): what a run folder kept, as time samples that line up with the
input animation; points are the frames' float32 rounding, primvars their float64 values; bones
follow their motion; the stage validates; a failed run exports the frames it kept and a resumed
run the same file as a straight one."""
import json

import h5py
import numpy as np
import pytest

pxr = pytest.importorskip("pxr")

from pxr import Usd, UsdGeom                                      # noqa: E402

from fem_skin.cli import main                                     # noqa: E402
from fem_skin.run.scene import load_scene                         # noqa: E402
from fem_skin.run.simulation import Simulation                    # noqa: E402
from fem_skin.usd.validate import problems                        # noqa: E402
from tests.support.scenes import FAILS_AT_3, SWINGING_BOX, edited, make_scene  # noqa: E402
from tests.support.usd_compare import assert_same_stage           # noqa: E402
from tests.support.usd_files import grid_quads, write_mesh        # noqa: E402

CODES = [1001.0 + k for k in range(5)]


def _anim(tmp_path, mpu=1.0, bend=True):
    """A quad sheet (in stage units) that bends, under a parent Xform that slides (``bend``), or
    that a parent Xform only lifts along its normal."""
    P, c, i = grid_quads(6, 4, (1.0 / mpu, 0.6 / mpu))
    lift = (lambda k: 0.05 * k * np.sin(3 * mpu * P[:, 0])) if bend else (lambda k: 0.05 * k + 0 * P[:, 0])
    frames = {t: P + np.column_stack([0 * P[:, 0], 0 * P[:, 0], lift(k) / mpu]) for k, t in enumerate(CODES)}
    write_mesh(tmp_path / "anim.usda", frames, c, i, meters_per_unit=mpu,
               translate={CODES[0]: (0, 0, 0), CODES[-1]: ((0.2 / mpu, 0, 0) if bend else (0, 0, 0.4))},
               subsets={"front": range(12), "back": range(12, 24)})
    return P, c, i


def _skin_scene(tmp_path, name="skin", **extra):
    scene = {"mesh": {"usd": "anim.usda", "prim": "/Character/body"},
             "materials": [{"model": "snh", "youngs_modulus": 10.0, "poisson_ratio": 0.3, "density": 0.1}],
             "time": {"frames": 5, "mode": "dynamic", "dt": 1.0 / 24.0},
             "effects": {"skin": {"normal_stiffness": 1e5, "tangent_stiffness": 100.0}, "inertia": {}},
             "output": {"usd": True, "png_frames": []}}
    scene.update(extra)
    return make_scene(tmp_path, scene, name)


def _frames_h5(out, name):
    with h5py.File(out / f"{name}.h5") as h:
        X, cells = h["geometry"][()], h["topology"][()]
    stats = json.loads((out / "stats.json").read_text())
    frames = []
    for r in stats["frames"][: stats["frames_completed"]]:
        with h5py.File(out / "frames" / f"{r['frame']:04d}.h5") as h:
            frames.append({k: h[k][()] for k in h})
    return X, cells, frames


@pytest.mark.parametrize("mpu", [1.0, 0.01])
def test_skin_points_and_primvars_are_the_kept_frames_in_the_input_stage(tmp_path, mpu):
    P, counts, idx = _anim(tmp_path, mpu)
    out = tmp_path / "out"
    Simulation(_skin_scene(tmp_path)).run(out, progress=False)
    X, cells, frames = _frames_h5(out, "skin")
    stage = Usd.Stage.Open(str(out / "skin.usd"))
    assert problems(out / "skin.usd") == []
    # the input's units, rates and time codes: the two stages line up
    assert UsdGeom.GetStageMetersPerUnit(stage) == mpu and UsdGeom.GetStageUpAxis(stage) == "Z"
    assert stage.GetTimeCodesPerSecond() == 24.0
    assert (stage.GetStartTimeCode(), stage.GetEndTimeCode()) == (CODES[0], CODES[-1])
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/skin/skin"))
    # the face map writes the source's quads back
    assert np.array_equal(mesh.GetFaceVertexCountsAttr().Get(), counts)
    assert np.array_equal(mesh.GetFaceVertexIndicesAttr().Get(), idx)
    subsets = {s.GetPrim().GetName(): list(s.GetIndicesAttr().Get())
               for s in UsdGeom.Subset.GetAllGeomSubsets(mesh)}
    assert subsets == {"front": list(range(12)), "back": list(range(12, 24))}
    pv = UsdGeom.PrimvarsAPI(mesh)
    tri = np.asarray(cells)
    p = X[tri]
    area = 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)
    for k, (t, f) in enumerate(zip(CODES, frames)):
        pts = np.asarray(mesh.GetPointsAttr().Get(t))
        assert pts.dtype == np.float32
        assert np.array_equal(pts, ((X + f["displacement"]) / mpu).astype(np.float32)), k
        for name in ("normal_offset", "tangent_offset", "relaxation", "velocity", "displacement"):
            assert np.array_equal(np.asarray(pv.GetPrimvar(name).Get(t)), f[name]), name
            assert pv.GetPrimvar(name).GetInterpolation() == "vertex"
        # phi per quad: the rest-area-weighted mean of its two triangles (independent sum here)
        phi_tri = f["phi"]
        quad_phi = [(phi_tri[2 * q] * area[2 * q] + phi_tri[2 * q + 1] * area[2 * q + 1])
                    / (area[2 * q] + area[2 * q + 1]) for q in range(len(counts))]
        assert np.allclose(pv.GetPrimvar("phi").Get(t), quad_phi, rtol=1e-14, atol=0)
        assert pv.GetPrimvar("phi").GetInterpolation() == "uniform"
        assert np.allclose(np.asarray(mesh.GetVelocitiesAttr().Get(t)), f["velocity"] / mpu, rtol=1e-6)
    meta = stage.GetRootLayer().customLayerData["fem_skin"]
    stats = json.loads((out / "stats.json").read_text())
    assert meta["scene_hash"] == stats["scene_hash"] and meta["status"] == "complete"
    assert list(meta["frames"]["energy"]) == [r["energy"] for r in stats["frames"]]
    assert list(meta["frames"]["newton_iterations"]) == [r["newton_iterations"] for r in stats["frames"]]
    assert list(meta["frames"]["time_code"]) == CODES
    assert meta["commit"] == stats["commit"] and meta["commit"]


def test_the_skin_lines_up_with_the_animation_it_came_from_in_one_stage(tmp_path):
    """The export sublayered under the animation: at every time code the (quasi-static) skin
    sits on the animated surface in world space (offset ≪ the motion of one frame), not a frame
    off. The sheet moves along its normal only (its own points and its parent's translate), so
    the skin has no tangential drive to slide by."""
    _anim(tmp_path, bend=False)
    out = tmp_path / "out"
    Simulation(_skin_scene(tmp_path, time={"frames": 5}, effects={"skin": {"normal_stiffness": 1e5}})
               ).run(out, progress=False)
    shot = Usd.Stage.CreateNew(str(tmp_path / "shot.usda"))
    shot.GetRootLayer().subLayerPaths = [str(out / "skin.usd"), str(tmp_path / "anim.usda")]
    anim = UsdGeom.Mesh(shot.GetPrimAtPath("/Character/body"))
    skin = UsdGeom.Mesh(shot.GetPrimAtPath("/skin/skin"))

    def world(m, t):
        M = np.array(m.ComputeLocalToWorldTransform(t))
        return np.asarray(m.GetPointsAttr().Get(t), float) @ M[:3, :3] + M[3, :3]
    for a, b in zip(CODES[1:-1], CODES[2:]):
        here = np.abs(world(skin, a) - world(anim, a)).max()
        step = np.abs(world(anim, b) - world(anim, a)).max()
        assert here < 0.01 * step, (a, here, step)


@pytest.mark.parametrize("mpu", [1.0, 0.01])
def test_the_kinematic_surface_is_exported_at_each_frames_time_code(tmp_path, mpu):
    """``/skin/kinematic``: the animated body the skin slid on, at each kept frame's time code the
    input's own points there (read here straight from the input stage, moved by its world
    transform) rounded to float32, on the input's vertices; a guide, so it never renders."""
    P, _, _ = _anim(tmp_path, mpu)
    out = tmp_path / "out"
    Simulation(_skin_scene(tmp_path, time={"frames": 4, "mode": "dynamic", "dt": 1.0 / 24.0})
               ).run(out, progress=False)
    assert problems(out / "skin.usd") == []
    stage = Usd.Stage.Open(str(out / "skin.usd"))
    kin = UsdGeom.Mesh(stage.GetPrimAtPath("/skin/kinematic"))
    assert kin and UsdGeom.Imageable(kin).ComputePurpose() == UsdGeom.Tokens.guide
    anim_stage = Usd.Stage.Open(str(tmp_path / "anim.usda"))
    anim = UsdGeom.Mesh(anim_stage.GetPrimAtPath("/Character/body"))
    assert kin.GetPointsAttr().GetTimeSamples() == CODES[:4]
    for code in CODES[:4]:
        M = np.array(anim.ComputeLocalToWorldTransform(code))
        want = np.asarray(anim.GetPointsAttr().Get(code), float) @ M[:3, :3] + M[3, :3]
        got = np.asarray(kin.GetPointsAttr().Get(code))
        assert got.dtype == np.float32 and np.array_equal(got, want.astype(np.float32)), code
    # its triangles cover the input's faces (quads split in two), on the same vertices
    tris = np.asarray(kin.GetFaceVertexIndicesAttr().Get()).reshape(-1, 3)
    assert len(tris) == 2 * len(anim.GetFaceVertexCountsAttr().Get()) and len(got) == len(P)


def test_a_generated_kinematic_surface_is_exported_as_the_run_slid_on_it(tmp_path):
    """A generator's surface, rebuilt by the export from the scene: at every frame the positions
    the run itself wrote to its kinematic XDMF series while it ran, rounded to float32."""
    import meshio
    scene = make_scene(tmp_path, {"mesh": {"generator": "rigid_sheet", "params": {"n": [4, 3], "nframes": 4}},
                                  "materials": [{"model": "snh", "youngs_modulus": 10.0, "poisson_ratio": 0.3}],
                                  "time": {"frames": 3}, "effects": {"skin": {}},
                                  "output": {"usd": True, "xdmf": True, "png_frames": []}}, "sheet")
    out = tmp_path / "out"
    Simulation(load_scene(scene)).run(out, progress=False)
    with meshio.xdmf.TimeSeriesReader(str(out / "sheet_kinematic.xdmf")) as r:
        _, cells = r.read_points_cells()
        series = [r.read_data(k)[1]["position"] for k in range(r.num_steps)]
    stage = Usd.Stage.Open(str(out / "sheet.usd"))
    kin = UsdGeom.Mesh(stage.GetPrimAtPath("/sheet/kinematic"))
    assert np.array_equal(np.asarray(kin.GetFaceVertexIndicesAttr().Get()).reshape(-1, 3),
                          cells[0].data)
    assert kin.GetPointsAttr().GetTimeSamples() == [1.0, 2.0, 3.0] and len(series) == 3
    for code, X in zip((1.0, 2.0, 3.0), series):
        assert np.array_equal(np.asarray(kin.GetPointsAttr().Get(code)), X.astype(np.float32)), code


BONES = """
name = "bones"
[mesh]
generator = "grid_box"
params = { n = [2, 2, 2], size = [0.2, 0.2, 0.2] }
[[materials]]
model = "snh"
youngs_modulus = 100.0
poisson_ratio = 0.3
[time]
frames = 3
[effects.elasticity]
[[effects.attachments]]
where = "x[2] < 1e-9"
[effects.contact]
dhat = 0.01
[[effects.contact.bones]]
name = "humerus"
capsule = { length = 0.5, radius = 0.05, h = 0.05, center = [1.0, 0.0, 0.5], axis = [0.0, 1.0, 1.0] }
motion = { axis = [0.0, 0.0, 1.0], center = [1.0, 0.5, 0.0], angle = "0.6 * t", translation = ["0.1 * t", "0", "0"] }
[[effects.contact.bones]]
box = { size = [1.0, 2.0, 0.1], center = [0.0, 0.0, -2.0] }
motion = { keyframes = [ { t = 0.0, translation = [0.0, 0.0, 0.0] }, { t = 1.0, angle = 0.2, translation = [0.0, 0.0, -0.3] } ] }
[output]
usd = true
png_frames = []
"""


def _rot_z(th):
    c, s = np.cos(th), np.sin(th)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def test_tets_and_bones(tmp_path):
    """A tet box beside two moving bones: the TetMesh and its boundary Mesh carry the frames; the
    bones' world transforms put a capsule's end centres and a box's corners where the scene's
    motion (written out here by hand) puts them at each frame's time."""
    pytest.importorskip("ipctk")
    scene = tmp_path / "bones.toml"
    scene.write_text(BONES)
    out = tmp_path / "out"
    assert main(["run", str(scene), "--out", str(out), "--quiet"]) == 0
    X, cells, frames = _frames_h5(out, "bones")
    stage = Usd.Stage.Open(str(out / "bones.usd"))
    assert problems(out / "bones.usd") == []
    tm = UsdGeom.TetMesh(stage.GetPrimAtPath("/bones/flesh"))
    surf = UsdGeom.Mesh(stage.GetPrimAtPath("/bones/flesh_surface"))
    assert np.array_equal(np.asarray(tm.GetTetVertexIndicesAttr().Get()), cells)
    stats = json.loads((out / "stats.json").read_text())
    times = [r["sim_time"] for r in stats["frames"]]
    codes = [1.0, 2.0, 3.0]
    for t, code, f in zip(times, codes, frames):
        x = X + f["displacement"]
        assert np.array_equal(np.asarray(tm.GetPointsAttr().Get(code)), x.astype(np.float32))
        for name in ("J", "energy_density", "von_mises"):
            v = UsdGeom.PrimvarsAPI(tm).GetPrimvar(name)
            assert v.GetInterpolation() == "uniform" and np.array_equal(v.Get(code), f[name])
        sp = np.asarray(surf.GetPointsAttr().Get(code), float)
        assert np.isin(sp, x.astype(np.float32)).all()             # boundary points of the same frame
        # capsule: local ±z ends → the rest centres ± a L/2, moved by R_z(0.6 t) about (1, 0.5, 0) + (0.1 t, 0, 0)
        cap = UsdGeom.Capsule(stage.GetPrimAtPath("/bones/bones/humerus/shape"))
        assert cap.GetHeightAttr().Get() == 0.5 and cap.GetRadiusAttr().Get() == 0.05
        M = np.array(cap.ComputeLocalToWorldTransform(code))
        a = np.array([0.0, 1.0, 1.0]) / np.sqrt(2)
        for s in (-1, 1):
            rest = np.array([1.0, 0.0, 0.5]) + s * 0.25 * a
            want = _rot_z(0.6 * t) @ (rest - [1.0, 0.5, 0.0]) + [1.0, 0.5, 0.0] + [0.1 * t, 0, 0]
            got = np.array([0, 0, s * 0.25, 1.0]) @ M
            assert np.allclose(got[:3], want, atol=1e-12), (t, s)
        cube = UsdGeom.Cube(stage.GetPrimAtPath("/bones/bones/bones_1_/shape"))
        M = np.array(cube.ComputeLocalToWorldTransform(code))
        corner = np.array([0.5, 0.5, 0.5, 1.0]) @ M
        want = _rot_z(0.2 * t) @ np.array([0.5, 1.0, -1.95]) + [0, 0, -0.3 * t]
        assert np.allclose(corner[:3], want, atol=1e-12)


FAILS_AT_3_USD = edited(FAILS_AT_3, {"output": {"xdmf": False, "usd": True, "png_frames": []}})


def test_a_failed_run_exports_the_frames_it_kept(tmp_path, capsys):
    scene = make_scene(tmp_path, FAILS_AT_3_USD, "fail")
    out = tmp_path / "out"
    assert main(["run", str(scene), "--out", str(out), "--quiet"]) == 2
    assert not (out / "fail.xdmf").exists()               # usd alone keeps the frame files
    stage = Usd.Stage.Open(str(out / "fail.usd"))
    tm = UsdGeom.TetMesh(stage.GetPrimAtPath("/fail/flesh"))
    assert tm.GetPointsAttr().GetTimeSamples() == [1.0, 2.0, 3.0]
    meta = stage.GetRootLayer().customLayerData["fem_skin"]
    assert meta["status"] == "failed" and meta["frames_exported"] == 3
    assert meta["failure"]["reason"] == "DIVERGED_MAX_IT" and meta["failure"]["frame"] == "3"
    # the command exports the same folder to the same bytes
    assert main(["export", str(out), "--usd", str(tmp_path / "again.usd")]) == 0
    assert (tmp_path / "again.usd").read_bytes() == (out / "fail.usd").read_bytes()


# The swinging box of the durable tests, small; usd = true.
BOX_USD = {"mesh": {"params": {"n": [4, 2, 2]}}, "time": {"frames": 5, "substeps": 1},
           "output": {"usd": True}}


def _straight_and_resumed(tmp_path, scene, overrides=None, stop_after=2):
    straight, resumed = tmp_path / "straight", tmp_path / "resumed"
    Simulation(load_scene(scene, overrides)).run(straight, progress=False)

    def interrupt(res):
        if res.frame == stop_after:
            raise KeyboardInterrupt
    with pytest.raises(KeyboardInterrupt):
        Simulation(load_scene(scene, overrides)).run(resumed, progress=False, on_frame=interrupt)
    assert json.loads((resumed / "stats.json").read_text())["frames_completed"] == stop_after + 1
    Simulation(load_scene(scene, overrides)).run(resumed, progress=False, resume=True)
    assert json.loads((resumed / "stats.json").read_text())["resumed_from"] == stop_after + 1
    return straight, resumed


def test_a_resumed_run_exports_the_same_file_as_a_straight_one(tmp_path):
    """A dynamic box resumes bit for bit, so its file is the same to the byte."""
    box = make_scene(tmp_path, SWINGING_BOX, "box")
    straight, resumed = _straight_and_resumed(tmp_path / "box", box, BOX_USD)
    assert (straight / "box.usd").read_bytes() == (resumed / "box.usd").read_bytes()


@pytest.mark.parametrize("stop_after, predictor, substeps, relax_phi",
                         [(0, "inertial", 1, 0.2), (2, "inertial", 1, 0.2), (1, "surface", 2, 0.2),
                          (2, "inertial", 1, 1.0)])
def test_a_resumed_skin_is_its_straight_run_to_the_bit(tmp_path, stop_after, predictor, substeps, relax_phi):
    """A dynamic sliding skin (ray-walk anchors, ILU-GMRES tangent solves; the surface predictor
    reads the anchor points the last solve started from) ended at frame ``stop_after`` and
    resumed: every frame file holds the straight run's arrays to the bit,
    stats.json the same Newton figures and energies, and the USD export is the same bytes. (The
    solver kept its block-Jacobi ILU KSP across frames and the resumed skin drifted 2e-13 a frame
    later until LinearSolver.new_frame rebuilt every Krylov KSP.) With relax_phi = 1 every
    compressed cell relaxes its normal springs, so the relaxation factors must resume too."""
    _anim(tmp_path)
    scene = _skin_scene(tmp_path, time={"frames": 5, "mode": "dynamic", "dt": 1.0 / 24.0, "substeps": substeps},
                        effects={"skin": {"normal_stiffness": 1e5, "tangent_stiffness": 100.0,
                                          "relax_phi": relax_phi},
                                 "inertia": {"predictor": predictor}})
    straight, resumed = _straight_and_resumed(tmp_path / "skin", scene, stop_after=stop_after)
    _, _, fa = _frames_h5(straight, "skin")
    _, _, fb = _frames_h5(resumed, "skin")
    assert len(fa) == len(fb) == 5
    for k, (a, b) in enumerate(zip(fa, fb)):
        assert sorted(a) == sorted(b), k
        for name in a:
            assert np.array_equal(a[name], b[name]), (k, name)
    sa, sb = (json.loads((d / "stats.json").read_text())["frames"] for d in (straight, resumed))
    relaxed = [r["skin"]["relaxed_vertices"] for r in sa]
    assert (relaxed[stop_after] > 0) == (relax_phi == 1.0), relaxed     # the case does what it says
    for ra, rb in zip(sa, sb):
        for key in ("newton_iterations", "residual", "energy", "residuals", "skin", "anchors"):
            assert ra.get(key) == rb.get(key), (ra["frame"], key)
    assert_same_stage(straight / "skin.usd", resumed / "skin.usd", rtol=0.0)     # says where
    assert (straight / "skin.usd").read_bytes() == (resumed / "skin.usd").read_bytes()


def _drawn(stage, purposes):
    """The geometry prims a traversal for ``purposes`` draws (visible, purpose among them)."""
    return sorted(str(p.GetPath()) for p in stage.Traverse()
                  if p.IsA(UsdGeom.Gprim) and UsdGeom.Imageable(p).ComputePurpose() in purposes
                  and UsdGeom.Imageable(p).ComputeVisibility() != UsdGeom.Tokens.invisible)


def test_a_viewer_draws_the_tetmesh_or_its_boundary_never_both(tmp_path):
    """The TetMesh renders (purpose render) and its boundary Mesh is its proxy (purpose proxy,
    the TetMesh's proxyPrim): a viewport (default + proxy, usdview's default) draws only the
    boundary, a render (default + render) only the TetMesh; the proxy's triangles are, at every
    time code, the surface faces usd-core computes from the TetMesh; the stage validates."""
    box = make_scene(tmp_path, SWINGING_BOX, "box")
    out = tmp_path / "out"
    Simulation(load_scene(box, BOX_USD)).run(out, progress=False)
    assert problems(out / "box.usd") == []
    stage = Usd.Stage.Open(str(out / "box.usd"))
    T = UsdGeom.Tokens
    assert _drawn(stage, (T.default_, T.proxy)) == ["/box/flesh_surface"]
    assert _drawn(stage, (T.default_, T.render)) == ["/box/flesh"]
    tm = UsdGeom.TetMesh(stage.GetPrimAtPath("/box/flesh"))
    surf = UsdGeom.Mesh(stage.GetPrimAtPath("/box/flesh_surface"))
    assert UsdGeom.Imageable(tm).ComputeProxyPrim()[0].GetPath() == surf.GetPath()
    codes = tm.GetPointsAttr().GetTimeSamples()
    assert codes == surf.GetPointsAttr().GetTimeSamples() and len(codes) == 5

    def triangles(points, faces):       # each triangle's corners from its least one on (winding kept)
        out = []
        for c in np.asarray(points, float)[np.asarray(faces).reshape(-1, 3)]:
            c = list(map(tuple, c))
            k = c.index(min(c))
            out.append(tuple(c[k:] + c[:k]))
        return sorted(out)
    for code in codes:
        want = triangles(tm.GetPointsAttr().Get(code), UsdGeom.TetMesh.ComputeSurfaceFaces(tm, code))
        got = triangles(surf.GetPointsAttr().Get(code), surf.GetFaceVertexIndicesAttr().Get())
        assert got == want, code


def test_export_refuses_what_it_cannot_export(tmp_path, capsys):
    def refused(*argv, words):
        code = main(["export", *map(str, argv)])
        err = capsys.readouterr().err
        assert code == 2 and err.startswith("fem-skin: error: ") and err.count("\n") == 1, err
        for w in words:
            assert w in err, (w, err)
    refused(tmp_path / "nothing", "--usd", tmp_path / "o.usd", words=["no such run folder"])
    (tmp_path / "empty").mkdir()
    refused(tmp_path / "empty", "--usd", tmp_path / "o.usd", words=["no stats.json"])
    for text, why in (("{", "is not readable JSON"),
                      ("[" * 5000 + "]" * 5000, "is not readable JSON (nested 5000 levels deep")):
        (tmp_path / "empty" / "stats.json").write_text(text)
        refused(tmp_path / "empty", "--usd", tmp_path / "o.usd", words=["stats.json: " + why])
    scene = make_scene(tmp_path, edited(FAILS_AT_3, {"output": {"png_frames": []}}), "fail")
    out = tmp_path / "out"
    main(["run", str(scene), "--out", str(out), "--quiet"])
    capsys.readouterr()
    refused(out, "--usd", tmp_path / "o.obj", words=["must end in .usd"])
    (tmp_path / "file").write_text("")
    refused(out, "--usd", tmp_path / "file" / "o.usd", words=["cannot write there"])
    (out / "frames" / "0001.h5").unlink()
    refused(out, "--usd", tmp_path / "o.usd", words=["frames/0001.h5 is missing"])
    assert not (tmp_path / "o.usd").exists()
    stats = json.loads((out / "stats.json").read_text())
    stats["frames_completed"] = 0
    (out / "stats.json").write_text(json.dumps(stats))
    refused(out, "--usd", tmp_path / "o.usd", words=["kept no completed frame"])
