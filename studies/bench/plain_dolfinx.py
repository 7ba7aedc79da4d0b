"""The reference the benchmarks measure fem_skin against: the same tet problem written the way a
dolfinx user would write it, with nothing of fem_skin in the solve.

The SNH box of ``studies.bench.bench`` (same mesh, same boundary conditions):
the energy in plain UFL, its residual by ``ufl.derivative``, ``fem.petsc.NonlinearProblem`` and
``dolfinx.nls.petsc.NewtonSolver`` with its defaults (exact Newton, full steps, residual
criterion with rtol 1e-9 and atol 1e-10) and PETSc's default LU (``preonly`` + ``lu``; MUMPS
under MPI, where PETSc's own LU is serial only). Each load step moves the boundary value and
lets Newton's first, linearised step carry it into the body (dolfinx's lifting).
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


def solve_snh_stretch(mesh: SimMesh, E: float, nu: float, length: float, stretch: float,
                      load_steps: int) -> dict:
    """Stretch the box along x to `stretch`·length on roller supports; returns the displacement
    blocks, Newton iterations per step and the solve time."""
    V = mesh.V
    u = fem.Function(V)
    v = ufl.TestFunction(V)
    mu, lam = lame(E, nu, 3)
    lam = lam + mu                                   # SNH reparameterisation (forms/snh.py)
    F = ufl.Identity(3) + ufl.grad(u)
    J = ufl.det(F)
    psi = mu / 2 * (ufl.tr(F.T * F) - 3) + lam / 2 * (J - 1 - mu / lam) ** 2
    # ufl.dx as a user writes it: UFL estimates degree 0 for this P1 integrand (one point, exact).
    residual = ufl.derivative(psi * ufl.dx, u, v)

    X, tol = mesh.X, 1e-9
    end = fem.Constant(mesh.msh, PETSc.ScalarType(0.0))

    def roller(component, blocks, value):
        dofs = (3 * blocks + component).astype(np.int32)
        return fem.dirichletbc(value, dofs, V.sub(component))

    zero = PETSc.ScalarType(0.0)
    bcs = [roller(0, np.flatnonzero(X[:, 0] < tol), zero),
           roller(0, np.flatnonzero(X[:, 0] > length - tol), end),
           roller(1, np.flatnonzero(X[:, 1] < tol), zero),
           roller(2, np.flatnonzero(X[:, 2] < tol), zero)]
    problem = NonlinearProblem(residual, u, bcs, **{compat.FORM_KEYS[0]: {}})
    solver = NewtonSolver(mesh.comm, problem)
    ksp = solver.krylov_solver
    ksp.setType("preonly")
    ksp.getPC().setType("lu")
    if mesh.comm.size > 1:
        ksp.getPC().setFactorSolverType("mumps")
    iterations = []
    t0 = time.perf_counter()
    for k in range(1, load_steps + 1):
        end.value = length * (stretch - 1) * k / load_steps
        n, converged = solver.solve(u)
        if not converged:
            raise RuntimeError(f"plain dolfinx Newton did not converge at load step {k}")
        iterations.append(int(n))
    return {"u": u.x.array.reshape(-1, 3).copy(), "iterations": iterations,
            "total": time.perf_counter() - t0}
