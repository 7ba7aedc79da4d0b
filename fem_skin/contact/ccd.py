"""Continuous collision detection: the Newton line-search filter (flesh and moving bones together)
and the start-state intersection check (contact.md §4, §7, §10).

CCD assumes an intersection-free start (it can hang or return 0 from a crossing state), so a run
checks ``has_intersections`` once at set-up and either refuses or excludes the crossing pairs.
"""
from __future__ import annotations

import math
import time

import ipctk
import numpy as np

from fem_skin.contact.bones import winding_number
from fem_skin.contact.barrier import ContactTerm


class CCDFilter:
    """``(u, du) -> α``: the largest collision-free fraction of the Newton step du, along which
    the bones move by their remaining step ΔX when the solve is moving them (``motion``, a
    BoneMotion: the combined straight-line trajectory from the last intersection-free iterate).
    TightInclusion with an absolute tolerance well below d̂ (contact.md §4). A CCD that fails
    (ipctk raises) admits no step: the solve then ends with DIVERGED_FILTER, never a traceback."""

    def __init__(self, term: ContactTerm, tolerance: float, motion=None, max_iterations: int = 10 ** 6):
        self.term, self.motion = term, motion
        self.narrow = ipctk.TightInclusionCCD(tolerance, max_iterations)
        self.min_step = 1.0
        self.time = 0.0
        self.calls = 0
        self.error = None

    def __call__(self, u_flat: np.ndarray, du_flat: np.ndarray) -> float:
        t0 = time.perf_counter()
        n = self.term.mesh.num_dofs
        u = np.zeros((n, 3))
        du = np.zeros((n, 3))
        k = len(u_flat) // 3
        u[:k], du[:k] = np.reshape(u_flat, (-1, 3)), np.reshape(du_flat, (-1, 3))
        m = self.motion
        s = self.term.surface
        bones0 = m.X if m is not None else self.term.x_bones
        bones1 = bones0 + m.dX if m is not None and m.stepping else bones0
        flesh0 = s.positions(u)              # the whole surface on every rank: the same α
        X0 = np.vstack([flesh0, bones0])
        X1 = np.vstack([flesh0 + s.values(du), bones1])
        try:
            alpha = float(ipctk.compute_collision_free_stepsize(self.term.cm, X0, X1, 0.0,
                                                                narrow_phase_ccd=self.narrow))
        except (RuntimeError, MemoryError, ValueError) as e:      # ipctk's own failures
            self.error = f"{type(e).__name__}: {e}"
            alpha = 0.0
        self.calls += 1
        self.min_step = min(self.min_step, alpha)
        self.time += time.perf_counter() - t0
        return alpha


def crossing_pairs(term: ContactTerm, X: np.ndarray) -> list[tuple[int, int]]:
    """(edge, face) index pairs of the collision mesh that intersect and may collide."""
    bp = ipctk.LBVH()
    bp.build(X, term.edges, term.faces, 0.0)
    out = []
    E, F = term.edges, term.faces
    for c in bp.detect_edge_face_candidates():
        e, f = E[c.edge_id], F[c.face_id]
        if set(e) & set(f) or not any(term.allowed(a, b) for a in e for b in f):
            continue
        if ipctk.is_edge_intersecting_triangle(X[e[0]], X[e[1]], X[f[0]], X[f[1]], X[f[2]]):
            out.append((int(c.edge_id), int(c.face_id)))
    return out


def describe_pairs(term: ContactTerm, pairs, bone_names: list[str], n: int = 5) -> str:
    """'edge (v 12, v 40) × triangle of bone humerus …' with input vertex ids for the flesh."""
    def vert(i):
        if i < term.n_flesh:
            return f"v{term.surface.input_id(i)}"
        for name, s in zip(bone_names, term.bone_slices):
            if s.start <= i < s.stop:
                return f"{name}:{i - s.start}"
        return str(i)

    parts = []
    for e, f in pairs[:n]:
        ev, fv = term.edges[e], term.faces[f]
        parts.append(f"edge ({', '.join(map(vert, ev))}) × triangle ({', '.join(map(vert, fv))})")
    more = f" … ({len(pairs)} in all)" if len(pairs) > n else ""
    return "; ".join(parts) + more


def exclusion_patches(term: ContactTerm, X: np.ndarray, pairs, bone_faces: list) -> np.ndarray:
    """Vertex patch labels that switch off the crossing pairs (contact.md §7, strategy B):
    flesh vertices inside a bone, or on an edge or face crossing it, join that bone's patch (they
    may pass through it); crossing flesh–flesh regions (grown by one ring) become one patch each."""
    n_all = len(X)
    labels = np.arange(n_all, dtype=np.int64)
    flesh = term.n_flesh
    for s, bf in zip(term.bone_slices, bone_faces):
        labels[s] = s.start
        inside = winding_number(X[:flesh], X[s], np.asarray(bf)) > 0.5
        labels[:flesh][inside] = s.start
    parent = np.arange(n_all)

    def find(i):
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    ring = {}
    for a, b in term.edges:
        ring.setdefault(a, set()).add(b)
        ring.setdefault(b, set()).add(a)
    for e, f in pairs:
        verts = set(term.edges[e]) | set(term.faces[f])
        bone = [v for v in verts if v >= flesh]
        if bone:                                     # flesh–bone crossing: join the bone's patch
            for v in verts:
                if v < flesh:
                    labels[v] = labels[bone[0]]
            continue
        grown = set(verts)
        for v in verts:
            grown |= ring.get(v, set())
        root = find(min(grown))
        for v in grown:
            parent[find(v)] = root
    roots = np.array([find(i) for i in range(n_all)])
    in_region = np.bincount(roots, minlength=n_all)[roots] > 1
    free = labels == np.arange(n_all)                 # not already in a bone's patch
    labels[in_region & free] = n_all + roots[in_region & free]
    return labels


def step_is_free(term: ContactTerm, X0: np.ndarray, X1: np.ndarray, tolerance: float) -> bool:
    """True when the straight-line motion X0 → X1 of the whole collision mesh is collision free."""
    narrow = ipctk.TightInclusionCCD(tolerance, 10 ** 6)
    try:
        alpha = ipctk.compute_collision_free_stepsize(term.cm, X0, X1, 0.0, narrow_phase_ccd=narrow)
    except (RuntimeError, MemoryError, ValueError):
        return False
    return math.isclose(alpha, 1.0)
