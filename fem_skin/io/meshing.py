"""Scene mesh sources: structured grids, the gmsh generators of ``meshes/``, the rest frame of a
kinematic surface generator (skin meshes), a file, or a USD Mesh or TetMesh (``fem_skin.usd``,
imported only for such a scene). Every mesh is checked (``check_mesh``)
before it is distributed, and every failure is a SceneError naming the scene key."""
from __future__ import annotations

import math

from fem_skin.config.memory import BYTES_PER_TET, BYTES_PER_TRIANGLE, check_fits
from fem_skin.fem.mesh import MeshData, MeshError, check_mesh, grid_box, grid_sheet, read_meshio
from fem_skin.config.schema import SceneError
from meshes import gmsh_shapes

# Cells per grid, at most: a typo such as n = [1000, 1000, 1000] would exhaust memory.
MAX_GRID_CELLS = 50_000_000


def _counts(n, dim: int) -> tuple:
    if (not isinstance(n, (list, tuple)) or len(n) != dim
            or any(isinstance(k, bool) or not isinstance(k, int) or k < 1 for k in n)):
        raise ValueError(f"parameter 'n' must be a list of {dim} positive integers, got {n!r}")
    cells = math.prod(n) * (6 if dim == 3 else 2)
    if cells > MAX_GRID_CELLS:
        raise ValueError(f"parameter 'n' = {list(n)} makes more than {MAX_GRID_CELLS} cells")
    check_fits(cells * (BYTES_PER_TET if dim == 3 else BYTES_PER_TRIANGLE),
               f"parameter 'n' = {list(n)} ({cells:,} cells)")
    return tuple(n)


def _reals(v, dim: int, name: str, positive: bool) -> tuple:
    if (not isinstance(v, (list, tuple)) or len(v) != dim
            or any(isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x)
                   or (positive and x <= 0) for x in v)):
        what = "positive numbers" if positive else "finite numbers"
        raise ValueError(f"parameter {name!r} must be a list of {dim} {what}, got {v!r}")
    return tuple(float(x) for x in v)


def _grid_box(n=(4, 4, 4), size=(1.0, 1.0, 1.0), origin=(0.0, 0.0, 0.0)):
    return grid_box(_counts(n, 3), _reals(size, 3, "size", True), _reals(origin, 3, "origin", False))


def _grid_sheet(n=(8, 8), size=(1.0, 1.0), origin=(0.0, 0.0)):
    return grid_sheet(_counts(n, 2), _reals(size, 2, "size", True), _reals(origin, 2, "origin", False))


GRIDS = {"grid_box": _grid_box, "grid_sheet": _grid_sheet}


def surface_generators() -> tuple[str, ...]:
    from fem_skin.sliding.sources import SURFACE_GENERATORS
    return tuple(SURFACE_GENERATORS)


def is_generator(name: str) -> bool:
    # Grids and gmsh shapes first: a tet scene never imports the skin modules.
    return name in GRIDS or name in gmsh_shapes.BUILDERS or name in surface_generators()


def generator_names() -> list[str]:
    return sorted((*GRIDS, *gmsh_shapes.BUILDERS, *surface_generators()))


def generate(name: str, params: dict, where: str, comm=None) -> MeshData:
    """The MeshData of a named generator; gmsh generators synchronise the ranks of ``comm``.
    Parameters are validated before any meshing (gmsh aborts the process on some)."""
    try:
        if name in GRIDS:
            return GRIDS[name](**params)
        if name in gmsh_shapes.BUILDERS:
            arr = gmsh_shapes.load(gmsh_shapes.generate(name, comm=comm, **params))
            return MeshData(arr.points, arr.tets, arr.cell_tags, arr.facets, arr.facet_tags,
                            dict(arr.names), source=f"generator {name}({params})",
                            reoriented=arr.reoriented)
        if name in surface_generators():
            from fem_skin.sliding.sources import rest_mesh
            return rest_mesh(name, params)
    except (TypeError, ValueError, RuntimeError) as e:
        raise SceneError(f"{where}: {e}") from None
    raise SceneError(f"{where}: unknown generator {name!r} (known: {', '.join(generator_names())})")


def mesh_from_scene(scene, comm=None) -> MeshData:
    m = scene.mesh
    try:
        if "file" in m:
            where = f"{scene.path}: key 'mesh.file'"
            data = read_meshio(scene.resolve(m["file"]))
        elif "usd" in m:
            where = f"{scene.path}: key 'mesh.usd'"
            data = _usd_mesh(scene.resolve(m["usd"]), m["prim"], m.get("rest"), where)
        else:
            where = f"{scene.path}: key 'mesh.params'"
            data = generate(m["generator"], m.get("params", {}), where, comm)
        check_mesh(data.points, data.cells, data.source)
    except MeshError as e:
        raise SceneError(f"{where}: {e}") from None
    return data


def _usd_mesh(path, prim: str, rest, where: str) -> MeshData:
    from fem_skin.trimesh.topology import SurfaceError
    from fem_skin.usd.scene_mesh import read_scene_mesh
    from fem_skin.usd.stage import UsdInputError
    try:
        return read_scene_mesh(path, prim, rest)
    except (UsdInputError, SurfaceError) as e:
        raise SceneError(f"{where}: {e}") from None
