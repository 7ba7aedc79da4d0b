"""Cook's membrane (studies.md §1): the trapezoid (0,0), (48,44), (48,60), (0,44), clamped at
x = 0, a uniform vertical shear traction of total force F on the edge x = 48 (dead load). The
benchmark value is u_y at the mid-point of the loaded edge, (48, 52): 23.96 for linear plane
stress with E = 1, ν = 1/3, F = 1, thickness 1.

Meshes are structured (n × n, mapped bilinearly): plane-stress membranes (triangles in z = 0,
z held) and tets (the plate extruded by the thickness, one hex layer, 6 tets per hex). A P2
plane-strain/plane-stress linear solve in plain dolfinx gives the locking study its references.
"""
from __future__ import annotations

import numpy as np
import ufl
from dolfinx import fem, mesh as dmesh
from mpi4py import MPI
from petsc4py import PETSc

from fem_skin.fem import compat
from fem_skin.fem.compat import fpetsc
from fem_skin.fem.mesh import MeshData, grid_box, grid_sheet
from fem_skin.trimesh.topology import boundary_triangles

TIP = (48.0, 52.0)
EDGE = 16.0           # length of the loaded edge


def to_trapezoid(P: np.ndarray) -> np.ndarray:
    """Unit square (ξ, η) → Cook's trapezoid: x = 48ξ, y from 44ξ (bottom) to 44 + 16ξ (top)."""
    xi, eta = P[:, 0], P[:, 1]
    out = P.copy()
    out[:, 0] = 48.0 * xi
    out[:, 1] = 44.0 * xi + eta * (44.0 - 28.0 * xi)
    return out


def cook_mesh(kind: str, n: int, thickness: float = 1.0) -> MeshData:
    """n elements per edge; tets: one layer of n × n hexes through the thickness."""
    if kind == "membrane":
        d = grid_sheet((n, n))
        return MeshData(to_trapezoid(d.points), d.cells, d.cell_tags, names=d.names,
                        source=f"cook membrane n={n}")
    d = grid_box((n, n, 1), (1.0, 1.0, thickness))
    P = to_trapezoid(d.points)
    # The map has a positive Jacobian (48(44 − 28ξ) > 0): the tets keep their orientation.
    return MeshData(P, d.cells, d.cell_tags, names=d.names, source=f"cook tets n={n}")


def edge_load(data: MeshData, total_force: float, x_face: float = 48.0,
              component: int = 1) -> np.ndarray:
    """Consistent P1 nodal forces (input order, (npoints, 3)) of a uniform traction along
    `component` with resultant `total_force` on the boundary x = `x_face` (Cook: y-shear on
    x = 48): each boundary facet there gives its measure / its node count to each node."""
    P, cells = data.points, data.cells
    on_edge = np.isclose(P[:, 0], x_face)
    if cells.shape[1] == 4:
        facets = boundary_triangles(cells)
        facets = facets[np.all(on_edge[facets], axis=1)]
        a, b = P[facets[:, 1]] - P[facets[:, 0]], P[facets[:, 2]] - P[facets[:, 0]]
        measure = 0.5 * np.linalg.norm(np.cross(a, b), axis=1)
    else:
        edges = np.sort(np.concatenate([cells[:, [0, 1]], cells[:, [1, 2]], cells[:, [2, 0]]]), 1)
        uniq, count = np.unique(edges, axis=0, return_counts=True)
        facets = uniq[(count == 1) & np.all(on_edge[uniq], axis=1)]
        measure = np.linalg.norm(P[facets[:, 1]] - P[facets[:, 0]], axis=1)
    f = np.zeros_like(P)
    share = np.repeat(measure / facets.shape[1], facets.shape[1])
    np.add.at(f[:, component], facets.ravel(), share * total_force / measure.sum())
    return f


class DeadLoad:
    """Nodal dead load, Π = −Σ f·u over the owned vertices (a Python-layer term; no tangent).
    ``scale`` ramps it over load steps."""
    name = "dead_load"

    def __init__(self, mesh, f_input: np.ndarray):
        self.f = np.asarray(f_input)[mesh.dof_input]
        self.blocks = np.flatnonzero(np.any(self.f != 0, axis=1)).astype(np.int32)
        self.owned = self.blocks[self.blocks < mesh.num_dofs_owned]
        self.scale = 1.0

    def energy(self, u):
        return -self.scale * float(np.sum(self.f[self.owned] * u[self.owned]))

    def add_residual(self, problem, u, b):
        problem.add_residual_blocks(b, self.blocks, -self.scale * self.f[self.blocks])

    def add_jacobian(self, problem, u, A):
        pass


def tip_blocks(mesh) -> np.ndarray:
    """Local dofs at (48, 52) (every z of a tet plate)."""
    X = mesh.X
    return np.flatnonzero(np.isclose(X[:, 0], TIP[0]) & np.isclose(X[:, 1], TIP[1]))


def linear_reference(n: int, nu: float, plane: str, E: float = 1.0, force: float = 1.0,
                     degree: int = 2) -> float:
    """u_y(48, 52) of linear elasticity on Cook's membrane, plane 'strain' or 'stress',
    P`degree` triangles, n per edge, thickness 1, in plain dolfinx (a reference independent of
    the framework's hyperelastic path)."""
    d = grid_sheet((n, n))
    P = to_trapezoid(d.points)[:, :2]
    msh = dmesh.create_mesh(MPI.COMM_SELF, d.cells, P, compat.coordinate_domain("triangle", 2))
    V = compat.function_space(msh, "Lagrange", degree, (2,))
    mu = E / (2 * (1 + nu))
    lam = E * nu / ((1 + nu) * (1 - 2 * nu)) if plane == "strain" else E * nu / (1 - nu ** 2)
    u, v = ufl.TrialFunction(V), ufl.TestFunction(V)

    def eps(w):
        return ufl.sym(ufl.grad(w))

    a = (2 * mu * ufl.inner(eps(u), eps(v)) + lam * ufl.div(u) * ufl.div(v)) * ufl.dx
    facets = dmesh.locate_entities_boundary(msh, 1, lambda x: np.isclose(x[0], 48.0))
    tags = dmesh.meshtags(msh, 1, np.sort(facets).astype(np.int32),
                          np.ones(len(facets), np.int32))
    ds = ufl.Measure("ds", domain=msh, subdomain_data=tags)
    L = ufl.inner(fem.Constant(msh, PETSc.ScalarType((0.0, force / EDGE))), v) * ds(1)
    clamped = dmesh.locate_entities_boundary(msh, 1, lambda x: np.isclose(x[0], 0.0))
    bc = fem.dirichletbc(np.zeros(2, dtype=PETSc.ScalarType),
                         fem.locate_dofs_topological(V, 1, clamped), V)
    a_c, L_c = compat.form(a), compat.form(L)
    A = fpetsc.assemble_matrix(a_c, [bc])
    A.assemble()
    b = fpetsc.assemble_vector(L_c)
    fpetsc.apply_lifting(b, [a_c], [[bc]])
    b.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
    fpetsc.set_bc(b, [bc])
    ksp = PETSc.KSP().create(MPI.COMM_SELF)
    ksp.setOperators(A)
    ksp.setType("preonly")
    ksp.getPC().setType("lu")
    ksp.getPC().setFactorSolverType("mumps")
    uh = fem.Function(V)
    ksp.solve(b, compat.petsc_vec(uh))
    X = V.tabulate_dof_coordinates()
    tip = np.flatnonzero(np.isclose(X[:, 0], TIP[0]) & np.isclose(X[:, 1], TIP[1]))[0]
    value = float(uh.x.array.reshape(-1, 2)[tip, 1])
    for obj in (ksp, A, b):
        obj.destroy()
    return value
