"""Muscle fiber direction fields on tet meshes: one unit vector per cell (a DG0 field).

Three sources, all ending in the same per-cell array:

* **Laplace** (Choi & Blemker 2013, PLoS ONE 8(10) e77576, with Dirichlet ends as in Saito et al.
  2015 and FEBio's ``FESurfaceToSurfaceVectorMap``): solve Δφ = 0 with φ = 0 on the origin groups
  and φ = 1 on the insertion groups, ∇φ·n = 0 elsewhere; d = ∇φ/|∇φ| per P1 cell. Pennate and
  bipennate layouts come from where the groups are: an internal tendon ``sheet`` named as the
  insertion gives a chevron (muscle-and-flesh.md §1.4).
* **Axis**: a constant direction.
* **Painted**: sparse samples (position, direction) interpolated sign-agnostically, or a direction
  per cell given with the mesh (a USD TetMesh's per-tet primvar).

Fibers are headless (d ≡ −d), so every average here is of the structure tensor d⊗d and the fiber
is its principal eigenvector (ArtiSynth flips signs against a running sum instead; the tensor
needs no reference direction). Flat spots of the potential (|∇φ| ≈ 0 at saddles) are filled from
neighbours rather than normalised noise (libpgo ``elementLocalDirection``).

Smoothing, filling and painted interpolation run on rank 0 in input cell order (the meshes of
muscles are small); the Laplace solve is distributed.
"""
from __future__ import annotations

import numpy as np
import ufl
from dolfinx import fem
from mpi4py import MPI
from petsc4py import PETSc

from fem_skin.fem import compat
from fem_skin.fem.compat import fpetsc
from fem_skin.fem.mesh import MeshData, SimMesh

# |∇φ| below this fraction of the median is a flat spot (saddle, tip): filled from neighbours.
FLAT_GRADIENT_REL = 1e-8
# Shepard weights 1/(r² + ε²) for painted samples, ε relative to the mesh size (keeps a sample
# that sits on a centroid finite).
PAINT_EPS_REL = 1e-3


# -- per-cell arrays between local and input order -------------------------------------------------

def gather_cells(mesh: SimMesh, values: np.ndarray) -> np.ndarray | None:
    """Owned local cell values → (n_input_cells, ...) on rank 0 (None elsewhere)."""
    n = mesh.num_cells_owned
    parts = mesh.comm.gather((mesh.cell_input[:n], np.asarray(values)[:n]), root=0)
    if mesh.comm.rank != 0:
        return None
    total = sum(len(i) for i, _ in parts)
    out = np.zeros((total,) + np.asarray(values).shape[1:])
    for i, v in parts:
        out[i] = v
    return out


def scatter_cells(mesh: SimMesh, values_input: np.ndarray | None) -> np.ndarray:
    """(n_input_cells, ...) on rank 0 → values of every local cell (ghosts included)."""
    full = mesh.comm.bcast(values_input if mesh.comm.rank == 0 else None, root=0)
    return np.asarray(full)[mesh.cell_input]


def cell_adjacency(cells: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pairs (i, j) of tets sharing a face (each pair once)."""
    faces = np.concatenate([cells[:, [1, 2, 3]], cells[:, [0, 2, 3]],
                            cells[:, [0, 1, 3]], cells[:, [0, 1, 2]]])
    owner = np.tile(np.arange(len(cells)), 4)
    key = np.sort(faces, axis=1)
    order = np.lexsort(key.T[::-1])
    key, owner = key[order], owner[order]
    same = np.all(key[1:] == key[:-1], axis=1)
    return owner[:-1][same], owner[1:][same]


def centroids(data: MeshData) -> np.ndarray:
    return data.points[data.cells].mean(axis=1)


# -- structure tensors -------------------------------------------------------------------------------

def principal_direction(T: np.ndarray) -> np.ndarray:
    """Unit eigenvector of the largest eigenvalue of each symmetric 3×3 tensor (n, 3, 3)."""
    _, vecs = np.linalg.eigh(T)
    d = vecs[:, :, -1]
    # Headless, but a deterministic sign makes outputs and glyphs reproducible.
    flip = d[np.arange(len(d)), np.argmax(np.abs(d), axis=1)] < 0
    d[flip] *= -1
    return d


def smooth_structure(cells: np.ndarray, d: np.ndarray, iterations: int, weight: float = 0.5,
                     valid: np.ndarray | None = None) -> np.ndarray:
    """Sign-agnostic smoothing: Jacobi averaging of d⊗d over face neighbours, then the principal
    eigenvector. Cells not `valid` start empty and are filled by their neighbours first."""
    i, j = cell_adjacency(cells)
    T = np.einsum("ni,nj->nij", d, d)
    valid = np.ones(len(d), bool) if valid is None else valid.copy()
    T[~valid] = 0.0
    # Fill: each sweep gives empty cells the mean of their filled neighbours.
    while not valid.all():
        acc = np.zeros_like(T)
        cnt = np.zeros(len(T))
        for a, b in ((i, j), (j, i)):
            ok = valid[b]
            np.add.at(acc, a[ok], T[b[ok]])
            np.add.at(cnt, a[ok], 1.0)
        new = ~valid & (cnt > 0)
        if not new.any():
            raise ValueError("fiber field: cells with no direction are not connected to any cell "
                             "with one")
        T[new] = acc[new] / cnt[new, None, None]
        valid |= new
    for _ in range(iterations):
        acc = np.zeros_like(T)
        cnt = np.zeros(len(T))
        for a, b in ((i, j), (j, i)):
            np.add.at(acc, a, T[b])
            np.add.at(cnt, a, 1.0)
        T = (T + weight * acc) / (1.0 + weight * cnt)[:, None, None]
    return principal_direction(T)


# -- sources -----------------------------------------------------------------------------------------

def _group_ids(mesh: SimMesh, groups) -> np.ndarray:
    groups = [groups] if isinstance(groups, str) else list(groups)
    ids = mesh.comm.bcast(_on_root(mesh, lambda: [mesh.data.group_vertices(g) for g in groups]),
                          root=0)
    return np.unique(np.concatenate(ids))


def laplace_potential(mesh: SimMesh, origin, insertion) -> tuple[fem.Function, np.ndarray]:
    """φ with Δφ = 0, φ = 0 on the `origin` group(s), 1 on the `insertion` group(s); returns φ
    and its P1 gradient per local cell (n_cells, 3)."""
    Q, cd, dof_input, X = mesh.scalar_p1()
    o, i = _group_ids(mesh, origin), _group_ids(mesh, insertion)
    if len(np.intersect1d(o, i)):
        raise ValueError(f"{mesh.data.source}: fiber origin {origin!r} and insertion {insertion!r} "
                         f"share vertices")
    dofs_o = np.flatnonzero(np.isin(dof_input, o)).astype(np.int32)
    dofs_i = np.flatnonzero(np.isin(dof_input, i)).astype(np.int32)
    bcs = [fem.dirichletbc(PETSc.ScalarType(0.0), dofs_o, Q),
           fem.dirichletbc(PETSc.ScalarType(1.0), dofs_i, Q)]
    p, q = ufl.TrialFunction(Q), ufl.TestFunction(Q)
    a = ufl.inner(ufl.grad(p), ufl.grad(q)) * ufl.dx
    L = fem.Constant(mesh.msh, PETSc.ScalarType(0.0)) * q * ufl.dx
    # A direct solve: the Laplacian of a muscle is small, and LU needs no tolerance to justify.
    solver = fpetsc.LinearProblem(a, L, bcs=bcs, petsc_options={
        "ksp_type": "preonly", "pc_type": "lu", "pc_factor_mat_solver_type": "mumps"})
    phi = solver.solve()
    phi.name = "fiber_potential"
    vals = phi.x.array[cd]
    P = X[cd]
    D = P[:, 1:] - P[:, :1]
    g = np.linalg.solve(D, (vals[:, 1:] - vals[:, :1])[..., None])[..., 0]
    return phi, g


def laplace_fibers(mesh: SimMesh, origin="origin", insertion="insertion",
                   smoothing: int = 0) -> np.ndarray:
    """Unit fiber per local cell from the harmonic potential (flat spots filled, optional
    sign-agnostic smoothing sweeps)."""
    _, g = laplace_potential(mesh, origin, insertion)
    g_in = gather_cells(mesh, g)

    def directions():
        norm = np.linalg.norm(g_in, axis=1)
        valid = norm > FLAT_GRADIENT_REL * np.median(norm)
        d_in = np.where(valid[:, None], g_in / np.maximum(norm, 1e-300)[:, None], 0.0)
        if smoothing or not valid.all():
            d_in = _orient_like(smooth_structure(mesh.data.cells, d_in, smoothing, valid=valid), g_in)
        return d_in
    return scatter_cells(mesh, _on_root(mesh, directions))


def _orient_like(d: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """Sign of d chosen along ref (origin → insertion) where ref is informative."""
    s = np.sign(np.einsum("ni,ni->n", d, ref))
    return d * np.where(s == 0, 1.0, s)[:, None]


def axis_fibers(mesh: SimMesh, axis) -> np.ndarray:
    a = np.asarray(axis, float)
    return np.tile(a / np.linalg.norm(a), (mesh.num_cells, 1))


def interpolate_painted(data: MeshData, positions: np.ndarray, directions: np.ndarray,
                        smoothing: int = 0, radius: float | None = None) -> np.ndarray:
    """Sparse painted directions → unit fiber per input cell, sign-agnostic.

    Each cell gets the principal axis of Σ wᵢ dᵢ⊗dᵢ with Shepard weights wᵢ = 1/(rᵢ² + ε²)
    (Gaussian exp(−rᵢ²/2R²) when a `radius` R is given), so a sample and its negation give the
    same field; then `smoothing` sweeps of :func:`smooth_structure`.
    """
    c = centroids(data)
    p = np.asarray(positions, float).reshape(-1, 3)
    d = np.asarray(directions, float).reshape(-1, 3)
    if len(p) == 0 or len(p) != len(d):
        # an empty tensor sum has every eigenvalue 0: each cell would get the same arbitrary axis
        raise ValueError(f"painted fibers need at least one sample with a position and a "
                         f"direction (got {len(p)} positions, {len(d)} directions)")
    norm = np.linalg.norm(d, axis=1, keepdims=True)
    bad = np.flatnonzero(~(norm[:, 0] > 0) | ~np.isfinite(norm[:, 0]) | ~np.isfinite(p).all(axis=1))
    if len(bad):
        raise ValueError(f"painted fiber sample {bad[0]} at {p[bad[0]].tolist()} has direction "
                         f"{d[bad[0]].tolist()}: directions must be finite and non-zero")
    d = d / norm
    h = np.cbrt(np.mean(np.abs(np.linalg.det(data.points[data.cells[:, 1:]]
                                             - data.points[data.cells[:, :1]])) / 6.0))
    T = np.zeros((len(c), 3, 3))
    S = np.einsum("ni,nj->nij", d, d)
    for k0 in range(0, len(p), 256):               # chunks bound the (cells × samples) memory
        r2 = ((c[:, None, :] - p[None, k0:k0 + 256]) ** 2).sum(-1)
        w = np.exp(-r2 / (2 * radius ** 2)) if radius else 1.0 / (r2 + (PAINT_EPS_REL * h) ** 2)
        T += np.einsum("ck,kij->cij", w, S[k0:k0 + 256])
    out = principal_direction(T)
    if smoothing:
        out = smooth_structure(data.cells, out, smoothing)
    return out


def cell_fibers(data: MeshData, name: str, smoothing: int = 0) -> np.ndarray:
    """A per-cell direction field of the mesh (a USD TetMesh's uniform primvar): each cell's own
    direction, normalised; cells with a zero vector are filled from their neighbours, and
    ``smoothing`` sweeps of :func:`smooth_structure` follow."""
    if name not in data.cell_data:
        raise KeyError(f"{data.source}: no cell data named {name!r} (has {sorted(data.cell_data)})")
    d = np.asarray(data.cell_data[name], float)
    if d.shape != (len(data.cells), 3):
        raise ValueError(f"{data.source}: cell data {name!r} has shape {d.shape}, fibers need one "
                         f"3-vector per cell ({len(data.cells)}, 3)")
    norm = np.linalg.norm(d, axis=1)
    valid = np.isfinite(norm) & (norm > 0)
    if not valid.any():
        raise ValueError(f"{data.source}: cell data {name!r} has no non-zero direction")
    d = np.where(valid[:, None], d / np.where(valid, norm, 1.0)[:, None], 0.0)
    if smoothing or not valid.all():
        return smooth_structure(data.cells, d, smoothing, valid=valid)
    return d


def _on_root(mesh: SimMesh, fn):
    """``fn()`` on rank 0 (None elsewhere); its KeyError or ValueError raised on every rank, so no
    rank waits in the scatter for a rank 0 that refused the input."""
    out, err = None, None
    if mesh.comm.rank == 0:
        try:
            out = fn()
        except (KeyError, ValueError) as e:
            err = e
    err = mesh.comm.bcast(err, root=0)
    if err is not None:
        raise err
    return out


def painted_fibers(mesh: SimMesh, positions=None, directions=None, point_data: str | None = None,
                   smoothing: int = 0, radius: float | None = None,
                   cell_data: str | None = None) -> np.ndarray:
    """Painted samples (explicit, or a per-vertex vector field of the mesh file), or a per-cell
    direction field of the mesh (``cell_data``) → local cells."""
    if cell_data is not None:
        return scatter_cells(mesh, _on_root(mesh, lambda: cell_fibers(mesh.data, cell_data, smoothing)))
    return scatter_cells(mesh, _on_root(mesh, lambda: _painted_input(
        mesh.data, positions, directions, point_data, smoothing, radius)))


def _painted_input(data: MeshData, positions, directions, point_data, smoothing, radius):
    """Rank 0: the painted fibers per input cell."""
    if point_data is not None:
        if point_data not in data.point_data:
            raise KeyError(f"{data.source}: no point data named {point_data!r} "
                           f"(has {sorted(data.point_data)})")
        vec = np.asarray(data.point_data[point_data], float)
        if vec.ndim != 2 or vec.shape[1] != 3:
            raise ValueError(f"{data.source}: point data {point_data!r} has shape {vec.shape}, "
                             f"expected one 3-vector per vertex")
        keep = np.linalg.norm(vec, axis=1) > 0      # unpainted vertices carry zeros
        if not keep.any():
            raise ValueError(f"{data.source}: point data {point_data!r} paints no vertex "
                             f"(every vector is zero)")
        positions, directions = data.points[keep], vec[keep]
    return interpolate_painted(data, positions, directions, smoothing, radius)


# -- dolfinx field ---------------------------------------------------------------------------------

def fiber_function(mesh: SimMesh, d_local: np.ndarray, name: str = "fiber") -> fem.Function:
    """DG0 vector field of the per-cell fibers (written to XDMF as cell data)."""
    W = compat.function_space(mesh.msh, "DG", 0, (3,))
    f = fem.Function(W, name=name)
    f.x.array.reshape(-1, 3)[compat.cell_dofs(W)[:, 0]] = d_local
    f.x.scatter_forward()
    return f


def cell_field(mesh: SimMesh, values: np.ndarray, name: str) -> fem.Function:
    """Scalar DG0 field from per-local-cell values."""
    Q = compat.function_space(mesh.msh, "DG", 0)
    f = fem.Function(Q, name=name)
    f.x.array[compat.cell_dofs(Q)[:, 0]] = values
    f.x.scatter_forward()
    return f


def fiber_glyph_overlay(centres: np.ndarray, directions: np.ndarray, length: float,
                        max_glyphs: int = 400, color="tab:red", seed: int = 0):
    """A `render_png` overlay drawing headless fiber glyphs (segments centred on the cells)."""
    rng = np.random.default_rng(seed)
    pick = rng.choice(len(centres), size=min(max_glyphs, len(centres)), replace=False)
    c, d = centres[pick], directions[pick] * (length / 2)

    def draw(ax):
        ax.quiver(*(c - d).T, *(2 * d).T, color=color, arrow_length_ratio=0.0, linewidths=0.8)
    return draw
