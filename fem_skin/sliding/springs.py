"""Projection springs: zero-length anisotropic springs from skin points to anchors on the
kinematic surface (skin-sliding reference §3; I2 talk, "Projection Springs").

For an anchor a with skin point x_a, anchor point p_a = S(f_a, β_a) and kinematic face normal n_a

    E_a = ½ k_n,a (n_a·δ_a)² + ½ k_t,a |δ_a − (n_a·δ_a) n_a|²,   δ_a = x_a − p_a,

stiff along the normal (the skin stays on the surface) and weak in the tangent plane (it slides).
The gradient is K_a δ_a with K_a = k_n n nᵀ + k_t (I − n nᵀ), and the Hessian is K_a: the energy
is a quadratic in x for fixed (p, n), so Newton is exact.

Two kinds of skin point:

- a vertex anchor: x_a is one skin vertex (one 3×3 diagonal block of the Jacobian);
- a face anchor: x_a is the mean of a skin triangle's three vertices (the I2 talk's barycenter
  anchor, which stops a face from straddling a crease); the force K δ / 3 goes to each vertex and
  the Jacobian gets nine blocks K / 9 coupling them (inside the FE sparsity: they share a cell).

``p``, ``n`` and the effective stiffnesses (painted maps × inversion relaxation) are set by the
skin effect before each solve and held fixed during it: the spring normal is the kinematic face
normal at the anchor at the start of the solve, so the energy the line search sees is exactly the
one whose gradient and Hessian are assembled. Assign a new ``SpringState`` to change them (never
edit one in place): the Hessian is cached per state (``hessian_version``).

Parallel: every rank keeps the anchors of all its local vertices and cells (ghosts included, so
relaxation and reference normals are available everywhere) but adds only the anchors of the
vertices and cells it OWNS, exactly once in total. Face anchors of owned cells add to ghost rows
too; the residual's reverse scatter and PETSc's matrix assembly move those to their owners.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from petsc4py import PETSc

from fem_skin.sliding import spring_kernels as kern


@dataclass
class SpringState:
    """Per-anchor data held fixed during one solve."""
    point: np.ndarray      # (n, 3) anchor points on the kinematic surface
    normal: np.ndarray     # (n, 3) unit kinematic normals (zero on a degenerate face)
    k_normal: np.ndarray   # (n,) effective normal stiffness (map × area weight × relaxation)
    k_tangent: np.ndarray  # (n,) effective tangent stiffness (map × area weight)


def _kernel_args(state: SpringState):
    return (np.ascontiguousarray(state.point, np.float64), np.ascontiguousarray(state.normal, np.float64),
            np.ascontiguousarray(state.k_normal, np.float64), np.ascontiguousarray(state.k_tangent, np.float64))


class ProjectionSprings:
    """The Python-layer term (``Problem.add_python_term``) of all projection springs; the loops
    over anchors are compiled (``fem_skin.sliding.spring_kernels``)."""

    name = "projection_springs"

    def __init__(self, mesh, vertex_blocks: np.ndarray, face_cells: np.ndarray | None):
        """``vertex_blocks``: local dof blocks with a vertex anchor (all local dofs, ghosts
        included); ``face_cells``: local cells with a face anchor (or None for vertex anchors only)."""
        self.mesh = mesh
        self.X = np.ascontiguousarray(mesh.X, np.float64)
        self.vertex_blocks = np.asarray(vertex_blocks, np.int64)
        self.face_cells = None if face_cells is None else np.asarray(face_cells, np.int64)
        self.face_dofs = None if face_cells is None else mesh.cell_dofs[self.face_cells].astype(np.int64)
        self.vertex_owned = self.vertex_blocks < mesh.num_dofs_owned
        self.face_owned = (None if face_cells is None
                           else self.face_cells < mesh.num_cells_owned)
        # Stencils of all local anchors, and of those this rank adds (each spring once in
        # total), with their anchor rows: index arrays built once.
        self._all = [(np.ascontiguousarray(self.vertex_blocks[:, None]), np.arange(len(self.vertex_blocks)))]
        self._v_rows = np.flatnonzero(self.vertex_owned)
        self._v_stencils = np.ascontiguousarray(self.vertex_blocks[self._v_rows, None])
        owned = [(self._v_stencils, self._v_rows)]
        if face_cells is not None:
            self._all.append((np.ascontiguousarray(self.face_dofs), np.arange(len(self.face_cells))))
            self._f_rows = np.flatnonzero(self.face_owned)
            self._f_stencils = np.ascontiguousarray(self.face_dofs[self._f_rows])
            owned.append((self._f_stencils, self._f_rows))
        self._owned = owned
        self._pattern = kern.BlockPattern(len(self.X), *(s for s, _ in owned))
        self._vertex_state: SpringState | None = None
        self._face_state: SpringState | None = None
        self._args: list = [None, None]
        # The Hessian is constant in u: Problem caches it per version (bumped by new states).
        self.hessian_version = 0

    @property
    def vertex_state(self) -> SpringState | None:
        return self._vertex_state

    @vertex_state.setter
    def vertex_state(self, state: SpringState):
        self._vertex_state = state
        self._args[0] = _kernel_args(state)
        self.hessian_version += 1

    @property
    def face_state(self) -> SpringState | None:
        return self._face_state

    @face_state.setter
    def face_state(self, state: SpringState):
        self._face_state = state
        self._args[1] = _kernel_args(state)
        self.hessian_version += 1

    def _states(self):
        """(stencils, rows, kernel args) of the owned springs of each kind."""
        return [(s, r, a) for (s, r), a in zip(self._owned, self._args)]

    def offsets(self, u: np.ndarray):
        """δ = x − p for all local vertex anchors and face anchors (None if there are none)."""
        u = np.ascontiguousarray(u, np.float64)
        out = []
        for (s, rows), args in zip(self._all, self._args):
            d = np.empty((len(rows), 3))
            kern.offsets(self.X, u, s, rows, args[0], d)
            out.append(d)
        return out[0], (out[1] if len(out) > 1 else None)

    # -- energy, gradient, Hessian ---------------------------------------------------------------
    def energy(self, u: np.ndarray) -> float:
        """Owned anchors only: each spring is counted on exactly one rank."""
        u = np.ascontiguousarray(u, np.float64)
        return float(sum(kern.energy(self.X, u, s, r, *a) for s, r, a in self._states()))

    def add_residual(self, problem, u: np.ndarray, b: np.ndarray) -> None:
        """K δ on each anchored vertex; K δ / 3 on each vertex of an anchored face (∂x_a/∂x_i =
        I/3). Owned anchors only; face anchors of owned cells reach ghost rows, which the
        residual's reverse scatter sums onto their owners. Dirichlet components untouched."""
        u = np.ascontiguousarray(u, np.float64)
        free = ~problem.bc_mask
        for s, r, a in self._states():
            kern.add_forces(self.X, u, s, r, *a, free, b)

    def add_jacobian(self, problem, u: np.ndarray, A: PETSc.Mat) -> None:
        """Every spring's K / m² on the blocks of its stencil, summed per block pair and inserted
        at once; Dirichlet rows and columns are left untouched."""
        pat = self._pattern
        pat.blocks[:] = 0.0
        for (s, r, a), pair in zip(self._states(), pat.pair):
            kern.add_blocks(s, r, pair, *a[1:], pat.blocks)
        A.setValuesBlockedLocalRCV(pat.entry_rows, pat.entry_cols, pat.values(~problem.bc_mask),
                                   addv=PETSc.InsertMode.ADD_VALUES)
