"""A ``UsdGeom.TetMesh`` as a flesh or muscle mesh (``MeshData``) in metres, world space.

* **Rest pose**: ``rest`` = a time code, or a point primvar; default: the ``points`` default
  value if one is authored, else the first time sample. Tets are re-oriented where inverted (a
  warning names them), all of them for ``orientation = "leftHanded"``.
* **Regions** (``[[materials]] region = NAME``, ``effects.activation.regions``):
  ``GeomSubset``s of element type ``tetrahedron``, tags 1, 2, … (a tet in two is refused).
* **Attachment groups** (``group = NAME`` of attachments, constraints, fiber ends): subsets of
  element type ``face`` (indices into ``surfaceFaceVertexIndices``, kept as tagged facets, so an
  area-weighted constraint measures them) and ``point`` (vertex groups).
* **Fibers and painted data**: every numeric primvar, per point (``vertex``/``varying``:
  ``MeshData.point_data``, what ``fibers = { source = "painted", point_data = NAME }`` reads) or per
  tet (``uniform``: ``MeshData.cell_data``, ``fibers = { source = "painted", cell_data = NAME }``).
"""
from __future__ import annotations

import numpy as np
from pxr import Usd, UsdGeom

from fem_skin.fem.mesh import MeshData, oriented
from fem_skin.usd.mesh_read import face_regions, subset_indices
from fem_skin.usd.stage import UsdInputError, constant_arrays, label, stage_info, time_samples, to_world


def read_tetmesh(prim, path, rest=None) -> MeshData:
    """The TetMesh ``prim`` (of the stage opened from ``path``) at its rest pose."""
    tm = UsdGeom.TetMesh(prim)
    prim_path = str(prim.GetPath())
    src = label(path, prim_path)
    points_attr = tm.GetPointsAttr()
    samples = time_samples(points_attr)
    if isinstance(rest, (int, float)):
        t = Usd.TimeCode(float(rest))
        if samples and float(rest) not in samples:
            raise UsdInputError(f"{label(path, prim_path, rest)}: no time sample of points for the "
                                f"rest pose (samples from {samples[0]:g} to {samples[-1]:g})")
    elif points_attr.Get(Usd.TimeCode.Default()) is not None or not samples:
        t = Usd.TimeCode.Default()
    else:
        t = Usd.TimeCode(samples[0])
    raw = points_attr.Get(t)
    if raw is None or len(raw) == 0:
        raise UsdInputError(f"{src}: the TetMesh has no points")
    points = np.asarray(raw, np.float64).reshape(-1, 3)
    if isinstance(rest, str):
        points = _point_primvar(tm, rest, len(points), path, prim_path)
    codes = [] if t.IsDefault() else [t.GetValue()]
    (tets,) = constant_arrays((tm.GetTetVertexIndicesAttr(),), codes, path, prim_path)
    tets = tets.reshape(-1, 4)
    if len(tets) == 0:
        raise UsdInputError(f"{src}: the TetMesh has no tetrahedra (tetVertexIndices is empty)")
    out = np.flatnonzero((tets < 0).any(axis=1) | (tets >= len(points)).any(axis=1))
    if len(out):
        raise UsdInputError(f"{src}: tetrahedron {out[0]} {tets[out[0]].tolist()} refers to a vertex "
                            f"outside 0..{len(points) - 1}")
    unused = np.setdiff1d(np.arange(len(points)), tets)
    if len(unused):
        raise UsdInputError(f"{src}: points {unused[:5].tolist()} belong to no tetrahedron "
                            f"({len(unused)} unused points; a simulation mesh uses every point)")
    if tm.GetOrientationAttr().Get() == UsdGeom.Tokens.leftHanded:
        tets = tets[:, [0, 2, 1, 3]]
    stage = prim.GetStage()
    # Simulation frame 0 is the stage's start time code (1 when none is authored).
    info = stage_info(stage, path, prim_path,
                      float(stage.GetStartTimeCode()) if stage.HasAuthoredTimeCodeRange() else 1.0)
    info.rest = rest
    X = to_world(prim, points, t, info.meters_per_unit)
    cells, flipped = oriented(X, tets, src)
    tags, names = face_regions(tm, len(cells), path, prim_path, UsdGeom.Tokens.tetrahedron)
    facets, ftags, groups = _groups(tm, names, len(points), path, prim_path)
    point_data, cell_data = _primvars(tm, t, len(points), len(cells), {rest} if isinstance(rest, str) else set())
    return MeshData(X, cells, tags.astype(np.int32), facets, ftags, names, point_data, src, flipped,
                    cell_data, groups, usd=info.record())


def _groups(tm, names: dict, n_points: int, path, prim_path):
    """Face subsets → (facets, facet tags), point subsets → vertex groups; names get the facet
    tags after the region tags."""
    prim = tm.GetPrim()
    surface = None
    facets, ftags, groups = [], [], {}
    for s in UsdGeom.Subset.GetAllGeomSubsets(UsdGeom.Imageable(prim)):
        kind, name = s.GetElementTypeAttr().Get(), s.GetPrim().GetName()
        if kind == UsdGeom.Tokens.point:
            groups[name] = subset_indices(s, n_points, kind, path, prim_path)
        elif kind == UsdGeom.Tokens.face:
            if surface is None:
                surface = np.asarray(tm.GetSurfaceFaceVertexIndicesAttr().Get() or [], np.int64).reshape(-1, 3)
                if len(surface) == 0:
                    raise UsdInputError(f"{label(path, prim_path)}: GeomSubset {name!r} names faces "
                                        f"but surfaceFaceVertexIndices is not authored")
            idx = subset_indices(s, len(surface), kind, path, prim_path)
            names[name] = max(names.values(), default=0) + 1
            facets.append(surface[idx])
            ftags.append(np.full(len(idx), names[name], np.int32))
    if facets:
        return np.concatenate(facets), np.concatenate(ftags), groups
    return np.zeros((0, 3), np.int64), np.zeros(0, np.int32), groups


def _point_primvar(tm, name: str, n_points: int, path, prim_path) -> np.ndarray:
    pv = UsdGeom.PrimvarsAPI(tm.GetPrim()).GetPrimvar(name)
    vals = pv.ComputeFlattened() if pv.IsDefined() else None
    arr = np.asarray(vals if vals is not None else [], np.float64)
    if not pv.IsDefined() or arr.shape != (n_points, 3) or pv.GetInterpolation() not in (
            UsdGeom.Tokens.vertex, UsdGeom.Tokens.varying):
        raise UsdInputError(f"{label(path, prim_path)}: no point primvar {name!r} of ({n_points}, 3) "
                            f"values for the rest pose")
    return arr


def _primvars(tm, t, n_points: int, n_tets: int, skip: set) -> tuple[dict, dict]:
    """Numeric primvars per point and per tet (flattened when indexed), at the rest time."""
    point_data, cell_data = {}, {}
    for pv in UsdGeom.PrimvarsAPI(tm.GetPrim()).GetPrimvarsWithValues():
        name = str(pv.GetPrimvarName())
        if name in skip:
            continue
        vals = pv.ComputeFlattened(t)
        try:
            arr = np.asarray(vals, np.float64)
        except (TypeError, ValueError):
            continue                              # strings, tokens, assets: not painted data
        if arr.ndim not in (1, 2) or not np.issubdtype(arr.dtype, np.floating):
            continue
        interp = pv.GetInterpolation()
        if interp in (UsdGeom.Tokens.vertex, UsdGeom.Tokens.varying) and len(arr) == n_points:
            point_data[name] = arr
        elif interp == UsdGeom.Tokens.uniform and len(arr) == n_tets:
            cell_data[name] = arr
    return point_data, cell_data
