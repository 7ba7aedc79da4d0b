"""Scene mesh sources: structured grids, the gmsh generators of ``meshes/``, or a file."""
from __future__ import annotations

from fem_skin.mesh import MeshData, grid_box, grid_sheet, read_meshio


def _gmsh(shape):
    def make(comm=None, **params) -> MeshData:
        from meshes import gmsh_shapes
        arr = gmsh_shapes.load(gmsh_shapes.generate(shape, comm=comm, **params))
        return MeshData(arr.points, arr.tets, arr.cell_tags, arr.facets, arr.facet_tags,
                        dict(arr.names), source=f"generator {shape}({params})")
    return make


def _grid_box(n=(4, 4, 4), size=(1.0, 1.0, 1.0), origin=(0.0, 0.0, 0.0)):
    return grid_box(tuple(n), tuple(size), tuple(origin))


def _grid_sheet(n=(8, 8), size=(1.0, 1.0), origin=(0.0, 0.0)):
    return grid_sheet(tuple(n), tuple(size), tuple(origin))


_GMSH = {s: _gmsh(s) for s in ("box", "cylinder", "sphere", "bicep", "bipennate")}
_COLLECTIVE = set(_GMSH.values())     # gmsh generators synchronise the simulation's ranks
GENERATORS = {"grid_box": _grid_box, "grid_sheet": _grid_sheet, **_GMSH}


def mesh_from_scene(scene, comm=None) -> MeshData:
    m = scene.mesh
    if "file" in m:
        return read_meshio(scene.resolve(m["file"]))
    make = GENERATORS[m["generator"]]
    try:
        if make in _COLLECTIVE:
            return make(comm=comm, **m.get("params", {}))
        return make(**m.get("params", {}))
    except TypeError as e:
        from fem_skin.scene import SceneError
        raise SceneError(f"{scene.path}: key 'mesh.params': {e}") from None
