"""The reference the benchmarks measure fem_skin against: the same tet problem written the way a
dolfinx user would write it, with nothing of fem_skin in the solve.

The SNH energy in plain UFL, its residual by ``ufl.derivative``, ``fem.petsc.NonlinearProblem`` and
``dolfinx.nls.petsc.NewtonSolver`` with its defaults (exact Newton, full steps, residual
criterion with rtol 1e-9 and atol 1e-10), and one of three linear solvers (``PLAIN_LINEAR``), as a
user who knows PETSc picks them:

- ``lu``: PETSc's default LU (``preonly`` + ``lu``; MUMPS under MPI, where PETSc's own LU is
  serial only);
- ``mumps``: MUMPS LU;
- ``cg-gamg``: CG + smoothed-aggregation GAMG with the rigid-body near-nullspace set on the
  matrix, with the options of dolfinx's elasticity demo (Chebyshev/Jacobi smoothing, CG
  eigenvalue estimates, coarse limit 1000) and ksp_rtol 1e-10 (the demo's 1e-8 is a linear
  problem's; Newton at rtol 1e-9 needs the tighter one to end where the direct solvers do).

Each load step moves the boundary value and lets Newton's first, linearised step carry it into
the body (dolfinx's lifting).
"""
from __future__ import annotations

import time

import numpy as np
import ufl
from dolfinx import fem
from dolfinx.fem.petsc import NonlinearProblem
from dolfinx.nls.petsc import NewtonSolver
from petsc4py import PETSc

from fem_skin.fem import compat
from fem_skin.fem.mesh import SimMesh
from forms.lame import lame

PLAIN_LINEAR = {
    "lu": {"ksp_type": "preonly", "pc_type": "lu"},
    "mumps": {"ksp_type": "preonly", "pc_type": "lu", "pc_factor_mat_solver_type": "mumps"},
    "cg-gamg": {"ksp_type": "cg", "ksp_rtol": 1e-10, "pc_type": "gamg", "pc_gamg_type": "agg",
                "pc_gamg_coarse_eq_limit": 1000, "pc_gamg_sym_graph": True,
                "mg_levels_ksp_type": "chebyshev", "mg_levels_pc_type": "jacobi",
                "mg_levels_esteig_ksp_type": "cg", "matptap_via": "scalable"},
}
PLAIN_LABELS = {"lu": "plain dolfinx, PETSc default LU", "mumps": "plain dolfinx, MUMPS",
                "cg-gamg": "plain dolfinx, CG + GAMG + near-nullspace"}


def snh_energy(u: fem.Function, E: float, nu: float):
    """The SNH energy (forms/snh.py's reparameterisation) in plain UFL."""
    mu, lam = lame(E, nu, 3)
    lam = lam + mu
    F = ufl.Identity(3) + ufl.grad(u)
    J = ufl.det(F)
    psi = mu / 2 * (ufl.tr(F.T * F) - 3) + lam / 2 * (J - 1 - mu / lam) ** 2
    # ufl.dx as a user writes it: UFL estimates degree 0 for this P1 integrand (one point, exact).
    return psi * ufl.dx


def snh_residual(u: fem.Function, E: float, nu: float):
    """Its residual form by ``ufl.derivative``."""
    return ufl.derivative(snh_energy(u, E, nu), u, ufl.TestFunction(u.function_space))


def component_bc(V, component: int, blocks: np.ndarray, value):
    """u[blocks, component] = value, as a dolfinx user writes it."""
    dofs = (3 * np.asarray(blocks) + component).astype(np.int32)
    return fem.dirichletbc(value, dofs, V.sub(component))


_count = [0]


def newton_solver(mesh: SimMesh, u: fem.Function, residual, bcs: list,
                  linear: str = "lu") -> NewtonSolver:
    """NonlinearProblem + NewtonSolver (defaults) with the linear solver ``PLAIN_LINEAR[linear]``."""
    problem = NonlinearProblem(residual, u, bcs, **{compat.FORM_KEYS[0]: {}})
    solver = NewtonSolver(mesh.comm, problem)
    ksp = solver.krylov_solver
    opts = dict(PLAIN_LINEAR[linear])
    if linear == "lu" and mesh.comm.size > 1:
        opts["pc_factor_mat_solver_type"] = "mumps"
    _count[0] += 1
    prefix = f"plain_{_count[0]}_"
    po = PETSc.Options()
    for k, val in opts.items():
        po[prefix + k] = val
    ksp.setOptionsPrefix(prefix)
    ksp.setFromOptions()
    for k in opts:
        po.delValue(prefix + k)
    if linear == "cg-gamg":
        coords = compat.petsc_vec(u).duplicate()
        coords.setBlockSize(3)
        coords.setArray(mesh.X[: mesh.num_dofs_owned].ravel())
        solver.A.setNearNullSpace(PETSc.NullSpace().createRigidBody(coords))
    return solver


def solve_snh_stretch(mesh: SimMesh, E: float, nu: float, length: float, stretch: float,
                      load_steps: int, linear: str = "lu") -> dict:
    """Stretch the box along x to `stretch`·length on roller supports; returns the displacement
    blocks, Newton iterations per step and the solve time."""
    V = mesh.V
    u = fem.Function(V)
    X, tol = mesh.X, 1e-9
    end = fem.Constant(mesh.msh, PETSc.ScalarType(0.0))
    zero = PETSc.ScalarType(0.0)
    bcs = [component_bc(V, 0, np.flatnonzero(X[:, 0] < tol), zero),
           component_bc(V, 0, np.flatnonzero(X[:, 0] > length - tol), end),
           component_bc(V, 1, np.flatnonzero(X[:, 1] < tol), zero),
           component_bc(V, 2, np.flatnonzero(X[:, 2] < tol), zero)]
    residual = snh_residual(u, E, nu)
    solver = newton_solver(mesh, u, residual, bcs, linear)
    ksp = solver.krylov_solver
    ksp.setConvergenceHistory(length=100000, reset=False)   # Krylov iterations, all solves
    iterations, linear_iterations = [], []
    t0 = time.perf_counter()
    for k in range(1, load_steps + 1):
        end.value = length * (stretch - 1) * k / load_steps
        before = len(ksp.getConvergenceHistory())
        n, converged = solver.solve(u)
        if not converged:
            raise RuntimeError(f"plain dolfinx Newton did not converge at load step {k}")
        iterations.append(int(n))
        # each Krylov solve records its iterations + 1 residual norms (preonly: none; 1 each)
        recorded = len(ksp.getConvergenceHistory()) - before
        linear_iterations.append(recorded - int(n) if recorded else int(n))
    total = time.perf_counter() - t0
    return {"u": u.x.array.reshape(-1, 3).copy(), "iterations": iterations,
            "linear_iterations": linear_iterations, "total": total,
            "energy": mesh.comm.allreduce(fem.assemble_scalar(fem.form(snh_energy(u, E, nu))))}
