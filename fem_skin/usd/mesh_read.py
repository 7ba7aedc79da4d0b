"""An animated ``UsdGeom.Mesh`` as a triangle surface: the kinematic surface a skin slides on, or a
skin's rest mesh.

* **Topology**: ``faceVertexCounts`` / ``faceVertexIndices`` (quads and n-gons triangulated once on
  the rest pose, ``fem_skin.trimesh.polygons``, with the face of every triangle kept for export),
  the same at every time code read (time-sampled topology that changes is refused, naming the
  time code); ``orientation = "leftHanded"`` faces are reversed.
* **Frames**: the ``points`` time samples at every integer time code ``frames = [first, last]``
  (default: the stage's start … end time codes, else the first … last sample); a time code with
  no sample is refused (USD would hold a neighbour's value: a frame nobody animated). Each frame
  is put in world space by the prim's and its ancestors' transforms at that time code, in metres.
* **Rest pose**: ``rest`` = a time code (its points and transform), or the name of a point
  primvar (Houdini's ``rest``, Maya's ``__Pref``: object space, put in world space by the
  transform at the first frame); default: the first frame itself.
* **Regions**: ``GeomSubset``s of element type ``face`` (one region each, tags 1, 2, … in the
  order USD lists them; a face in two of them is refused).

The per-frame checks (finite points, manifold edges, consistent orientation, no zero-area rest
face) are the kinematic surface's own (``fem_skin.trimesh.surface``), with each frame named
``file:</prim> at time code T``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pxr import Usd, UsdGeom

from fem_skin.trimesh.polygons import PolygonFaces, polygon_edge_check, triangulate
from fem_skin.usd import keys
from fem_skin.usd.stage import (StageInfo, UsdInputError, constant_arrays, label, open_stage, stage_info,
                                time_samples, to_world, typed_prim)

MESH = {"Mesh": UsdGeom.Mesh}


@dataclass
class UsdSurface:
    triangles: np.ndarray               # (nt, 3) int64
    polygons: PolygonFaces              # the original faces, and the face of each triangle
    rest: np.ndarray                    # (nv, 3) metres, world space
    frames: np.ndarray | None           # (nframes, nv, 3), or None when only the rest was read
    time_codes: list                    # the time code of each frame
    frame_labels: list                  # 'file:</prim> at time code T' per frame
    region_tags: np.ndarray             # (nt,) 1, 2, … per face subset; 0 outside every subset
    region_names: dict                  # subset name → tag
    info: StageInfo
    source: str                         # 'file:</prim>'


def read_mesh(path, prim_path: str, frames=None, rest=None, read_frames: bool = True) -> UsdSurface:
    """The Mesh at ``prim_path`` of ``path``: its frames ``[first, last]`` (or every frame it
    has; one frame, the default value, for a mesh that is not animated), rest pose ``rest``
    (time code, primvar name or None) and regions; raises UsdInputError naming the file, prim and
    time code of the first problem."""
    stage = open_stage(path)
    prim, _ = typed_prim(stage, path, prim_path, MESH)
    mesh = UsdGeom.Mesh(prim)
    src = label(path, prim_path)
    points_attr = mesh.GetPointsAttr()
    codes = _frame_codes(stage, points_attr, frames, path, prim_path, read_frames)
    times = [Usd.TimeCode(t) for t in codes] if codes else [Usd.TimeCode.Default()]
    rest_time = times[0]
    if isinstance(rest, (int, float)):
        rest_time = Usd.TimeCode(float(rest))
        samples = time_samples(points_attr)
        if samples and float(rest) not in samples:
            raise UsdInputError(f"{label(path, prim_path, rest)}: no time sample of points for "
                                f"the rest pose (rest = {rest!r})")
    topo_codes = [t.GetValue() for t in [*times, rest_time] if not t.IsDefault()]
    counts, indices = _topology(mesh, topo_codes, path, prim_path)
    info = stage_info(stage, path, prim_path, codes[0] if codes else 1.0)
    info.time_codes = [codes[0], codes[-1]] if codes else None
    info.rest = rest
    mpu = info.meters_per_unit
    first = _points(points_attr, times[0], path, prim_path)
    if isinstance(rest, str):
        X0 = to_world(prim, _rest_primvar(mesh, rest, len(first), path, prim_path), times[0], mpu)
    else:
        X0 = to_world(prim, _points(points_attr, rest_time, path, prim_path), rest_time, mpu)
    left = mesh.GetOrientationAttr().Get() == UsdGeom.Tokens.leftHanded
    tris, polys = triangulate(counts, indices, X0, left, src)
    polygon_edge_check(polys, src)
    out_frames = None
    if read_frames:
        out_frames = np.empty((len(times), len(X0), 3))
        for k, t in enumerate(times):
            P = first if k == 0 else _points(points_attr, t, path, prim_path)
            if len(P) != len(X0):
                raise UsdInputError(f"{label(path, prim_path, t)}: topology change: {len(P)} points, "
                                    f"the rest pose has {len(X0)}")
            out_frames[k] = to_world(prim, P, t, mpu)
        if not isinstance(rest, (int, float, str)):
            X0 = out_frames[0]                 # the rest is the first frame: the same array
    tags, names = face_regions(mesh, len(counts), path, prim_path)
    return UsdSurface(tris, polys, X0, out_frames, codes, [label(path, prim_path, t) for t in times],
                      tags[polys.triangle_face], names, info, src)


def _frame_codes(stage, points_attr, frames, path, prim_path, check: bool = True) -> list[float]:
    """Every integer time code of ``frames`` (or of the stage's range, or of the samples), each
    with a time sample of points (``check``; a rest mesh needs only the first); [] for a mesh
    that is not animated and names no frames."""
    samples = time_samples(points_attr)
    if frames is not None:
        first, last = float(frames[0]), float(frames[-1])
    elif stage.HasAuthoredTimeCodeRange() and samples:
        first, last = float(stage.GetStartTimeCode()), float(stage.GetEndTimeCode())
    elif samples:
        first, last = samples[0], samples[-1]
    else:
        return []
    codes = keys.time_codes(first, last)
    have = set(samples)
    missing = [t for t in (codes if check else codes[:1]) if t not in have]
    if missing:
        near = (f"samples from {samples[0]:g} to {samples[-1]:g}, {len(samples)} in all"
                if samples else "points have no time samples")
        raise UsdInputError(f"{label(path, prim_path, missing[0])}: no time sample of points "
                            f"({near}; frames {first:g} … {last:g} need one at every time code)")
    return codes


def _topology(mesh, codes, path, prim_path) -> tuple[np.ndarray, np.ndarray]:
    counts, indices = constant_arrays((mesh.GetFaceVertexCountsAttr(), mesh.GetFaceVertexIndicesAttr()),
                                      codes, path, prim_path)
    if len(counts) == 0:
        raise UsdInputError(f"{label(path, prim_path)}: the mesh has no faces")
    return counts, indices


def _points(attr, t, path, prim_path) -> np.ndarray:
    v = attr.Get(t)
    if v is None:
        raise UsdInputError(f"{label(path, prim_path, t)}: no points")
    return np.asarray(v, np.float64).reshape(-1, 3)


def _rest_primvar(mesh, name: str, n_points: int, path, prim_path) -> np.ndarray:
    pv = UsdGeom.PrimvarsAPI(mesh.GetPrim()).GetPrimvar(name)
    if not pv.IsDefined():
        have = sorted(p.GetPrimvarName() for p in UsdGeom.PrimvarsAPI(mesh.GetPrim()).GetPrimvars())
        raise UsdInputError(f"{label(path, prim_path)}: no primvar {name!r} for the rest pose "
                            f"(primvars: {', '.join(have) or 'none'})")
    vals = pv.ComputeFlattened()
    arr = np.asarray(vals if vals is not None else [], np.float64)
    if pv.GetInterpolation() not in (UsdGeom.Tokens.vertex, UsdGeom.Tokens.varying) or arr.shape != (n_points, 3):
        raise UsdInputError(f"{label(path, prim_path)}: primvar {name!r} is not a rest pose: "
                            f"{pv.GetInterpolation()} values of shape {arr.shape}, expected one "
                            f"point per vertex ({n_points}, 3)")
    return arr


def face_regions(geom, n_elements: int, path, prim_path, element_type=UsdGeom.Tokens.face):
    """(tag per element, name → tag) of the GeomSubsets of ``element_type``; an element in two
    subsets, or an index outside 0..n−1, is refused."""
    tags = np.zeros(n_elements, np.int64)
    names = {}
    for s in UsdGeom.Subset.GetAllGeomSubsets(UsdGeom.Imageable(geom.GetPrim())):
        if s.GetElementTypeAttr().Get() != element_type:
            continue
        idx = subset_indices(s, n_elements, element_type, path, prim_path)
        name = s.GetPrim().GetName()
        taken = idx[tags[idx] > 0]
        if len(taken):
            other = next(k for k, v in names.items() if v == tags[taken[0]])
            raise UsdInputError(f"{label(path, prim_path)}: {element_type} {taken[0]} is in GeomSubsets "
                                f"{other!r} and {name!r} (a region holds each element once)")
        names[name] = len(names) + 1
        tags[idx] = names[name]
    return tags, names


def subset_indices(subset, n: int, element_type, path, prim_path) -> np.ndarray:
    idx = np.asarray(subset.GetIndicesAttr().Get(Usd.TimeCode.Default()) or [], np.int64)
    bad = idx[(idx < 0) | (idx >= n)]
    if len(bad):
        raise UsdInputError(f"{label(path, prim_path)}: GeomSubset {subset.GetPrim().GetName()!r} names "
                            f"{element_type} {bad[0]}, outside 0..{n - 1}")
    return np.unique(idx)
