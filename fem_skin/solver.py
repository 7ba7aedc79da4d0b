"""Newton on the total energy with PETSc SNES.

One place sets the PETSc options of a problem (below, with the reason for each). Every trial
state the line search visits is filtered twice before it is used: extra line-search filters may
shorten the step (contact's continuous collision checks plug in here), and a finite-energy filter
halves the step until the energy is finite, so an inverting step of a model undefined for J ≤ 0
is rejected instead of producing NaN. A failed solve raises `SolverError` naming the reason,
the step and the residual history, and restores the state from before the solve.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from petsc4py import PETSc

from fem_skin import compat
from fem_skin.problem import Problem

REASONS = {v: k for k, v in vars(PETSc.SNES.ConvergedReason).items() if isinstance(v, int)}
LINEAR_SOLVERS = ("mumps", "cg-gamg", "cg-hypre", "gmres-ilu")
METHODS = ("newtonls", "newtontr")
LINE_SEARCHES = ("bt", "l2", "cp", "basic")
MAX_HALVINGS = 40          # finite-energy filter: 2⁻⁴⁰ of the Newton step is ~1e-12

LineSearchFilter = Callable[[np.ndarray, np.ndarray], float]   # (u, du) -> admissible fraction


class SolverError(RuntimeError):
    def __init__(self, message: str, reason: str, step, residuals: list[float]):
        super().__init__(message)
        self.reason, self.step, self.residuals = reason, step, residuals


@dataclass
class SolverOptions:
    method: str = "newtonls"
    line_search: str = "bt"
    linear_solver: str = "mumps"
    rtol: float = 1e-9
    atol: float = 1e-10
    stol: float = 1e-14
    max_iterations: int = 50
    projected_newton: bool = True    # robust default: exact SNH tangents go indefinite under large load steps
    petsc_options: dict = field(default_factory=dict)


@dataclass
class SolveStats:
    iterations: int
    converged: bool
    reason: str
    residual: float
    energy: float
    residuals: list
    time_assembly: float
    time_linear_solve: float
    time_springs: float
    time_total: float


class Solver:
    _count = 0

    def __init__(self, problem: Problem, options: SolverOptions | None = None):
        self.problem = problem
        self.options = opts = options or SolverOptions()
        self.filters: list[LineSearchFilter] = []
        Solver._count += 1
        prefix = f"fem_skin_{Solver._count}_"
        self.snes = snes = PETSc.SNES().create(problem.comm)
        snes.setOptionsPrefix(prefix)
        po = PETSc.Options()
        po[f"{prefix}snes_type"] = opts.method
        if opts.method == "newtonls":
            # bt tests sufficient decrease of the objective (the energy), not of ‖R‖.
            po[f"{prefix}snes_linesearch_type"] = opts.line_search
        ksp_opts = {
            # Direct solve: robust for the indefinite tangents of large rotations.
            "mumps": {"ksp_type": "preonly", "pc_type": "lu", "pc_factor_mat_solver_type": "mumps"},
            # Algebraic multigrid for large 3D problems; rigid-body near-nullspace is set below.
            "cg-gamg": {"ksp_type": "cg", "pc_type": "gamg", "ksp_rtol": 1e-10},
            "cg-hypre": {"ksp_type": "cg", "pc_type": "hypre", "pc_hypre_type": "boomeramg",
                         "ksp_rtol": 1e-10},
            "gmres-ilu": {"ksp_type": "gmres", "pc_type": "bjacobi", "ksp_rtol": 1e-10},
        }[opts.linear_solver]
        for k, v in {**ksp_opts, **opts.petsc_options}.items():
            po[f"{prefix}{k}"] = v
        snes.setTolerances(rtol=opts.rtol, atol=opts.atol, stol=opts.stol, max_it=opts.max_iterations)
        snes.setFunction(self._residual, problem.b)
        snes.setJacobian(self._jacobian, problem.A)
        snes.setObjective(self._objective)
        snes.setMonitor(self._monitor)
        if opts.method == "newtonls":
            snes.setLineSearchPreCheck(self._precheck)
        snes.setFromOptions()
        if opts.linear_solver.startswith("cg-"):
            problem.A.setNearNullSpace(_rigid_body_modes(problem))
        self._residuals: list[float] = []
        self._ksp_event = PETSc.Log.Event("KSPSolve")
        PETSc.Log.begin()

    # -- callbacks -----------------------------------------------------------------------------
    def _residual(self, snes, x, b):
        self.problem.set_state(x)
        self.problem.assemble_residual(x, b)

    def _jacobian(self, snes, x, A, P):
        self.problem.set_state(x)
        self.problem.assemble_jacobian(A)

    def _objective(self, snes, x):
        self.problem.set_state(x)
        e = self.problem.energy()
        return e if math.isfinite(e) else math.inf

    def _monitor(self, snes, it, fnorm):
        self._residuals.append(float(fnorm))

    def _precheck(self, x, y):
        """y is the step that will be subtracted (x_new = x − λ y). Shorten it in place."""
        u = x.getArray(readonly=True)
        dy = -y.getArray(readonly=True)
        alpha = 1.0
        for f in self.filters:
            alpha = min(alpha, float(f(u, dy)))
        comm = self.problem.comm
        alpha = comm.allreduce(alpha, op=__import__("mpi4py").MPI.MIN)
        trial = x.duplicate()
        for _ in range(MAX_HALVINGS):
            trial.waxpy(-alpha, y, x)
            if math.isfinite(self._objective(self.snes, trial)):
                break
            alpha *= 0.5
        trial.destroy()
        if alpha < 1.0:
            y.scale(alpha)
        self.problem.set_state(x)
        return y

    # -- solve ---------------------------------------------------------------------------------
    def solve(self, step=None) -> SolveStats:
        p = self.problem
        p.timers.reset()
        self._residuals = []
        ksp_before = self._ksp_event.getPerfInfo()["time"]
        t0 = time.perf_counter()
        u_vec = compat.petsc_vec(p.u)
        backup = u_vec.copy()
        p.refresh_fields()
        e0 = p.energy()
        if not math.isfinite(e0):
            cells = p.nonfinite_cells()
            raise SolverError(
                f"step {step}: the energy is not finite at the start state "
                f"(cells {_fmt_cells(cells)}); a model undefined for inverted elements "
                f"(J <= 0, e.g. 'neohookean') cannot start from this state",
                "NONFINITE_START", step, [])
        x = u_vec.copy()
        self.snes.solve(None, x)
        reason = self.snes.getConvergedReason()
        name = REASONS.get(reason, str(reason))
        converged = reason > 0
        if converged:
            p.set_state(x)
        x.destroy()
        energy = p.energy() if converged else float("nan")
        total = time.perf_counter() - t0
        linear = self._ksp_event.getPerfInfo()["time"] - ksp_before
        stats = SolveStats(self.snes.getIterationNumber(), converged, name,
                           self._residuals[-1] if self._residuals else float("nan"), energy,
                           list(self._residuals), p.timers.assembly, linear, p.timers.springs, total)
        if not converged:
            backup.copy(u_vec)
            p.u.x.scatter_forward()
            p.refresh_fields()
            hist = ", ".join(f"{r:.3e}" for r in self._residuals)
            raise SolverError(f"step {step}: Newton did not converge ({name}) after "
                              f"{stats.iterations} iterations; residual history [{hist}]; "
                              f"the state before the step was restored", name, step,
                              list(self._residuals))
        backup.destroy()
        return stats


def _fmt_cells(cells, n=10):
    cells = list(map(int, cells))
    return ", ".join(map(str, cells[:n])) + (f" … ({len(cells)} in all)" if len(cells) > n else "")


def _rigid_body_modes(problem: Problem) -> PETSc.NullSpace:
    """Six rigid-body modes of the P1 displacement space (near-nullspace for GAMG)."""
    X = problem.mesh.X[: problem.mesh.num_dofs_owned]
    vecs = []
    for i in range(6):
        v = compat.petsc_vec(problem.u).duplicate()
        a = np.zeros((len(X), 3))
        if i < 3:
            a[:, i] = 1.0
        else:
            axis = np.eye(3)[i - 3]
            a[:] = np.cross(axis, X)
        v.setArray(a.ravel())
        vecs.append(v)
    basis = [v for v in vecs]
    # Orthonormalise for PETSc.
    for i, v in enumerate(basis):
        for w in basis[:i]:
            v.axpy(-v.dot(w), w)
        v.normalize()
    return PETSc.NullSpace().create(vectors=basis, comm=problem.comm)
