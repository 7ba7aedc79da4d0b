"""Where a kinematic surface comes from: a procedural generator (``meshes/procedural.py``), a
folder of numbered meshes, or an XDMF time series; and the skin rest mesh a generator gives."""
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


def generate_surface(name: str, params: dict):
    """The AnimatedSurface of a generator (cached: the skin mesh and the effect share it)."""
    key = (name, repr(sorted(params.items())))
    if key not in _CACHE:
        if name == "rigid_sheet":
            make = _rigid_sheet
        else:
            from meshes import procedural
            make = getattr(procedural, name)
        _CACHE.clear()
        _CACHE[key] = make(**params)
    return _CACHE[key]


def rest_mesh(name: str, params: dict) -> MeshData:
    """[mesh] generator: the skin rest mesh = frame 0 of a kinematic surface generator."""
    s = generate_surface(name, params)
    labels = np.zeros(len(s.faces), np.int64) if s.labels is None else s.labels
    return MeshData(s.frames[0].copy(), s.faces.copy(), (labels + 1).astype(np.int32),
                    names=REGION_NAMES.get(name, {"skin": 1}), source=f"generator {name}({params})")


@dataclass
class LoadedSurface:
    surface: KinematicSurface
    labels: np.ndarray | None      # body segment per face (generators that label them)
    source: str


def surface_config(scene, cfg: dict) -> dict:
    """[effects.skin] surface, or the [mesh] generator (skin rest = kinematic rest)."""
    if "surface" in cfg:
        return cfg["surface"]
    return {"generator": scene.mesh["generator"], "params": scene.mesh.get("params", {})}


def check_surface_config(scene, cfg: dict, file: str, where: str) -> None:
    if "surface" not in cfg:
        if scene.mesh.get("generator") not in SURFACE_GENERATORS:
            raise SceneError(f"{file}: key '{where}' is required unless [mesh] uses a surface "
                             f"generator ({', '.join(SURFACE_GENERATORS)})")
        return
    s = cfg["surface"]
    keys = [k for k in ("generator", "folder", "xdmf") if k in s]
    if len(keys) != 1:
        raise SceneError(f"{file}: key '{where}' needs exactly one of 'generator', 'folder', 'xdmf'")
    unknown = set(s) - {"generator", "params", "folder", "xdmf"}
    if unknown:
        raise SceneError(f"{file}: unknown key '{where}.{sorted(unknown)[0]}' "
                         f"(known keys: folder, generator, params, xdmf)")
    if "generator" in s and s["generator"] not in SURFACE_GENERATORS:
        raise SceneError(f"{file}: key '{where}.generator': unknown surface generator "
                         f"{s['generator']!r} (known: {', '.join(SURFACE_GENERATORS)})")
    if "params" in s and not isinstance(s["params"], dict):
        raise SceneError(f"{file}: key '{where}.params' must be a table")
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
        p = scene.resolve(cfg["xdmf"])
        return LoadedSurface(KinematicSurface.from_xdmf(p), None, str(p))
    except SurfaceError as e:
        raise SceneError(f"{scene.path}: key '{where}': {e}") from None
    except TypeError as e:
        raise SceneError(f"{scene.path}: key '{where}.params': {e}") from None
