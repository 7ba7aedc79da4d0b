"""Scene mesh sources: structured grids, the gmsh generators of ``meshes/``, the rest frame of a
kinematic surface generator (skin meshes), or a file."""
from __future__ import annotations

from fem_skin.mesh import MeshData, grid_box, grid_sheet, read_meshio

GMSH_SHAPES = ("box", "cylinder", "sphere", "bicep", "bipennate")


def _grid_box(n=(4, 4, 4), size=(1.0, 1.0, 1.0), origin=(0.0, 0.0, 0.0)):
    return grid_box(tuple(n), tuple(size), tuple(origin))


def _grid_sheet(n=(8, 8), size=(1.0, 1.0), origin=(0.0, 0.0)):
    return grid_sheet(tuple(n), tuple(size), tuple(origin))


GRIDS = {"grid_box": _grid_box, "grid_sheet": _grid_sheet}


def surface_generators() -> tuple[str, ...]:
    from fem_skin.sliding.sources import SURFACE_GENERATORS
    return tuple(SURFACE_GENERATORS)


def is_generator(name: str) -> bool:
    # Grids and gmsh shapes first: a tet scene never imports the skin modules.
    return name in GRIDS or name in GMSH_SHAPES or name in surface_generators()


def generator_names() -> list[str]:
    return sorted((*GRIDS, *GMSH_SHAPES, *surface_generators()))


def generate(name: str, params: dict, where: str, comm=None) -> MeshData:
    """The MeshData of a named generator; gmsh generators synchronise the ranks of ``comm``."""
    from fem_skin.scene import SceneError
    try:
        if name in GRIDS:
            return GRIDS[name](**params)
        if name in GMSH_SHAPES:
            from meshes import gmsh_shapes
            arr = gmsh_shapes.load(gmsh_shapes.generate(name, comm=comm, **params))
            return MeshData(arr.points, arr.tets, arr.cell_tags, arr.facets, arr.facet_tags,
                            dict(arr.names), source=f"generator {name}({params})")
        if name in surface_generators():
            from fem_skin.sliding.sources import rest_mesh
            return rest_mesh(name, params)
    except TypeError as e:
        raise SceneError(f"{where}: {e}") from None
    raise SceneError(f"{where}: unknown generator {name!r} (known: {', '.join(generator_names())})")


def mesh_from_scene(scene, comm=None) -> MeshData:
    m = scene.mesh
    if "file" in m:
        return read_meshio(scene.resolve(m["file"]))
    return generate(m["generator"], m.get("params", {}), f"{scene.path}: key 'mesh.params'", comm)
