"""Bone shapes for contact: closed capsule and box surfaces (numpy, no gmsh) and a muscle cylinder
with a capsule-shaped cavity (gmsh OCC) for bones inside the flesh.

A capsule is a surface of revolution about the x axis: a cylinder of ``length`` (between the
centres of its end caps) and ``radius``, closed by two hemispheres. Its triangles are oriented
with outward normals, every edge is shared by exactly two triangles, and the spacing is about
``h`` along and around the axis.
"""
from __future__ import annotations

import math
import os
import pathlib

import numpy as np

from fem_skin.trimesh.geometry import rotation_matrix


def _profile(length: float, radius: float, h: float) -> tuple[np.ndarray, np.ndarray]:
    """(x, r) of the rings from the −x pole to the +x pole, poles excluded."""
    half = 0.5 * length
    n_cap = max(2, math.ceil(0.5 * math.pi * radius / h))
    phi = np.linspace(0.0, 0.5 * math.pi, n_cap + 1)[1:]          # polar angle from the pole
    cap_x, cap_r = radius * np.cos(phi), radius * np.sin(phi)
    n_len = max(1, math.ceil(length / h))
    mid_x = np.linspace(-half, half, n_len + 1)[1:-1]
    x = np.concatenate([-half - cap_x, mid_x, (half + cap_x)[::-1]])
    r = np.concatenate([cap_r, np.full(len(mid_x), radius), cap_r[::-1]])
    return x, r


def capsule_surface(length: float = 1.0, radius: float = 0.1, h: float = 0.05,
                    center=(0.0, 0.0, 0.0), axis=(1.0, 0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    """(points (n, 3), triangles (m, 3)) of a closed capsule with outward normals, its axis along
    ``axis`` through ``center``."""
    if length < 0 or radius <= 0 or h <= 0:
        raise ValueError(f"capsule needs length >= 0, radius > 0, h > 0 (got {length}, {radius}, {h})")
    x, r = _profile(length, radius, h)
    n_around = max(6, math.ceil(2 * math.pi * radius / h))
    th = 2 * math.pi * np.arange(n_around) / n_around
    rings = np.stack([np.column_stack([np.full(n_around, xi), ri * np.cos(th), ri * np.sin(th)])
                      for xi, ri in zip(x, r)])
    half = 0.5 * length + radius
    pts = np.vstack([[[-half, 0.0, 0.0]], rings.reshape(-1, 3), [[half, 0.0, 0.0]]])
    n_rings = len(x)
    ring = lambda k: 1 + k * n_around + np.arange(n_around)          # noqa: E731
    nxt = lambda a: np.roll(a, -1)                                    # noqa: E731
    tris = []
    a = ring(0)
    tris.append(np.column_stack([np.zeros(n_around, int), nxt(a), a]))
    for k in range(n_rings - 1):
        a, b = ring(k), ring(k + 1)
        tris.append(np.column_stack([a, nxt(a), nxt(b)]))
        tris.append(np.column_stack([a, nxt(b), b]))
    a = ring(n_rings - 1)
    last = len(pts) - 1
    tris.append(np.column_stack([a, nxt(a), np.full(n_around, last)]))
    tris = np.vstack(tris).astype(np.int64)
    # Orient outward: the x-axis revolution above is outward for +x normals; check by volume.
    v = np.einsum("ij,ij->i", pts[tris[:, 0]], np.cross(pts[tris[:, 1]], pts[tris[:, 2]])).sum()
    if v < 0:
        tris = tris[:, [0, 2, 1]]
    axis = np.asarray(axis, float)
    R = _rotation_from_x(axis / np.linalg.norm(axis))
    return pts @ R.T + np.asarray(center, float), tris


def box_surface(size, center=(0.0, 0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    """(8 corners, 12 outward triangles) of an axis-aligned box: a rigid ground or wall. Two
    triangles a face are enough for IPC (point–triangle distances are exact on a plane)."""
    size = np.asarray(size, float)
    if size.shape != (3,) or np.any(size <= 0):
        raise ValueError(f"box needs three positive sizes (got {size.tolist()})")
    corners = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)], float)
    pts = (corners - 0.5) * size + np.asarray(center, float)
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    tris = np.array([t for a, b, c, d in quads for t in ((a, b, c), (a, c, d))], np.int64)
    return pts, tris


def _rotation_from_x(d: np.ndarray) -> np.ndarray:
    """A rotation taking the x axis to the unit vector d."""
    ex = np.array([1.0, 0.0, 0.0])
    c = float(ex @ d)
    k = np.cross(ex, d)
    s = np.linalg.norm(k)
    if s < 1e-14:
        return np.eye(3) if c > 0 else np.diag([-1.0, -1.0, 1.0])
    return rotation_matrix(k / s, math.atan2(s, c))


def cavity_cylinder(path, length: float = 1.0, radius: float = 0.25, cavity_length: float = 0.5,
                    cavity_radius: float = 0.1, h: float = 0.06) -> pathlib.Path:
    """A muscle cylinder along x (from x = 0 to ``length``) with a capsule-shaped cavity on its
    axis at the middle, written to ``path`` (.msh 4.1). Groups: volume ``muscle``; facets
    ``origin`` (x = 0), ``insertion`` (x = length), ``side`` and ``cavity``."""
    import gmsh

    path = pathlib.Path(path)
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.tmp.msh")
    gmsh.initialize()
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.option.setNumber("General.NumThreads", 1)
        gmsh.option.setNumber("Mesh.MshFileVersion", 4.1)
        gmsh.option.setNumber("Mesh.SaveAll", 0)
        occ = gmsh.model.occ
        outer = occ.addCylinder(0, 0, 0, length, 0, 0, radius)
        x0 = 0.5 * (length - cavity_length)
        core = occ.addCylinder(x0, 0, 0, cavity_length, 0, 0, cavity_radius)
        caps = [occ.addSphere(x0, 0, 0, cavity_radius), occ.addSphere(x0 + cavity_length, 0, 0, cavity_radius)]
        capsule, _ = occ.fuse([(3, core)], [(3, c) for c in caps])
        cut, _ = occ.cut([(3, outer)], capsule)
        occ.synchronize()
        vol = [t for d, t in cut if d == 3]
        tol = 1e-6 * length + 2e-7
        origin, insertion, side, cavity = [], [], [], []
        for _, tag in gmsh.model.getBoundary([(3, v) for v in vol], oriented=False):
            lo = np.array(gmsh.model.getBoundingBox(2, tag))
            if abs(lo[0]) < tol and abs(lo[3]) < tol:
                origin.append(tag)
            elif abs(lo[0] - length) < tol and abs(lo[3] - length) < tol:
                insertion.append(tag)
            elif max(abs(lo[1]), abs(lo[4])) > radius - tol:
                side.append(tag)
            else:
                cavity.append(tag)
        gmsh.model.addPhysicalGroup(3, vol, 1)
        gmsh.model.setPhysicalName(3, 1, "muscle")
        for i, (name, tags) in enumerate([("origin", origin), ("insertion", insertion),
                                          ("side", side), ("cavity", cavity)]):
            gmsh.model.addPhysicalGroup(2, tags, 11 + i)
            gmsh.model.setPhysicalName(2, 11 + i, name)
        gmsh.option.setNumber("Mesh.MeshSizeMax", h)
        gmsh.model.mesh.generate(3)
        gmsh.write(str(tmp))
        os.replace(tmp, path)
    finally:
        gmsh.finalize()
        if tmp.exists():
            tmp.unlink()
    return path
