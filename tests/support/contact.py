"""Penetration judged without ipctk, for the contact tests: winding numbers of the posed bone
surfaces with exact point-triangle distances (any bone), and the exact distance to an
axis-aligned box (box bones)."""
from __future__ import annotations

import numpy as np


def deformed(sim) -> np.ndarray:
    return sim.mesh.X + sim.problem.u_blocks


def independent_gap(sim) -> tuple[int, float]:
    """(mesh vertices inside a bone, their least distance to a bone surface): winding numbers of
    the posed bone surfaces and exact point-triangle distances."""
    from fem_skin.contact.bones import winding_number
    from fem_skin.trimesh.closest_point import closest_point
    c = sim.effects["contact"]
    x = deformed(sim)
    inside, gap = 0, np.inf
    for b in c.bones:
        xb = b.vertices(c.t)
        inside += int(np.sum(winding_number(x, xb, b.faces) > 0.5))
        gap = min(gap, float(closest_point(xb, b.faces, x).distance.min()))
    return inside, gap


def box_gap(x: np.ndarray, corners: np.ndarray) -> tuple[int, float]:
    """(points of x inside the axis-aligned box spanned by ``corners``, the least distance of the
    others to it): exact, from the box's bounds alone."""
    lo, hi = corners.min(axis=0), corners.max(axis=0)
    inside = int(np.sum(np.all((x > lo) & (x < hi), axis=1)))
    outside = np.maximum(np.maximum(lo - x, x - hi), 0.0)
    return inside, float(np.linalg.norm(outside, axis=1).min())
