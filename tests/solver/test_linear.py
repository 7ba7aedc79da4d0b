"""The linear-solver levers of fem_skin.solver.linear: the AMG hierarchy kept across Newton
iterations and load steps. A kept hierarchy must give the Newton iterates of a fresh set-up at
every iteration (same iterations, same solution to the solver's tolerance), be set up again once
it no longer fits the tangent, and never turn a solvable system into a failed solve."""
from __future__ import annotations

import numpy as np
import pytest
from petsc4py import PETSc

from fem_skin.fem import compat
from fem_skin.fem.mesh import SimMesh, grid_box
from fem_skin.solver.newton import Solver
from fem_skin.solver.options import SolverOptions
from studies.bench.bench import LENGTH, STRETCH, _fem_skin_box, _lateral_error


def _stretch(mesh, steps: int, reuse: bool):
    """The bench's roller box to 1.5× in ``steps`` load steps, the hierarchy kept or set up at
    every Newton iteration."""
    p, end = _fem_skin_box(mesh)
    solver = Solver(p)
    assert solver.linear_solver == "cg-gamg" and solver.linear.reuse
    solver.linear.reuse = reuse
    stats = []
    for k in range(1, steps + 1):
        end.value = LENGTH * (STRETCH - 1) * k / steps
        stats.append(solver.solve(k))
    return p, stats


# (In one step to 1.5x the exact tangent turns indefinite and "auto" factorises instead.)
@pytest.mark.parametrize("n, steps", [((6, 3, 3), 3), ((8, 4, 4), 4), ((10, 5, 5), 2),
                                      ((12, 6, 6), 3)])
def test_a_kept_hierarchy_gives_the_newton_iterates_of_a_fresh_one(n, steps):
    mesh = SimMesh(grid_box(n, (LENGTH, 1.0, 1.0)))
    p_kept, kept = _stretch(mesh, steps, reuse=True)
    p_fresh, fresh = _stretch(mesh, steps, reuse=False)
    assert kept[-1].linear_solver == fresh[-1].linear_solver == "cg-gamg"
    assert [s.iterations for s in kept] == [s.iterations for s in fresh]
    u, u_ref = p_kept.u.x.array, p_fresh.u.x.array
    assert np.abs(u - u_ref).max() <= 1e-8 * np.abs(u_ref).max()
    assert _lateral_error(mesh, p_kept.u_blocks) < 1e-8
    # the lever is on: fewer set-ups than without it, which sets up every linear solve
    assert sum(s.preconditioner_setups for s in fresh) >= sum(s.iterations for s in fresh)
    assert sum(s.preconditioner_setups for s in kept) < sum(s.preconditioner_setups for s in fresh)
    assert kept[0].preconditioner_setups >= 1


def _system(n=(6, 3, 3)):
    """A tangent of the box (a stretched state), its KSP and a right-hand side."""
    mesh = SimMesh(grid_box(n, (LENGTH, 1.0, 1.0)))
    p, end = _fem_skin_box(mesh)
    end.value = 0.3
    solver = Solver(p)
    lin = solver.linear
    p.assemble_jacobian(p.A)
    lin.set_forcing(1e-10)
    rng = np.random.default_rng(3)
    r = p.A.createVecRight()
    r.setArray(rng.standard_normal(r.getLocalSize()))
    return p, lin, r


def _relative_residual(A: PETSc.Mat, d: PETSc.Vec, r: PETSc.Vec) -> float:
    """‖A d + r‖ / ‖r‖ (``LinearSolver.solve`` returns d = −A⁻¹ r)."""
    res = r.duplicate()
    A.mult(d, res)
    res.axpy(1.0, r)
    return res.norm() / r.norm()


def _scramble(A: PETSc.Mat, seed: int) -> None:
    """A ← D A D, D random in [1, 100]: symmetric positive definite still, but a matrix the
    hierarchy set up for A fits badly."""
    D = A.createVecRight()
    D.setArray(1.0 + 99.0 * np.random.default_rng(seed).random(D.getLocalSize()))
    A.diagonalScale(D, D)


def test_the_same_matrix_keeps_its_hierarchy_and_its_solution():
    p, lin, r = _system()
    d = r.duplicate()
    assert lin.solve(r, d) and lin.setups == 1
    n0, first = lin.iterations, d.copy()
    assert lin.solve(r, d) and lin.setups == 1          # kept: no second set-up
    assert lin.iterations == n0
    first.axpy(-1.0, d)
    assert first.norm() <= 1e-12 * d.norm()


def test_a_hierarchy_that_no_longer_fits_is_set_up_again():
    """After the matrix changed past what the kept hierarchy fits, the next solves set it up
    again (at once when the kept one fails, else at the next solve), and every solve solves the
    current matrix to its tolerance."""
    p, lin, r = _system()
    d = r.duplicate()
    assert lin.solve(r, d)
    _scramble(p.A, seed=0)
    for _ in range(2):
        assert lin.solve(r, d)
        assert _relative_residual(p.A, d, r) <= 1e-8
    assert lin.setups == 2


def test_a_kept_hierarchy_that_fails_is_retried_fresh_at_once():
    """A kept hierarchy whose CG cannot reach the tolerance within the scene's iteration limit
    (``ksp_max_it``) on a changed matrix: the same solve sets it up again and succeeds."""
    mesh = SimMesh(grid_box((6, 3, 3), (LENGTH, 1.0, 1.0)))
    p, end = _fem_skin_box(mesh)
    end.value = 0.3
    solver = Solver(p, SolverOptions(petsc_options={"ksp_max_it": 60}))
    lin = solver.linear
    p.assemble_jacobian(p.A)
    lin.set_forcing(1e-10)
    r = p.A.createVecRight()
    r.setArray(np.random.default_rng(3).standard_normal(r.getLocalSize()))
    d = r.duplicate()
    assert lin.solve(r, d) and lin.setups == 1
    _scramble(p.A, seed=1)
    assert lin.solve(r, d)
    assert lin.setups == 2
    assert _relative_residual(p.A, d, r) <= 1e-8
