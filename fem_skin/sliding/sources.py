"""Where a kinematic surface comes from: a procedural generator (``meshes/procedural.py``), a
folder of numbered meshes, an XDMF time series or an animated USD mesh (``fem_skin.usd``, imported
only when a scene names one); and the skin rest mesh a generator gives."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fem_skin.fem.mesh import MeshData
from fem_skin.config.schema import SceneError
from fem_skin.trimesh.surface import KinematicSurface
from fem_skin.trimesh.topology import SurfaceError

SURFACE_GENERATORS = ("raccoon_limb", "lbs_limb", "folded_sheet", "bent_tube", "rigid_sheet")
# Cell-tag names of the rest meshes (generator face label + 1).
REGION_NAMES = {"raccoon_limb": {"torso": 1, "leg": 2}, "lbs_limb": {"thigh": 1, "shin": 2, "foot": 3}}
_CACHE: dict = {}


def _rigid_sheet(n=(8, 8), size=(1.0, 1.0), nframes=10, axis=(0.0, 1.0, 0.0), angle_per_frame=0.3,
                 velocity=(0.0, 0.0, 0.0), center=None):
    """A flat sheet z = 0 moved rigidly (the no-slide drift oracle of skin-sliding reference §11)."""
    from fem_skin.fem.mesh import grid_sheet
    from meshes.procedural import rigid_motion
    g = grid_sheet(tuple(n), tuple(size))
    return rigid_motion(g.cells, g.points, nframes, tuple(axis), angle_per_frame, tuple(velocity),
                        center)


# Integer parameters of the generators and their least values; a count of 0 leaves a surface
# with no frames or no faces (nframes = 0 was an IndexError traceback).
_COUNTS = {"n": 1, "n_triangles": 1, "nframes": 1, "n_around": 3, "n_along": 1, "kicks": 1}
_VECTORS = ("axis", "velocity", "center")     # 3-vectors (center's default is None)


def _generator_function(name: str):
    if name == "rigid_sheet":
        return _rigid_sheet
    from meshes import procedural
    return getattr(procedural, name)


def _size(name: str, v: dict) -> tuple[float, float, float]:
    """(triangles, vertices, frames) a generator makes with the parameters ``v`` (defaults in)."""
    frames = len(v["angles"]) if v.get("angles") is not None else v.get("nframes", 1)
    if "n_triangles" in v:                     # raccoon_limb, lbs_limb
        tris = v["n_triangles"]
    elif name == "folded_sheet":
        tris = 4 * v["n"] ** 2
    elif name == "bent_tube":
        tris = 2 * v["n_around"] * v["n_along"]
    else:                                      # grids of n = [nx, ny] cells (rigid_sheet)
        tris = 2 * v["n"][0] * v["n"][1]
    return tris, tris / 2 + 2, frames


def check_generator_params(name: str, params: dict) -> None:
    """A surface generator's parameters, before it runs: known names, counts that are integers
    >= their least value, finite numbers and lists of them, and a surface (its triangles and every
    kinematic frame) that fits in memory. ValueError naming the parameter (the caller names the
    scene key, as for the gmsh shapes)."""
    import inspect

    from fem_skin.config.memory import BYTES_PER_FRAME_VERTEX, BYTES_PER_TRIANGLE, check_fits
    from fem_skin.config.schema import finite, shown

    def number(x):
        return isinstance(x, (int, float)) and not isinstance(x, bool) and finite(x)

    def count(x, least):
        return isinstance(x, int) and not isinstance(x, bool) and x >= least

    sig = inspect.signature(_generator_function(name))
    unknown = sorted(set(params) - set(sig.parameters))
    if unknown:
        raise ValueError(f"{name}: unknown parameter {unknown[0]!r} (known: "
                         f"{', '.join(sig.parameters)})")
    for k, v in params.items():
        if k == "n" and name == "rigid_sheet":
            ok, need = isinstance(v, list) and len(v) == 2 and all(count(x, 1) for x in v), \
                "a list of 2 integers >= 1"
        elif k in _COUNTS:
            ok, need = count(v, _COUNTS[k]), f"an integer >= {_COUNTS[k]}"
        elif k in _VECTORS or isinstance(sig.parameters[k].default, (tuple, list)):
            size = len(sig.parameters[k].default) if k not in _VECTORS else 3
            ok, need = isinstance(v, list) and len(v) == size and all(map(number, v)), \
                f"a list of {size} finite numbers"
        elif k == "angles":
            ok, need = isinstance(v, list) and len(v) >= 1 and all(map(number, v)), \
                "a non-empty list of finite numbers (one angle per frame)"
        else:
            ok, need = number(v), "a finite number"
        if not ok:
            raise ValueError(f"{name}: parameter {k!r} must be {need}, got {shown(v)}")
    values = {k: q.default for k, q in sig.parameters.items()} | dict(params)
    tris, verts, frames = _size(name, values)
    check_fits(tris * BYTES_PER_TRIANGLE + verts * frames * BYTES_PER_FRAME_VERTEX,
               f"{name}: {tris:.3g} triangles with {frames} kinematic frames")


def generate_surface(name: str, params: dict):
    """The AnimatedSurface of a generator (cached: the skin mesh and the effect share it)."""
    key = (name, repr(sorted(params.items())))
    if key not in _CACHE:
        make = _generator_function(name)
        _CACHE.clear()
        _CACHE[key] = make(**params)
    return _CACHE[key]


def rest_mesh(name: str, params: dict) -> MeshData:
    """[mesh] generator: the skin rest mesh = frame 0 of a kinematic surface generator
    (parameters checked first: ValueError)."""
    check_generator_params(name, params)
    s = generate_surface(name, params)
    labels = np.zeros(len(s.faces), np.int64) if s.labels is None else s.labels
    return MeshData(s.frames[0].copy(), s.faces.copy(), (labels + 1).astype(np.int32),
                    names=REGION_NAMES.get(name, {"skin": 1}), source=f"generator {name}({params})")


@dataclass
class LoadedSurface:
    surface: KinematicSurface
    labels: np.ndarray | None      # body segment per face (generators and USD face subsets)
    source: str
    usd: dict | None = None        # a USD source's stage record (fem_skin.usd.stage.StageInfo)


SOURCES = ("generator", "folder", "xdmf", "usd")
KEYS = {"generator": ("generator", "params"), "folder": ("folder",), "xdmf": ("xdmf",),
        "usd": ("usd", "prim", "frames", "rest")}


def surface_config(scene, cfg: dict) -> dict:
    """[effects.skin] surface, or the [mesh] generator or USD mesh (skin rest = kinematic rest)."""
    if "surface" in cfg:
        return cfg["surface"]
    if "usd" in scene.mesh:
        return {k: scene.mesh[k] for k in ("usd", "prim", "rest") if k in scene.mesh}
    return {"generator": scene.mesh["generator"], "params": scene.mesh.get("params", {})}


def check_surface_config(scene, cfg: dict, file: str, where: str) -> None:
    if "surface" not in cfg:
        if scene.mesh.get("generator") not in SURFACE_GENERATORS and "usd" not in scene.mesh:
            raise SceneError(f"{file}: key '{where}' is required unless [mesh] uses a surface "
                             f"generator ({', '.join(SURFACE_GENERATORS)}) or a USD mesh")
        return
    s = cfg["surface"]
    keys = [k for k in SOURCES if k in s]
    if len(keys) != 1:
        raise SceneError(f"{file}: key '{where}' needs exactly one of 'generator', 'folder', 'xdmf', 'usd'")
    unknown = set(s) - set(KEYS[keys[0]])
    if unknown:
        raise SceneError(f"{file}: unknown key '{where}.{sorted(unknown)[0]}' for a {keys[0]} surface "
                         f"(known keys: {', '.join(KEYS[keys[0]])})")
    if "usd" in s:
        from fem_skin.usd.keys import check_usd_keys
        check_usd_keys(s, where, file, scene.resolve)
    if "generator" in s and s["generator"] not in SURFACE_GENERATORS:
        raise SceneError(f"{file}: key '{where}.generator': unknown surface generator "
                         f"{s['generator']!r} (known: {', '.join(SURFACE_GENERATORS)})")
    if "params" in s and not isinstance(s["params"], dict):
        raise SceneError(f"{file}: key '{where}.params' must be a table")
    if "generator" in s:
        try:
            check_generator_params(s["generator"], s.get("params", {}))
        except ValueError as e:
            raise SceneError(f"{file}: key '{where}.params': {e}") from None
    for k in ("folder", "xdmf"):
        if k in s and not scene.resolve(s[k]).exists():
            raise SceneError(f"{file}: key '{where}.{k}': {scene.resolve(s[k])} does not exist")


def load_surface(cfg: dict, scene, where: str) -> LoadedSurface:
    """The kinematic surface a scene names."""
    try:
        if "generator" in cfg:
            s = generate_surface(cfg["generator"], dict(cfg.get("params", {})))
            src = f"generator {cfg['generator']}"
            return LoadedSurface(KinematicSurface.from_arrays(s.faces, s.frames, src), s.labels, src)
        if "folder" in cfg:
            p = scene.resolve(cfg["folder"])
            return LoadedSurface(KinematicSurface.from_folder(p), None, str(p))
        if "usd" in cfg:
            return _usd_surface(cfg, scene)
        p = scene.resolve(cfg["xdmf"])
        return LoadedSurface(KinematicSurface.from_xdmf(p), None, str(p))
    except SurfaceError as e:
        raise SceneError(f"{scene.path}: key '{where}': {e}") from None
    except TypeError as e:
        raise SceneError(f"{scene.path}: key '{where}.params': {e}") from None


def _usd_surface(cfg: dict, scene) -> LoadedSurface:
    """An animated UsdGeom.Mesh (fem_skin.usd.mesh_read says what is read and refused)."""
    from fem_skin.usd.mesh_read import read_mesh
    from fem_skin.usd.stage import UsdInputError
    try:
        u = read_mesh(scene.resolve(cfg["usd"]), cfg["prim"], cfg.get("frames"), cfg.get("rest"))
    except UsdInputError as e:
        raise SurfaceError(str(e)) from None
    rest = u.rest if "rest" in cfg else None
    surface = KinematicSurface.from_arrays(u.triangles, u.frames, u.source, rest=rest,
                                           frame_labels=u.frame_labels)
    # body segments for wrong-segment counts: only when the face subsets cover every face
    labels = u.region_tags - 1 if u.region_names and np.all(u.region_tags > 0) else None
    return LoadedSurface(surface, labels, u.source, u.info.record())
