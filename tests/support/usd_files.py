"""USD input files for the tests, written with ``pxr`` directly (not with fem_skin's own writer,
so a reader test does not check fem_skin against itself). Every function returns the path."""
from __future__ import annotations

from pathlib import Path

import numpy as np


def grid_quads(nx: int, ny: int, size=(1.0, 1.0)) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(points (n, 3), faceVertexCounts, faceVertexIndices) of an nx × ny quad sheet in z = 0,
    counter-clockwise seen from +z."""
    xs, ys = np.linspace(0, size[0], nx + 1), np.linspace(0, size[1], ny + 1)
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    P = np.column_stack([X.ravel(), Y.ravel(), np.zeros(X.size)])
    idx = np.arange(len(P)).reshape(nx + 1, ny + 1)
    quads = np.stack([idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]], -1).reshape(-1, 4)
    return P, np.full(len(quads), 4), quads.ravel()


def write_mesh(path, frames: dict, counts, indices, prim="/Character/body", meters_per_unit=1.0,
               time_codes_per_second=24.0, up_axis="Z", translate=None, subsets=None,
               time_range=None, orientation="rightHanded", primvars=None, topology_at=None,
               default_points=None) -> Path:
    """A UsdGeom.Mesh at ``prim`` whose points are ``frames`` {time code: (n, 3)}; ``translate``
    {time code: (3,)} animates the parent Xform; ``subsets`` {name: face ids} (face GeomSubsets);
    ``primvars`` {name: (values, interpolation)}; ``topology_at`` {time code: (counts, indices)}
    time-samples the topology."""
    from pxr import Gf, Sdf, Usd, UsdGeom, Vt
    path = Path(path)
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageMetersPerUnit(stage, meters_per_unit)
    UsdGeom.SetStageUpAxis(stage, up_axis)
    stage.SetTimeCodesPerSecond(time_codes_per_second)
    if time_range is not None:
        stage.SetStartTimeCode(time_range[0])
        stage.SetEndTimeCode(time_range[1])
    parent = prim.rsplit("/", 1)[0] or "/"
    if parent != "/":
        xf = UsdGeom.Xform.Define(stage, parent)
        stage.SetDefaultPrim(stage.GetPrimAtPath("/" + parent.strip("/").split("/")[0]))
        if translate:
            op = xf.AddTranslateOp()
            for t, d in translate.items():
                op.Set(Gf.Vec3d(*map(float, d)), t)
    mesh = UsdGeom.Mesh.Define(stage, prim)
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray([int(c) for c in counts]))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray([int(i) for i in indices]))
    mesh.CreateOrientationAttr(orientation)
    for t, (c, i) in (topology_at or {}).items():
        mesh.GetFaceVertexCountsAttr().Set(Vt.IntArray([int(x) for x in c]), t)
        mesh.GetFaceVertexIndicesAttr().Set(Vt.IntArray([int(x) for x in i]), t)
    attr = mesh.CreatePointsAttr()
    if default_points is not None:
        attr.Set(Vt.Vec3fArray.FromNumpy(np.asarray(default_points, np.float32)))
    for t, P in frames.items():
        attr.Set(Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(P, np.float32)), t)
    for name, ids in (subsets or {}).items():
        UsdGeom.Subset.CreateGeomSubset(UsdGeom.Imageable(mesh), name, "face",
                                        Vt.IntArray([int(i) for i in ids]), "regions")
    for name, (vals, interp) in (primvars or {}).items():
        pv = UsdGeom.PrimvarsAPI(mesh.GetPrim()).CreatePrimvar(name, Sdf.ValueTypeNames.Point3fArray, interp)
        pv.Set(Vt.Vec3fArray.FromNumpy(np.asarray(vals, np.float32)))
    stage.GetRootLayer().Save()
    return path


def write_tetmesh(path, points, tets, prim="/Rig/muscle", meters_per_unit=1.0, subsets=None,
                  primvars=None, orientation="rightHanded", surface_faces=True) -> Path:
    """A UsdGeom.TetMesh; ``subsets`` {name: (element type, ids)}; ``primvars`` {name: (values,
    interpolation)} written as float3 (n, 3) or float (n,)."""
    from pxr import Sdf, Usd, UsdGeom, Vt
    path = Path(path)
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageMetersPerUnit(stage, meters_per_unit)
    UsdGeom.SetStageUpAxis(stage, "Z")
    root = UsdGeom.Xform.Define(stage, "/" + prim.strip("/").split("/")[0])
    stage.SetDefaultPrim(root.GetPrim())
    tm = UsdGeom.TetMesh.Define(stage, prim)
    tm.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(np.asarray(points, np.float32)))
    tm.CreateTetVertexIndicesAttr(Vt.Vec4iArray.FromNumpy(np.asarray(tets, np.int32)))
    tm.CreateOrientationAttr(orientation)
    if surface_faces:
        tm.CreateSurfaceFaceVertexIndicesAttr(UsdGeom.TetMesh.ComputeSurfaceFaces(tm, Usd.TimeCode.Default()))
    for name, (kind, ids) in (subsets or {}).items():
        UsdGeom.Subset.CreateGeomSubset(UsdGeom.Imageable(tm), name, kind, Vt.IntArray([int(i) for i in ids]))
    for name, (vals, interp) in (primvars or {}).items():
        vals = np.asarray(vals, np.float32)
        if vals.ndim == 2:
            pv = UsdGeom.PrimvarsAPI(tm.GetPrim()).CreatePrimvar(name, Sdf.ValueTypeNames.Vector3fArray, interp)
            pv.Set(Vt.Vec3fArray.FromNumpy(vals))
        else:
            pv = UsdGeom.PrimvarsAPI(tm.GetPrim()).CreatePrimvar(name, Sdf.ValueTypeNames.FloatArray, interp)
            pv.Set(Vt.FloatArray.FromNumpy(vals))
    stage.GetRootLayer().Save()
    return path
