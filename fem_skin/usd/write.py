"""Writing time-sampled USD: a new stage with its units and time codes, point-based prims whose
``points`` (and ``extent``, ``velocities``) are sampled per time code, primvars, and rigid
transforms.

Precision: ``points``, ``extent`` and ``velocities`` are USD's float32 types (``point3f[]``,
``float3[]``, ``vector3f[]``), so positions are rounded to float32 once (from float64 metres divided
by ``metersPerUnit``); primvars are written in float64 (``double[]``, ``double3[]``,
``matrix3d[]``), so the values a run computed come back exactly.
"""
from __future__ import annotations

import numpy as np
from pxr import Gf, Sdf, Usd, UsdGeom, Vt

PRIMVAR_TYPES = {1: Sdf.ValueTypeNames.DoubleArray, 3: Sdf.ValueTypeNames.Double3Array,
                 9: Sdf.ValueTypeNames.Matrix3dArray}


def new_stage(path, root: str, meters_per_unit: float, up_axis: str, time_codes_per_second: float,
              start: float, end: float) -> tuple[Usd.Stage, Usd.Prim]:
    """A new stage (the format from the extension: .usd/.usdc binary, .usda text) with
    ``/root`` as its Xform default prim."""
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageMetersPerUnit(stage, meters_per_unit)
    UsdGeom.SetStageUpAxis(stage, up_axis)
    stage.SetTimeCodesPerSecond(time_codes_per_second)
    stage.SetFramesPerSecond(time_codes_per_second)
    stage.SetStartTimeCode(start)
    stage.SetEndTimeCode(end)
    prim = UsdGeom.Xform.Define(stage, f"/{root}").GetPrim()
    stage.SetDefaultPrim(prim)
    return stage, prim


def vec3f(a: np.ndarray) -> Vt.Vec3fArray:
    return Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(a, np.float32).reshape(-1, 3))


def define_mesh(stage, path: str, counts, indices, left_handed: bool = False) -> UsdGeom.Mesh:
    """A polygonal (not subdivided) Mesh with the given faces."""
    m = UsdGeom.Mesh.Define(stage, path)
    m.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.asarray(counts, np.int32)))
    m.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(np.asarray(indices, np.int32)))
    m.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    m.CreateOrientationAttr(UsdGeom.Tokens.leftHanded if left_handed else UsdGeom.Tokens.rightHanded)
    m.CreateDoubleSidedAttr(True)
    return m


def define_tetmesh(stage, path: str, tets: np.ndarray) -> UsdGeom.TetMesh:
    """A TetMesh (positively oriented tets: right-handed) with its surface faces authored."""
    t = UsdGeom.TetMesh.Define(stage, path)
    t.CreateTetVertexIndicesAttr(Vt.Vec4iArray.FromNumpy(np.ascontiguousarray(tets, np.int32)))
    t.CreateOrientationAttr(UsdGeom.Tokens.rightHanded)
    t.CreateSurfaceFaceVertexIndicesAttr(UsdGeom.TetMesh.ComputeSurfaceFaces(t, Usd.TimeCode.Default()))
    return t


def set_points(geom: UsdGeom.PointBased, points: np.ndarray, time=Usd.TimeCode.Default()) -> None:
    """``points`` and ``extent`` at ``time`` (float32)."""
    pts = vec3f(points)
    geom.GetPointsAttr().Set(pts, time)
    extent = UsdGeom.PointBased.ComputeExtent(pts)
    attr = geom.GetExtentAttr() if geom.GetExtentAttr().IsValid() else geom.CreateExtentAttr()
    attr.Set(extent, time)


def set_velocities(geom: UsdGeom.PointBased, v: np.ndarray, time) -> None:
    attr = geom.GetVelocitiesAttr() if geom.GetVelocitiesAttr().HasAuthoredValue() else geom.CreateVelocitiesAttr()
    attr.Set(vec3f(v), time)


def primvar(geom, name: str, values: np.ndarray, interpolation: str, time=Usd.TimeCode.Default()):
    """A float64 primvar of one value, 3-vector or 3×3 matrix per element (other widths: a
    ``double[]`` with ``elementSize``)."""
    values = np.asarray(values, np.float64)
    width = 1 if values.ndim == 1 else int(np.prod(values.shape[1:]))
    api = UsdGeom.PrimvarsAPI(geom.GetPrim())
    pv = api.GetPrimvar(name)
    if not pv.IsDefined():
        pv = api.CreatePrimvar(name, PRIMVAR_TYPES.get(width, Sdf.ValueTypeNames.DoubleArray), interpolation)
        if width not in PRIMVAR_TYPES:
            pv.SetElementSize(width)
    if width == 1 or width not in PRIMVAR_TYPES:
        pv.Set(Vt.DoubleArray.FromNumpy(np.ascontiguousarray(values.reshape(-1))), time)
    elif width == 3:
        pv.Set(Vt.Vec3dArray.FromNumpy(np.ascontiguousarray(values.reshape(-1, 3))), time)
    else:
        pv.Set(Vt.Matrix3dArray.FromNumpy(np.ascontiguousarray(values.reshape(-1, 3, 3))), time)
    return pv


def rest_primvar(geom, points: np.ndarray) -> None:
    """``primvars:rest`` (point3f, per vertex): the rest pose a TD's texture and deformer setups
    stick to (Houdini's rest attribute)."""
    pv = UsdGeom.PrimvarsAPI(geom.GetPrim()).CreatePrimvar("rest", Sdf.ValueTypeNames.Point3fArray,
                                                           UsdGeom.Tokens.vertex)
    pv.Set(vec3f(points))


def subsets(geom, element_type: str, family: str, tags: np.ndarray, names: dict) -> None:
    """One GeomSubset per named tag (the elements carrying it), in a family whose type says
    whether the subsets cover every element."""
    made = 0
    for name, tag in sorted(names.items(), key=lambda kv: kv[1]):
        idx = np.flatnonzero(tags == tag)
        if len(idx):
            UsdGeom.Subset.CreateGeomSubset(UsdGeom.Imageable(geom.GetPrim()), _identifier(name), element_type,
                                            Vt.IntArray.FromNumpy(idx.astype(np.int32)), family)
            made += len(idx)
    if made:
        kind = UsdGeom.Tokens.partition if made == len(tags) else UsdGeom.Tokens.nonOverlapping
        UsdGeom.Subset.SetFamilyType(UsdGeom.Imageable(geom.GetPrim()), family, kind)


def _identifier(name: str) -> str:
    from pxr import Tf
    return Tf.MakeValidIdentifier(str(name))


def rigid_transform(xformable: UsdGeom.Xformable, matrices: dict) -> None:
    """One ``xformOp:transform`` sampled at each time code: ``matrices`` {time code: (R, b)}
    with x = R X + b (column vectors; USD stores the transpose, row vectors); the time code
    None is the default (static) value."""
    op = xformable.AddTransformOp()
    for t, (R, b) in matrices.items():
        M = np.eye(4)
        M[:3, :3] = np.asarray(R, float).T
        M[3, :3] = b
        op.Set(Gf.Matrix4d(*M.ravel().tolist()), Usd.TimeCode.Default() if t is None else t)
