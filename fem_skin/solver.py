"""Newton on the total energy with PETSc SNES.

One place sets the PETSc options of a problem (below, with the reason for each). The default
line search ("backtracking") is ours, run in SNES's pre-check with PETSc's own set to "basic":
extra line-search filters may first shorten the step (contact's continuous collision checks plug
in here), then the step is halved until the energy is finite and decreases enough (Armijo on the
energy, the quantity Newton minimises). A non-finite energy is always rejected, so an inverting
step of a model undefined for J ≤ 0 never produces NaN. Near convergence the energy change drops
below round-off; there the full Newton step is accepted (PETSc's bt would stall on such steps and
report DIVERGED_LINE_SEARCH on an already converged state). A failed solve raises `SolverError` naming the reason,
the step and the residual history, and restores the state from before the solve.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from mpi4py import MPI
from petsc4py import PETSc

from fem_skin import compat
from fem_skin.problem import Problem

REASONS = {v: k for k, v in vars(PETSc.SNES.ConvergedReason).items() if isinstance(v, int)}
LINEAR_SOLVERS = ("mumps", "cg-gamg", "cg-hypre", "gmres-ilu")
METHODS = ("newtonls", "newtontr")
LINE_SEARCHES = ("backtracking", "bt", "l2", "cp", "basic")
MAX_HALVINGS = 40          # 2⁻⁴⁰ of the Newton step is ~1e-12: give up and report
ARMIJO = 1e-4              # sufficient decrease: Π(x + αd) ≤ Π(x) + ARMIJO·α·∇Π·d
ROUNDOFF = 1e-13           # |ΔΠ| below ROUNDOFF·|Π| is round-off: accept the step
ADAPTIVE_SWITCH = 1e-3     # adaptive projected Newton: exact tangent once ‖R‖ ≤ this·‖R₀‖

LineSearchFilter = Callable[[np.ndarray, np.ndarray], float]   # (u, du) -> admissible fraction


class SolverError(RuntimeError):
    def __init__(self, message: str, reason: str, step, residuals: list[float]):
        super().__init__(message)
        self.reason, self.step, self.residuals = reason, step, residuals


@dataclass
class SolverOptions:
    method: str = "newtonls"
    line_search: str = "backtracking"
    linear_solver: str = "mumps"
    rtol: float = 1e-9
    atol: float = 1e-10
    stol: float = 1e-14
    max_iterations: int = 50
    # True: always project element Hessians to PSD; False: exact tangent; "adaptive": project
    # while far from the solution (‖R‖ > ADAPTIVE_SWITCH·‖R₀‖), then exact Newton for quadratic
    # convergence (projection alone converges linearly where elements stay indefinite at the
    # solution, e.g. activated muscle).
    projected_newton: bool | str = "adaptive"
    # "abs" (λ → |λ|, default) or "clamp" (λ → max(λ, 0)). Clamping leaves the global tangent
    # singular when many elements share a negative mode (measured: activated muscle without
    # lateral expansion fails the first step; abs converges in 5 iterations).
    hessian_projection: str = "abs"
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
        problem.hessian_projection = opts.hessian_projection
        self.filters: list[LineSearchFilter] = []
        Solver._count += 1
        prefix = f"fem_skin_{Solver._count}_"
        self.snes = snes = PETSc.SNES().create(problem.comm)
        snes.setOptionsPrefix(prefix)
        po = PETSc.Options()
        self._option_keys = []          # released after the first solve (PETSc holds 512 at most)
        po[f"{prefix}snes_type"] = opts.method
        self.own_line_search = opts.method == "newtonls" and opts.line_search == "backtracking"
        if opts.method == "newtonls":
            # With an objective set, PETSc's bt tests decrease of the energy, not of ‖R‖.
            po[f"{prefix}snes_linesearch_type"] = "basic" if self.own_line_search else opts.line_search
        ksp_opts = {
            # Direct solve: robust for the indefinite tangents of large rotations.
            "mumps": {"ksp_type": "preonly", "pc_type": "lu", "pc_factor_mat_solver_type": "mumps"},
            # Algebraic multigrid for large 3D problems; rigid-body near-nullspace is set below.
            # SOR smoothing: GAMG's default Chebyshev smoother mis-estimates eigenvalues on
            # projected Hessians and CG stops with DIVERGED_INDEFINITE_PC (measured).
            "cg-gamg": {"ksp_type": "cg", "pc_type": "gamg", "ksp_rtol": 1e-10,
                        "mg_levels_ksp_type": "richardson", "mg_levels_pc_type": "sor"},
            "cg-hypre": {"ksp_type": "cg", "pc_type": "hypre", "pc_hypre_type": "boomeramg",
                         "ksp_rtol": 1e-10},
            "gmres-ilu": {"ksp_type": "gmres", "pc_type": "bjacobi", "ksp_rtol": 1e-10},
        }[opts.linear_solver]
        for k, v in {**ksp_opts, **opts.petsc_options}.items():
            po[f"{prefix}{k}"] = v
        self._option_keys = [f"{prefix}{k}" for k in ("snes_type", "snes_linesearch_type",
                                                      *ksp_opts, *opts.petsc_options)]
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
        # Factorisation / AMG set-up (PCSetUp) is logged apart from KSPSolve; count both.
        self._linear_events = [PETSc.Log.Event("KSPSolve"), PETSc.Log.Event("PCSetUp")]
        PETSc.Log.begin()

    # -- callbacks -----------------------------------------------------------------------------
    def _residual(self, snes, x, b):
        self.problem.set_state(x)
        self.problem.assemble_residual(x, b)

    def _jacobian(self, snes, x, A, P):
        self.problem.set_state(x)
        if self.options.projected_newton == "adaptive":
            r = self._residuals
            self.problem.projected_newton = not (r and r[-1] <= ADAPTIVE_SWITCH * r[0])
        self.problem.assemble_jacobian(A)

    def _objective(self, snes, x):
        self.problem.set_state(x)
        e = self.problem.energy()
        return e if math.isfinite(e) else math.inf

    def _monitor(self, snes, it, fnorm):
        self._residuals.append(float(fnorm))

    def _precheck(self, x, y):
        """y is the step PETSc will subtract (x_new = x − y). Shorten it in place."""
        u = x.getArray(readonly=True)
        d = -y.getArray(readonly=True)
        alpha = 1.0
        for f in self.filters:
            alpha = min(alpha, float(f(u, d)))
        alpha = self.problem.comm.allreduce(alpha, op=MPI.MIN)
        e0 = self._objective(self.snes, x)
        grad = self.snes.getFunction()[0]
        slope = -grad.dot(y)                     # ∇Π · d, d = −y
        if self.own_line_search and slope > 0:
            # Not a descent direction (indefinite exact tangent): go the other way.
            y.scale(-1.0)
            slope = -slope
        trial = x.duplicate()
        accepted = False
        for _ in range(MAX_HALVINGS):
            trial.waxpy(-alpha, y, x)
            e = self._objective(self.snes, trial)
            if math.isfinite(e):
                if not self.own_line_search:
                    accepted = True
                    break
                if e <= e0 + ARMIJO * alpha * slope or abs(e - e0) <= ROUNDOFF * max(abs(e0), 1e-300):
                    accepted = True
                    break
            alpha *= 0.5
        trial.destroy()
        if not accepted:
            # Stop SNES now (a zero step would otherwise spin until max_it).
            self._line_search_failed = True
            alpha = 0.0
            self.snes.setConvergedReason(PETSc.SNES.ConvergedReason.DIVERGED_LINE_SEARCH)
        if alpha != 1.0:
            y.scale(alpha)
        self.problem.set_state(x)
        return y

    def _release_options(self):
        """Drop this solver's entries from the global PETSc options database once SNES, KSP and
        the preconditioner (GAMG reads its level options at set-up) have consumed them; a
        process that builds many problems would otherwise hit PETSc's limit of 512 options."""
        po = PETSc.Options()
        for key in self._option_keys:
            if po.hasName(key):
                po.delValue(key)
        self._option_keys = []

    def _linear_time(self) -> float:
        return sum(ev.getPerfInfo()["time"] for ev in self._linear_events)

    # -- solve ---------------------------------------------------------------------------------
    def solve(self, step=None) -> SolveStats:
        p = self.problem
        p.timers.reset()
        self._residuals = []
        self._line_search_failed = False
        ksp_before = self._linear_time()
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
        self._release_options()
        reason = self.snes.getConvergedReason()
        name = REASONS.get(reason, str(reason))
        converged = reason > 0 and not self._line_search_failed
        if self._line_search_failed:
            name = "DIVERGED_LINE_SEARCH (no step of 2^-40 of the Newton step lowers the energy)"
        if converged:
            p.set_state(x)
        x.destroy()
        energy = p.energy() if converged else float("nan")
        total = time.perf_counter() - t0
        linear = self._linear_time() - ksp_before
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
