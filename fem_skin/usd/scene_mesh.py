"""``[mesh] usd = FILE, prim = PATH``: a scene's mesh from USD. A ``UsdGeom.Mesh`` is a skin's rest
mesh (its triangles, the face of each for export, face subsets as regions: ``mesh_read``); a
``UsdGeom.TetMesh`` is flesh or muscle (``tetmesh_read``)."""
from __future__ import annotations

import numpy as np
from pxr import UsdGeom

from fem_skin.fem.mesh import MeshData
from fem_skin.usd.mesh_read import read_mesh
from fem_skin.usd.stage import UsdInputError, label, open_stage, typed_prim
from fem_skin.usd.tetmesh_read import read_tetmesh

KINDS = {"Mesh": UsdGeom.Mesh, "TetMesh": UsdGeom.TetMesh}


def read_scene_mesh(path, prim_path: str, rest=None) -> MeshData:
    stage = open_stage(path)
    prim, kind = typed_prim(stage, path, prim_path, KINDS)
    if kind == "TetMesh":
        return read_tetmesh(prim, path, rest)
    u = read_mesh(path, prim_path, rest=rest, read_frames=False)
    unused = np.setdiff1d(np.arange(len(u.rest)), u.triangles)
    if len(unused):
        raise UsdInputError(f"{label(path, prim_path)}: points {unused[:5].tolist()} belong to no face "
                            f"({len(unused)} unused points; a simulation mesh uses every point)")
    if u.region_names:
        tags, names = u.region_tags, u.region_names
    else:                                    # one region, as a generator's skin has
        tags, names = np.ones(len(u.triangles), np.int64), {"skin": 1}
    return MeshData(u.rest.copy(), u.triangles, tags.astype(np.int32), names=names, source=u.source,
                    polygons=u.polygons, usd=u.info.record())
