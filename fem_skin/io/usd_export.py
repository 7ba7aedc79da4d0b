"""A run folder as one USD file (``fem-skin export DIR --usd out.usd``, ``[output] usd = true``).

Read from the folder only (``fem_skin.io.kept_frames``): a failed, interrupted or resumed run
exports exactly the frames it kept, and a resumed run the same file as a straight one. Under the
default prim ``/NAME`` (the scene's name), every kept frame is a time sample:

* ``skin``: a membrane as a ``UsdGeom.Mesh`` (a USD source's own polygons again, through the face
  map of its triangulation), or
* ``kinematic`` (beside ``skin``): the kinematic surface the skin slid on, at each kept frame's
  time code, a triangle Mesh of purpose ``guide``;
* ``flesh``: a tet mesh as a ``UsdGeom.TetMesh`` (surface faces authored; purpose ``render``) and
  ``flesh_surface``, its boundary as a ``UsdGeom.Mesh`` (purpose ``proxy``, the TetMesh's
  ``proxyPrim``): viewports draw the proxy, renders the TetMesh, never both at once;
* every field of the frame files as a float64 primvar: per vertex (``vertex``: displacement,
  velocity, skin offsets, relaxation, contact force …) or per cell (``uniform``: J, energy
  density, von Mises, phi, activation, fiber …; on a polygon face the rest-area-weighted mean of
  its triangles, exact for triangles); ``velocities`` for motion blur; ``primvars:rest``;
  regions as ``GeomSubset``s (family ``regions``);
* ``bones/NAME``: each contact bone, an Xform sampled with its rigid motion at the time of each
  frame (``fem_skin.contact.bones``), holding a ``Capsule``, a ``Cube`` or its ``Mesh``;
* layer metadata ``customLayerData.fem_skin``: the scene, its hash, the commit, the status and
  failure, and the solver figures of each frame (Newton iterations, residual, energy, linear
  solver, stop rule).

Time codes: simulation frame f is time code ``first + f``, ``first`` being the USD input's first
frame (the kinematic surface's ``frames[0]``, a TetMesh stage's start) or 1; time codes per
second are the input stage's, else 1/dt (dynamic) or 24. Units: the input's ``metersPerUnit``
and ``upAxis`` (else 1 and Z), so the result lines up with the animation it came from when both
are in one stage. Points are float32 (USD's ``point3f``): float32(x / metersPerUnit), x the
frame's float64 position; primvars keep float64.
"""
from __future__ import annotations

import itertools
import os
from pathlib import Path

import numpy as np

from fem_skin.config.schema import SceneError
from fem_skin.io.kept_frames import KeptRun, RunFolderError
from fem_skin.trimesh.topology import boundary_faces

OUT_EXTENSIONS = (".usd", ".usda", ".usdc")
_partial = itertools.count()


class UsdExportError(SceneError):
    pass


class _SceneFiles:
    """What ``fem_skin.contact.bones`` and ``fem_skin.sliding.sources`` ask of a scene: paths
    relative to the scene file, and its ``[mesh]`` table (a skin's default surface)."""

    def __init__(self, scene_path: str, mesh: dict | None = None):
        self.path = Path(scene_path)
        self.mesh = mesh or {}

    def resolve(self, relative: str) -> Path:
        p = Path(relative)
        return p if p.is_absolute() else self.path.parent / p


def export_usd(run_dir, out) -> Path:
    """Write ``out`` from the run folder ``run_dir``; returns ``out``. The file is written under
    a temporary name, validated (``fem_skin.usd.validate``) and then moved into place."""
    out = Path(out)
    if out.suffix.lower() not in OUT_EXTENSIONS:
        raise UsdExportError(f"--usd {out}: the file name must end in {', '.join(OUT_EXTENSIONS)} "
                             f"(.usd and .usdc are binary, .usda text)")
    run = KeptRun(run_dir)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise UsdExportError(f"--usd {out}: cannot write there ({e.strerror or e})") from None
    tmp = out.with_name(f".{out.stem}.partial-{os.getpid()}-{next(_partial)}{out.suffix}")
    try:
        _write(run, tmp)
        from fem_skin.usd.validate import problems
        found = problems(tmp)
        if found:
            raise UsdExportError(f"{out}: the exported stage does not validate: {found[0]}"
                                 + (f" (and {len(found) - 1} more)" if len(found) > 1 else ""))
        os.replace(tmp, out)
    except OSError as e:
        raise UsdExportError(f"--usd {out}: cannot write there ({e.strerror or e})") from None
    finally:
        tmp.unlink(missing_ok=True)
    return out


def _write(run: KeptRun, path: Path) -> None:
    from pxr import Tf
    from fem_skin.usd import write
    st = run.stats
    info = st["build"].get("usd_input") or {}
    t = st["time"]
    mpu = float(info.get("meters_per_unit", 1.0))
    tcps = float(info.get("time_codes_per_second")
                 or (1.0 / t["dt"] if t["mode"] == "dynamic" else 24.0))
    first = float(info.get("first_time_code", 1.0))
    codes = [first + int(r["frame"]) for r in run.records]
    root = "/" + Tf.MakeValidIdentifier(run.name)
    stage, _ = write.new_stage(path, root[1:], mpu, info.get("up_axis", "Z"), tcps, codes[0], codes[-1])
    scale = (lambda x: x) if mpu == 1.0 else (lambda x: np.asarray(x) / mpu)
    if run.mesh.cells.shape[1] == 3:
        _skin(stage, f"{root}/skin", run, codes, scale)
        _kinematic(stage, f"{root}/kinematic", run, codes, scale)
    else:
        _tets(stage, f"{root}/flesh", run, codes, scale)
    _bones(stage, f"{root}/bones", run, codes, scale)
    _metadata(stage, run, codes)
    stage.GetRootLayer().Save()


def _frames(run: KeptRun, codes):
    """(time code, positions, fields, centers) of every kept frame."""
    X = run.mesh.points
    for rec, code in zip(run.records, codes):
        arrays, centers = run.frame(rec)
        u = arrays.get("displacement")
        if u is None:
            raise RunFolderError(f"{run.frame_file(rec)}: has no displacement")
        yield code, X + u, arrays, centers


def _skin(stage, path: str, run: KeptRun, codes, scale) -> None:
    from pxr import UsdGeom
    from fem_skin.usd import write
    m = run.mesh
    poly = m.polygons
    if poly is not None:
        geom = write.define_mesh(stage, path, poly["face_vertex_counts"], poly["face_vertex_indices"],
                                 poly["left_handed"])
        tface = poly["triangle_face"]
        nfaces = len(poly["face_vertex_counts"])
        p = m.points[m.cells]
        area = 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)
        face_area = np.bincount(tface, area, nfaces)

        def per_face(v):            # rest-area-weighted mean of each face's triangles
            v = np.asarray(v, float)
            w = (area[:, None] * v.reshape(len(v), -1))
            out = np.stack([np.bincount(tface, w[:, j], nfaces) for j in range(w.shape[1])], 1)
            return (out / face_area[:, None]).reshape((nfaces,) + v.shape[1:])
        face_tags = np.zeros(nfaces, np.int64)
        face_tags[tface] = m.cell_tags
    else:
        geom = write.define_mesh(stage, path, np.full(len(m.cells), 3), m.cells.ravel())
        per_face, face_tags = (lambda v: v), m.cell_tags
    write.set_points(geom, scale(m.points))
    write.rest_primvar(geom, scale(m.points))
    write.subsets(geom, UsdGeom.Tokens.face, "regions", face_tags, m.names)
    for code, x, arrays, centers in _frames(run, codes):
        write.set_points(geom, scale(x), code)
        _fields(geom, arrays, centers, code, scale, per_cell=per_face)


def _kinematic(stage, path: str, run: KeptRun, codes, scale) -> None:
    """The kinematic surface a skin slid on (``[effects.skin]``'s surface, loaded from the scene
    as the run loaded it), at each kept frame f its positions of frame f at that frame's time
    code: a triangle Mesh of purpose ``guide`` (drawn by viewers that show guides, never
    rendered: in a shot the animation it came from is the body that renders)."""
    cfg = run.stats["scene_config"].get("effects", {}).get("skin")
    if cfg is None:
        return
    from pxr import UsdGeom
    from fem_skin.sliding.sources import load_surface, surface_config
    from fem_skin.usd import write
    files = _SceneFiles(run.stats["scene"], run.stats["scene_config"].get("mesh"))
    surface = load_surface(surface_config(files, cfg), files, "effects.skin.surface").surface
    g = write.define_mesh(stage, path, np.full(len(surface.faces), 3), surface.faces.ravel())
    UsdGeom.Imageable(g.GetPrim()).CreatePurposeAttr(UsdGeom.Tokens.guide)
    write.set_points(g, scale(surface.rest))
    for rec, code in zip(run.records, codes):
        write.set_points(g, scale(surface.positions(int(rec["frame"]))), code)


def _tets(stage, path: str, run: KeptRun, codes, scale) -> None:
    from pxr import UsdGeom
    from fem_skin.usd import write
    m = run.mesh
    tm = write.define_tetmesh(stage, path, m.cells)
    tris, owner = boundary_faces(m.cells)
    used, local = np.unique(tris, return_inverse=True)
    surf = write.define_mesh(stage, path + "_surface", np.full(len(tris), 3), local.ravel())
    # One of the two is drawn: the TetMesh renders (purpose render), its boundary stands in for
    # it in viewports (purpose proxy, the TetMesh's proxyPrim), so a viewer that draws TetMesh
    # shows one surface, not two on top of each other, and one without it shows the proxy.
    UsdGeom.Imageable(tm.GetPrim()).CreatePurposeAttr(UsdGeom.Tokens.render)
    UsdGeom.Imageable(surf.GetPrim()).CreatePurposeAttr(UsdGeom.Tokens.proxy)
    UsdGeom.Imageable(tm.GetPrim()).CreateProxyPrimRel().SetTargets([surf.GetPath()])
    for g, pts in ((tm, m.points), (surf, m.points[used])):
        write.set_points(g, scale(pts))
        write.rest_primvar(g, scale(pts))
    write.subsets(tm, UsdGeom.Tokens.tetrahedron, "regions", m.cell_tags, m.names)
    write.subsets(surf, UsdGeom.Tokens.face, "regions", m.cell_tags[owner], m.names)
    for code, x, arrays, centers in _frames(run, codes):
        write.set_points(tm, scale(x), code)
        write.set_points(surf, scale(x[used]), code)
        _fields(tm, arrays, centers, code, scale)
        _fields(surf, arrays, centers, code, scale, per_vertex=lambda v: v[used],
                per_cell=lambda v: v[owner])


def _fields(geom, arrays, centers, code, scale, per_vertex=lambda v: v, per_cell=lambda v: v):
    from pxr import UsdGeom
    from fem_skin.usd import write
    for name in sorted(arrays):
        v = arrays[name]
        if centers[name] == "Node":
            write.primvar(geom, name, per_vertex(v), UsdGeom.Tokens.vertex, code)
        else:
            write.primvar(geom, name, per_cell(v), UsdGeom.Tokens.uniform, code)
    if "velocity" in arrays:                    # motion blur: stage units per second
        write.set_velocities(geom, scale(per_vertex(arrays["velocity"])), code)


def _bones(stage, path: str, run: KeptRun, codes, scale) -> None:
    """Each bone of ``[effects.contact]`` at the time of each kept frame (its pose during the
    frame's last solve)."""
    cfg = run.stats["scene_config"].get("effects", {}).get("contact")
    if not cfg or not cfg.get("bones"):
        return
    from pxr import Tf, UsdGeom
    from fem_skin.contact.bones import bone_from_config
    from fem_skin.usd import write
    files = _SceneFiles(run.stats["scene"])
    UsdGeom.Scope.Define(stage, path)
    for i, b in enumerate(cfg["bones"]):
        where = f"{run.stats['scene']}: effects.contact.bones[{i}]"
        bone = bone_from_config(b, where, files)
        xf = UsdGeom.Xform.Define(stage, f"{path}/{Tf.MakeValidIdentifier(bone.name)}")
        poses = {}
        for rec, code in zip(run.records, codes):
            R, d = bone.motion.transform(float(rec["sim_time"]))
            poses[code] = (R, scale(d))
        write.rigid_transform(xf, poses)
        _bone_shape(stage, f"{xf.GetPath()}/shape", b, bone, scale)


def _bone_shape(stage, path: str, cfg: dict, bone, scale) -> None:
    """The bone's rest shape in its Xform: a Capsule or Cube placed by a static transform, or the
    bone file's triangles. (Centre and axis defaults are those of bones.bone_from_config.)"""
    from pxr import UsdGeom
    from fem_skin.trimesh.geometry import rotation_matrix
    from fem_skin.usd import write
    if "capsule" in cfg:
        c = cfg["capsule"]
        g = UsdGeom.Capsule.Define(stage, path)
        g.CreateAxisAttr(UsdGeom.Tokens.z)
        g.CreateHeightAttr(float(scale(c["length"])))
        g.CreateRadiusAttr(float(scale(c["radius"])))
        a = np.asarray(c.get("axis", [1.0, 0.0, 0.0]), float)
        a /= np.linalg.norm(a)
        z = np.array([0.0, 0.0, 1.0])
        turn = np.cross(z, a)
        R = (rotation_matrix(turn / np.linalg.norm(turn), float(np.arccos(np.clip(a @ z, -1, 1))))
             if np.linalg.norm(turn) > 1e-12 else np.diag([1.0, -1.0, -1.0]) if a[2] < 0 else np.eye(3))
        write.rigid_transform(g, {None: (R, scale(np.asarray(c.get("center", [0.0] * 3), float)))})
        g.CreateExtentAttr(_capsule_extent(float(scale(c["length"])), float(scale(c["radius"]))))
    elif "box" in cfg:
        bx = cfg["box"]
        g = UsdGeom.Cube.Define(stage, path)
        g.CreateSizeAttr(1.0)
        g.CreateExtentAttr([(-0.5, -0.5, -0.5), (0.5, 0.5, 0.5)])
        write.rigid_transform(g, {None: (np.diag(scale(np.asarray(bx["size"], float))),
                                         scale(np.asarray(bx.get("center", [0.0] * 3), float)))})
    else:
        g = write.define_mesh(stage, path, np.full(len(bone.faces), 3), bone.faces.ravel())
        write.set_points(g, scale(bone.rest))


def _capsule_extent(height: float, radius: float):
    h = height / 2 + radius
    return [(-radius, -radius, -h), (radius, radius, h)]


def _metadata(stage, run: KeptRun, codes) -> None:
    """customLayerData.fem_skin: what made the file and how each frame's solve went (nothing that
    differs between a straight and a resumed run: no timings)."""
    from pxr import Vt
    st, recs = run.stats, run.records
    frames = {"frame": Vt.IntArray([int(r["frame"]) for r in recs]),
              "time_code": Vt.DoubleArray([float(c) for c in codes]),
              "sim_time": Vt.DoubleArray([float(r["sim_time"]) for r in recs]),
              "newton_iterations": Vt.IntArray([int(r["newton_iterations"]) for r in recs]),
              "residual": Vt.DoubleArray([float(r["residual"]) for r in recs]),
              "energy": Vt.DoubleArray([float(r["energy"]) for r in recs]),
              "linear_solver": Vt.StringArray([str(r.get("solver", {}).get("linear_solver", "")) for r in recs]),
              "stop": Vt.StringArray([str(r.get("solver", {}).get("stop", "")) for r in recs])}
    failure = st.get("failure") or {}
    data = {"scene": str(st.get("scene", "")), "scene_hash": str(st.get("scene_hash", "")),
            "commit": str(st.get("commit") or "unknown"), "status": str(st.get("status", "")),
            "frames_requested": int(st.get("frames_requested", len(recs))),
            "frames_exported": len(recs), "frames": frames,
            "failure": {k: str(v) for k, v in failure.items()}}
    usd_input = st["build"].get("usd_input")
    if usd_input:
        data["usd_input"] = {"file": str(usd_input["file"]), "prim": str(usd_input["prim"])}
    layer = stage.GetRootLayer()
    layer.customLayerData = {"fem_skin": data}
    layer.documentation = (f"fem_skin run of {st.get('scene')} ({len(recs)} of "
                           f"{st.get('frames_requested')} frames, {st.get('status')})")
