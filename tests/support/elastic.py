"""Shared set-ups for the constitutive-model tests: homogeneous deformations on real dolfinx
assemblies, measured against the independent numpy statement of every model in principal
stretches (oracles/closed_forms.py, written from the reference formulas, not from forms/)."""
from __future__ import annotations

from functools import partial

import numpy as np
from petsc4py import PETSc

from fem_skin.fem import compat
from fem_skin.fem.compat import fpetsc
from fem_skin.fem.mesh import SimMesh, grid_box, grid_sheet
from fem_skin.fem.problem import Material, Problem
from fem_skin.solver.newton import Solver
from fem_skin.solver.options import SolverOptions
from fem_skin.solver.snes import start_on_boundary_values
from oracles import closed_forms
from oracles.closed_forms import lame  # noqa: F401  (re-exported for the tests)
from forms import models

# Every registered model gets every patch and derivative test; a model without a closed form
# in oracles/closed_forms.CLOSED_FORMS fails them loudly (KeyError) instead of going untested.
MODELS = sorted(models.MODELS)
KINDS = ["tet", "membrane"]
# This suite's biphasic keys: the studies' with the C1 hinge.
BIPHASIC = {**closed_forms.BIPHASIC, "transition": "C1"}

# The oracle with this suite's biphasic keys (the other models ignore them): Ψ(σ), and the
# traction-free lateral stretch t and P₁₁ for F = diag(s, t, t) (or diag(s, t)).
psi_sigma = partial(closed_forms.psi_sigma, extra=BIPHASIC)
uniaxial_closed_form = partial(closed_forms.uniaxial_closed_form, extra=BIPHASIC)


def make_mesh(kind, n=None):
    if kind == "tet":
        return SimMesh(grid_box(n or (2, 1, 1)))
    return SimMesh(grid_sheet(n or (2, 2)))


def make_problem(model, kind, E=1.0, nu=0.3, extra=None, mesh=None, n=None):
    mesh = mesh or make_mesh(kind, n)
    p = Problem(mesh)
    if extra is None:
        extra = closed_forms.extra_of(model, BIPHASIC)
    p.add_elasticity([Material(model, E, nu, extra=extra or {})])
    return p


def roller_bcs(p, kind, stretch_value):
    """Rollers on x=0, y=0 (and z=0 for tets; every z for a flat sheet), u_x = s−1 at x=1."""
    X, tol = p.mesh.X, 1e-9
    p.add_dirichlet_component(0, np.flatnonzero(X[:, 0] < tol), 0.0)
    p.add_dirichlet_component(0, np.flatnonzero(X[:, 0] > 1 - tol), stretch_value)
    p.add_dirichlet_component(1, np.flatnonzero(X[:, 1] < tol), 0.0)
    zs = np.flatnonzero(X[:, 2] < tol) if kind == "tet" else np.arange(len(X))
    p.add_dirichlet_component(2, zs, 0.0)


def solve_uniaxial(model, kind, s, E=1.0, nu=0.3, extra=None, projected_newton=True):
    """FEM uniaxial test → (t, J, P₁₁ from the reaction force on the x = 1 face)."""
    p = make_problem(model, kind, E, nu, extra)
    roller_bcs(p, kind, s - 1)
    p.compile(projected_newton=projected_newton)
    start_on_boundary_values(p)   # a feasible start, as SNES takes
    Solver(p, SolverOptions(rtol=1e-12, atol=1e-13, projected_newton=projected_newton)).solve(0)
    X, U = p.mesh.X, p.u_blocks
    own = slice(0, p.mesh.num_dofs_owned)
    comm = p.comm
    top = X[own, 1] > 1 - 1e-9
    t = 1 + comm.allreduce(U[own][top, 1].sum()) / comm.allreduce(int(top.sum()))
    J = s * t ** 2 if kind == "tet" else s * t
    reaction = elastic_force(p)
    face = X[own, 0] > 1 - 1e-9
    P11 = comm.allreduce(reaction[own][face, 0].sum())   # rest face area (or length) is 1
    return t, J, P11


def elastic_force(p) -> np.ndarray:
    """Internal force ∂Π/∂u per local block, without Dirichlet rows removed."""
    b = fpetsc.create_vector(p.R_c)
    fpetsc.assemble_vector(b, p.R_c)
    b.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
    out = b.getArray().reshape(-1, 3).copy()
    n = p.mesh.num_dofs
    full = np.zeros((n, 3))
    full[: len(out)] = out
    return full


def set_homogeneous(p, F):
    """u = (F − I)X on every node (membranes: X is in the z = 0 plane)."""
    X = p.mesh.X
    p.u.x.array[:] = ((np.asarray(F) - np.eye(3)) @ X.T).T.ravel()
    p.u.x.scatter_forward()
    p.refresh_fields()


def homogeneous_energy(p, F) -> float:
    if not p._compiled:
        p.compile()
    set_homogeneous(p, F)
    return p.energy()


def random_rotation(rng):
    q = rng.standard_normal(4)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
