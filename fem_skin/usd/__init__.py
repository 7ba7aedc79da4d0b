"""USD (Pixar's Universal Scene Description, ``pxr`` from the usd-core wheel) in and out, apart
from the rest so that only scenes and commands that use USD import ``pxr``: ``keys`` (the scene
keys that name a USD prim, checked without pxr), ``stage`` (opening a file, its units and time
codes, prims, world transforms), ``mesh_read`` (an animated ``UsdGeom.Mesh``: triangles, face map,
rest pose, frames), ``tetmesh_read`` (a ``UsdGeom.TetMesh``: regions, groups, fibers), ``write``
(time-sampled prims, primvars and transforms) and ``validate`` (composition errors and
``pxr.UsdValidation``). The run-folder exporter is ``fem_skin.io.usd_export``."""
