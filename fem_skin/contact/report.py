"""What a contact frame reports, computed exactly and independently of the barrier's active set:
the true closest flesh-bone distance (also beyond d̂), inverted tets and intersecting surface
pairs (contact.md §4: ``compute_minimum_distance`` only sees pairs within d̂)."""
from __future__ import annotations

import ipctk
import numpy as np
from mpi4py import MPI

from fem_skin.trimesh.closest_point import closest_point


def _flesh_faces(term) -> np.ndarray:
    return term.faces[np.all(term.faces < term.n_flesh, axis=1)]


def closest_approach(term, u: np.ndarray, bone: int | None = None) -> tuple[float, int | None]:
    """(exact closest distance between the flesh collision surface and bone ``bone`` (all bones
    with None), input id of the flesh vertex nearest to it). Point-triangle distances both ways
    bound it from above; an ipctk collision set built with that bound as d̂ then holds every
    pair that can be closer (edge-edge included), so its minimum is the exact distance."""
    X = term.positions(u)
    n = term.n_flesh
    slices = term.bone_slices if bone is None else [term.bone_slices[bone]]
    if not slices or n == 0:
        return float("inf"), None
    F_flesh = _flesh_faces(term)
    best, vertex = np.inf, None
    for s in slices:
        Fb = term.faces[np.all((term.faces >= s.start) & (term.faces < s.stop), axis=1)] - s.start
        r = closest_point(X[s], Fb, X[:n])
        k = int(np.argmin(r.distance))
        if r.distance[k] < best:
            best, vertex = float(r.distance[k]), k
        if len(F_flesh):
            r2 = closest_point(X[:n], F_flesh, X[s])
            best = min(best, float(r2.distance.min()))
    if best > 0 and np.isfinite(best):
        # a collision mesh of the flesh surface and the chosen bones only, flesh-bone pairs only
        idx = np.concatenate([np.arange(n)] + [np.arange(s.start, s.stop) for s in slices])
        new = np.full(len(X), -1, np.int64)
        new[idx] = np.arange(len(idx))
        F = new[term.faces]
        F = F[np.all(F >= 0, axis=1)].astype(np.int32)
        Xs = X[idx]
        cm = ipctk.CollisionMesh(Xs, ipctk.edges(F), F)
        cm.can_collide = ipctk.make_vertex_patches_filter(
            (np.arange(len(idx)) >= n).astype(np.int32))
        C = ipctk.NormalCollisions()
        C.build(cm, Xs, best * (1.0 + 1e-6))
        d2 = C.compute_minimum_distance(cm, Xs)
        if np.isfinite(d2):
            best = min(best, float(np.sqrt(d2)))
    return best, term.surface.input_id(vertex)


def inverted_tets(mesh, u: np.ndarray) -> tuple[int, float]:
    """(number of tets with det F ≤ 0, min det F) over the whole mesh, each tet counted by the
    rank that owns it (tets only; (0, nan) else). Collective."""
    if mesh.dim != 3:
        return 0, float("nan")
    cells = mesh.cell_dofs[: mesh.num_cells_owned]
    J = np.zeros(0)
    if len(cells):
        X, x = mesh.X[cells], (mesh.X + u)[cells]
        D = np.linalg.det(np.stack([X[:, k] - X[:, 0] for k in (1, 2, 3)], axis=2))
        d = np.linalg.det(np.stack([x[:, k] - x[:, 0] for k in (1, 2, 3)], axis=2))
        J = d / D
    n = mesh.comm.allreduce(int(np.sum(J <= 0)), op=MPI.SUM)
    low = mesh.comm.allreduce(float(J.min(initial=np.inf)), op=MPI.MIN)
    return n, (low if np.isfinite(low) else float("nan"))


def intersecting_pairs(term, u: np.ndarray) -> int:
    """Edge-triangle pairs of the collision surface that cross: flesh against bones, and the
    flesh against itself whether or not self-collision is on (bone-bone pairs excluded, and
    pairs sharing a vertex)."""
    X = term.positions(u)
    bp = ipctk.LBVH()
    bp.build(X, term.edges, term.faces, 0.0)
    E, F, n = term.edges, term.faces, term.n_flesh
    count = 0
    for c in bp.detect_edge_face_candidates():
        e, f = E[c.edge_id], F[c.face_id]
        if set(e) & set(f) or (min(e) >= n and min(f) >= n):
            continue
        if ipctk.is_edge_intersecting_triangle(X[e[0]], X[e[1]], X[f[0]], X[f[1]], X[f[2]]):
            count += 1
    return count
