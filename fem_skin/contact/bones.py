"""Rigid bones: closed (or open, for kinematic obstacles) triangle surfaces moved by a rigid
transform of time.

The pose at time t maps a rest point X to R(θ(t)) (X − c) + c + d(t): a rotation by θ about a
joint axis through the centre c, then a translation d. θ and d are either expressions of t (through
fem_skin.config.fields, the safe expression compiler) or keyframes {t, angle, translation},
interpolated linearly and held outside their span.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fem_skin.config import fields
from fem_skin.config.schema import SceneError
from fem_skin.trimesh.geometry import rotation_matrix


@dataclass
class Motion:
    where: str                       # "scene.toml: effects.contact.bones[0]" for errors
    axis: np.ndarray                 # joint axis (unit)
    center: np.ndarray               # a point on the joint axis
    angle: object = 0.0              # expression of t (radians) or number
    translation: list | None = None  # three expressions of t
    keyframes: list | None = None    # [{t, angle, translation}], sorted by t

    def parameters(self, t: float) -> tuple[float, np.ndarray]:
        """(θ, d) at time t."""
        if self.keyframes:
            ts = np.array([k["t"] for k in self.keyframes])
            th = np.interp(t, ts, [k.get("angle", 0.0) for k in self.keyframes])
            d = np.array([np.interp(t, ts, [k.get("translation", [0.0] * 3)[i] for k in self.keyframes])
                          for i in range(3)])
            return float(th), d
        th = fields.of_time(self.angle, self.where + ".angle", t)
        d = np.zeros(3)
        if self.translation is not None:
            d = np.array([fields.of_time(e, self.where + ".translation", t) for e in self.translation])
        return th, d

    def transform(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(R, b) with x = R X + b."""
        th, d = self.parameters(t)
        R = rotation_matrix(self.axis, th)
        return R, self.center - R @ self.center + d


class Bone:
    """A rigid surface: rest vertices and triangles, and its motion. ``vertices(t)`` is the posed
    surface."""

    def __init__(self, name: str, rest: np.ndarray, faces: np.ndarray, motion: Motion):
        self.name, self.motion = name, motion
        self.rest, self.faces = np.asarray(rest, float), np.asarray(faces, np.int64)

    def vertices(self, t: float) -> np.ndarray:
        R, b = self.motion.transform(t)
        return self.rest @ R.T + b



def bone_from_config(cfg: dict, where: str, scene) -> Bone:
    """A Bone of one ``[[effects.contact.bones]]`` table (checked by the effect's schema)."""
    if "file" in cfg:
        points, faces = read_surface(scene.resolve(cfg["file"]), where + ".file")
        points = points * cfg.get("scale", 1.0)
    elif "box" in cfg:
        from meshes.bones import box_surface
        points, faces = box_surface(cfg["box"]["size"], cfg["box"].get("center", [0.0, 0.0, 0.0]))
    else:
        from meshes.bones import capsule_surface
        c = cfg["capsule"]
        points, faces = capsule_surface(c["length"], c["radius"], c.get("h", c["radius"] / 2),
                                        c.get("center", [0.0, 0.0, 0.0]), c.get("axis", [1.0, 0.0, 0.0]))
    m = cfg.get("motion", {})
    axis = np.asarray(m.get("axis", [0.0, 0.0, 1.0]), float)
    motion = Motion(where + ".motion", axis / np.linalg.norm(axis),
                    np.asarray(m.get("center", [0.0, 0.0, 0.0]), float), m.get("angle", 0.0),
                    m.get("translation"), sorted(m.get("keyframes", []), key=lambda k: k["t"]) or None)
    return Bone(cfg.get("name", where.rsplit(".", 1)[-1]), points, faces, motion)


def read_surface(path, where: str) -> tuple[np.ndarray, np.ndarray]:
    """Triangles of a meshio-readable surface file."""
    import meshio
    try:
        mm = meshio.read(path)
    except Exception as e:              # meshio raises many types for unreadable files
        raise SceneError(f"{where}: cannot read {path}: {e}") from None
    if "triangle" not in mm.cells_dict:
        raise SceneError(f"{where}: {path} has no triangles")
    faces = mm.cells_dict["triangle"].astype(np.int64)
    used = np.unique(faces)
    remap = np.full(len(mm.points), -1, np.int64)
    remap[used] = np.arange(len(used))
    pts = np.asarray(mm.points, float)[used]
    if pts.shape[1] == 2:
        pts = np.column_stack([pts, np.zeros(len(pts))])
    return pts, remap[faces]


def winding_number(points: np.ndarray, verts: np.ndarray, faces: np.ndarray,
                   chunk: int = 2048) -> np.ndarray:
    """Generalised winding number of a closed, outward-oriented surface at each point (1 inside,
    0 outside): Σ solid angles / 4π (Van Oosterom–Strackee), independent of any distance query."""
    points = np.asarray(points, float)
    out = np.empty(len(points))
    A, B, C = (verts[faces[:, k]] for k in range(3))
    for s in range(0, len(points), chunk):
        p = points[s:s + chunk, None, :]
        a, b, c = A[None] - p, B[None] - p, C[None] - p
        la, lb, lc = (np.linalg.norm(v, axis=2) for v in (a, b, c))
        det = np.einsum("pij,pij->pi", a, np.cross(b, c))
        den = (la * lb * lc + np.einsum("pij,pij->pi", a, b) * lc
               + np.einsum("pij,pij->pi", b, c) * la + np.einsum("pij,pij->pi", c, a) * lb)
        out[s:s + chunk] = np.arctan2(det, den).sum(axis=1) / (2 * np.pi)
    return out
