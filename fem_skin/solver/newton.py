"""Newton on the total energy Π, with the boundary increment carried by the linearised step.

One solve (``Solver.solve``) takes the problem from its current state to equilibrium under the
current boundary values, loads and anchors; callers never move constrained dofs themselves.

**Boundary increments.** The residual's Dirichlet rows hold x − g (dolfinx's lifting) and the
tangent's Dirichlet rows are identity rows, so the first Newton step moves the constrained dofs
onto g and the whole body with them along the tangent (the linear predictor), instead of
crushing the outer element layer by moving the boundary alone. While the state is infeasible
(constrained dofs not yet at g) energies before and after a step are not comparable, so those
steps are accepted when their energy is finite (halved until it is); once feasible, Armijo on Π.
The lifting covers the compiled UFL tangent; element Hessians added in numpy (Python terms, the
SVD-frame models' elastic tangent) whose stencils touch a moving constrained dof are not lifted,
so there the increment reaches the body through the following iterations instead.

**Tangent.** ``projected_newton = "adaptive"`` (default): the exact tangent, plain Newton, as
long as its full step is accepted; after an exact step the line search had to shorten, the next
tangent has its indefinite element Hessians projected to PSD (|λ|, ``hessian_projection``), and
after a projected step taken in full, exact again. An exact tangent whose solution is not a
descent direction (or whose linear solve fails) is replaced by the projected one in that same
iteration; if even that is no descent direction the step is the steepest descent −∇Π. ``True``
projects every iteration, ``False`` keeps the exact tangent except for that fallback.

**Line search** (``line_search = "backtracking"``, default). Per iteration:

1. the admissible fraction α₀ = min(1, f(u, du) for every filter f), reduced MIN over ranks;
2. α = α₀, halved while Π(x + α d) is not finite, or (feasible state only) fails Armijo
   Π(x + α d) ≤ Π(x) + 10⁻⁴ α ∇Π·d. Where Π cannot resolve the change (|ΔΠ| within round-off of
   the energy scale max(|Π|, Σ E|Ω|)) a step that lowers ‖R‖ is accepted instead;
3. no step is ever longer than α₀ d, infeasible states included. ``"basic"`` skips Armijo (full
   steps unless the energy is not finite or a filter shortens them).

**Line-search filters** (``add_line_search_filter(f)``; contact's continuous collision check):
``f(u, du)`` gets two local arrays in the layout of ``problem.u.x.array`` (owned then ghost dofs,
3 per vertex; ``reshape(-1, 3)`` for blocks): the current displacement and the full Newton step,
both read-only and ghost-updated. It returns the largest admissible fraction in (0, 1] of du;
fractions are combined with min, then MIN across ranks, before the first energy evaluation. A
fraction ≤ 0 stops the solve (DIVERGED_FILTER).

**Convergence** needs a feasible state and one of (``SolveStats.stop``):

- ``"residual"``: ‖R_free‖ ≤ max(rtol·R_ref, atol·f_scale), R_free the residual on unconstrained
  dofs, R_ref its largest norm while the boundary increment is being applied (at the start it
  includes the lifting J_fb·(g − x_b): the load of this solve in force units), f_scale = min(1,
  mean tangent diagonal × mean element size), a typical nodal force: a stiffness scale as small
  as E = 1e-300 cannot pass for convergence;
- ``"update"``: after a full, exact Newton step δ from a feasible state, ‖R_free‖ ≤
  update_rtol·R_ref (default update_rtol = 10·rtol) and the next Newton update predicted
  without solving, ‖δ_next‖ ≈ ‖δ‖·‖R_free‖/‖R_free,prev‖ (the last step's compliance along the
  residual; on the bench box it matches the true next update to 1 %), at most update_rtol·‖u‖:
  the state is then about that close to the solution, which the residual alone does not tell
  (at a degenerate minimum it falls far faster than the error). It saves the last solve of a
  load step (bench box: 4 + 3 + 3 solves as dolfinx's NewtonSolver, instead of 4 + 4 + 4).
  Measured on the raccoon (36 frames, rtol 1e-7): a residual bound of √rtol instead drifted u by
  2e-2 against the residual criterion alone; with update_rtol it is 3e-6 (117 iterations, 128);
- ``"step"``: a relative step below stol.

**Linear solver** ``"auto"`` (default) picks by problem (see ``choose_linear_solver``); the
choice and its reason are in ``SolveStats``. The matrix keeps its sparsity, so PETSc reuses the
symbolic factorisation / preconditioner structure between iterations and frames.

``method = "newtontr"`` and the PETSc line searches (bt, l2, cp) run in PETSc SNES from the
boundary values applied to the state (no filters with the trust region).

A failed solve raises ``SolverError`` (reason, step, residual history) and restores the state.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from mpi4py import MPI
from petsc4py import PETSc

from fem_skin.fem import compat
from fem_skin.fem.problem import Problem

LINEAR_SOLVERS = ("auto", "mumps", "mumps-cholesky", "cg-gamg", "cg-hypre", "gmres-ilu")
METHODS = ("newtonls", "newtontr")
LINE_SEARCHES = ("backtracking", "bt", "l2", "cp", "basic")
PETSC_LINE_SEARCHES = ("bt", "l2", "cp")
STOPS = {"CONVERGED": "residual", "CONVERGED_UPDATE": "update", "CONVERGED_SNORM_RELATIVE": "step",
         "CONVERGED_FNORM_RELATIVE": "residual", "CONVERGED_FNORM_ABS": "residual"}   # own, SNES
MAX_HALVINGS = 40          # 2⁻⁴⁰ of the Newton step is ~1e-12: give up and report
ARMIJO = 1e-4              # sufficient decrease: Π(x + αd) ≤ Π(x) + ARMIJO·α·∇Π·d
ROUNDOFF = 1e-10           # |ΔΠ| ≤ ROUNDOFF·energy scale: Π cannot tell, ask ‖R‖
NEAR_INCOMPRESSIBLE = 0.499
# Eisenstat-Walker forcing (see _forcing). EW_MAX 1e-8: at 1e-6 the inexact last step moved the
# iterate the "update" criterion stops at (bench box error 1.551e-9; 1.543e-9 at 1e-8, LU 1.544e-9).
EW_FIRST, EW_GAMMA, EW_MAX = 1e-10, 1e-4, 1e-8
KSP_RTOL_FLOOR = 1e-12

LineSearchFilter = Callable[[np.ndarray, np.ndarray], float]   # (u, du) -> admissible fraction

KSP_OPTIONS = {
    # Direct LU: robust for any tangent.
    "mumps": {"ksp_type": "preonly", "pc_type": "lu", "pc_factor_mat_solver_type": "mumps"},
    # Symmetric indefinite LDLᵀ (MUMPS sym = 2): half the factor of LU; every tangent here is a
    # Hessian, hence symmetric (the Dirichlet rows and columns are both zeroed).
    "mumps-cholesky": {"ksp_type": "preonly", "pc_type": "cholesky",
                       "pc_factor_mat_solver_type": "mumps"},
    # Smoothed-aggregation AMG with the rigid-body near-nullspace (set below), GAMG's own
    # Chebyshev/Jacobi smoothing (SOR hits zero pivots in the coarse levels' inode blocks of a
    # 8.7k-tet box), the aggregation reused between Newton iterations (same graph).
    # Eisenstat-Walker tolerances refer to the true residual: unpreconditioned norm.
    "cg-gamg": {"ksp_type": "cg", "pc_type": "gamg", "ksp_rtol": 1e-10,
                "ksp_norm_type": "unpreconditioned",
                "pc_gamg_reuse_interpolation": "true"},
    "cg-hypre": {"ksp_type": "cg", "pc_type": "hypre", "pc_hypre_type": "boomeramg",
                 "ksp_rtol": 1e-10, "ksp_norm_type": "unpreconditioned"},
    # Block-Jacobi ILU(0) GMRES: the skin tangent is spring-dominated (diagonally strong) but can
    # be indefinite, which rules out CG and AMG (CG+GAMG fails at the raccoon's frame 0).
    # ILU(1) per block: on the raccoon the linear solve per frame is 0.090 s against ILU(0)'s
    # 0.113 at 19k triangles and 1.03 against 1.55 s at 80k (ILU(2) no better, ILU(3), RCM
    # ordering, BiCGStab, GAMG, BoomerAMG and MUMPS LU all slower: 2026-12-18, quiet machine).
    "gmres-ilu": {"ksp_type": "gmres", "pc_type": "bjacobi", "sub_pc_type": "ilu",
                  "sub_pc_factor_levels": 1, "ksp_rtol": 1e-10, "ksp_pc_side": "right"},
}


class SolverError(RuntimeError):
    def __init__(self, message: str, reason: str, step, residuals: list[float]):
        super().__init__(message)
        self.reason, self.step, self.residuals = reason, step, residuals


@dataclass
class SolverOptions:
    method: str = "newtonls"
    line_search: str = "backtracking"
    linear_solver: str = "auto"
    rtol: float = 1e-9
    atol: float = 1e-10
    stol: float = 1e-14
    update_rtol: float | None = None    # the "update" criterion (on R and on ‖u‖); None: 10·rtol
    max_iterations: int = 50
    # "adaptive" (exact while full steps are accepted, projected after a shortened one), True
    # (always projected), False (exact; projected only where the exact step is no descent).
    projected_newton: bool | str = "adaptive"
    # "abs" (λ → |λ|, default) or "clamp" (λ → max(λ, 0)). Clamping leaves the global tangent
    # singular when many elements share a negative mode (measured: activated muscle without
    # lateral expansion fails the first step; abs converges in 5 iterations).
    hessian_projection: str = "abs"
    petsc_options: dict = field(default_factory=dict)

    def __post_init__(self):
        for key, allowed in (("method", METHODS), ("line_search", LINE_SEARCHES),
                             ("linear_solver", LINEAR_SOLVERS),
                             ("hessian_projection", ("abs", "clamp"))):
            if getattr(self, key) not in allowed:
                raise ValueError(f"solver.{key} = {getattr(self, key)!r}: expected one of "
                                 f"{', '.join(map(repr, allowed))}")
        if self.projected_newton not in (True, False, "adaptive"):
            raise ValueError(f"solver.projected_newton = {self.projected_newton!r}: expected "
                             "true, false or 'adaptive'")
        if not isinstance(self.petsc_options, dict):
            raise ValueError("solver.petsc_options must be a table of PETSc option = value")
        for k, v in self.petsc_options.items():
            if isinstance(v, (dict, list, tuple)):
                raise ValueError(f"solver.petsc_options.{k}: PETSc options are flat "
                                 f"(name = value), not nested tables or lists")
            if not isinstance(k, str) or not k or k.startswith("-") or " " in k:
                raise ValueError(f"solver.petsc_options: {k!r} is not a PETSc option name "
                                 "(write it without the leading '-')")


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
    linear_solver: str = ""
    linear_solver_reason: str = ""
    projected_iterations: int = 0       # iterations whose tangent had projected element Hessians
    line_search_cuts: int = 0           # step halvings over the solve
    stop: str = ""                      # the criterion that ended it: residual, update, step


def choose_linear_solver(problem: Problem, requested: str) -> tuple[str, str]:
    """(linear solver, why) for ``linear_solver = requested``."""
    if requested != "auto":
        return requested, "set in the scene (solver.linear_solver)"
    dofs = 3 * problem.mesh.V.dofmap.index_map.size_global
    if problem.mesh.dim == 2:
        return "gmres-ilu", ("membrane (skin) tangent: spring-dominated, possibly indefinite; "
                             "ILU(1)-preconditioned GMRES (raccoon linear solve per frame: 0.09 s at "
                             "19k triangles; at 80k 1.0 s vs MUMPS LU 5.6 s; CG+GAMG fails)")
    return "cg-gamg", (f"tets ({dofs} dofs): CG + smoothed-aggregation AMG with rigid-body "
                       "modes, 4-5x cheaper than a direct factorisation already at 5.7k dofs "
                       "(0.055 s vs 0.25 s) and linear in size; switches to MUMPS LDLᵀ if an "
                       "exact tangent is indefinite")


class Solver:
    _count = 0

    def __init__(self, problem: Problem, options: SolverOptions | None = None):
        self.problem = problem
        self.options = opts = options or SolverOptions()
        problem.hessian_projection = opts.hessian_projection
        self.filters: list[LineSearchFilter] = []
        self.linear_solver, self.linear_solver_reason = choose_linear_solver(problem, opts.linear_solver)
        Solver._count += 1
        self._prefix = prefix = f"fem_skin_{Solver._count}_"
        self._petsc = opts.method == "newtontr" or opts.line_search in PETSC_LINE_SEARCHES
        ksp_opts = {**KSP_OPTIONS[self.linear_solver], **opts.petsc_options}
        po = self._insert_options(ksp_opts)
        try:
            if self._petsc:
                self.snes = self._make_snes(po)
                self.ksp = self.snes.getKSP()
            else:
                self.ksp = self._make_ksp()
        except PETSc.Error as e:
            self._release_options()
            raise ValueError(f"solver.petsc_options / linear_solver: PETSc refused the options "
                             f"{_fmt_options(ksp_opts)} (PETSc error {e.ierr}: "
                             f"{_petsc_message(e)})") from None
        if self.linear_solver.startswith("cg-"):
            problem.A.setNearNullSpace(_rigid_body_modes(problem))
        # Krylov solvers get Eisenstat-Walker tolerances unless the scene fixes ksp_rtol.
        self._krylov = (self.ksp.getType() != "preonly" and "ksp_rtol" not in opts.petsc_options
                        and not self._petsc)
        self._force_scale = None

    def new_frame(self) -> None:
        """Forget the one piece of set-up a resumed run could not rebuild from a checkpoint: the
        AMG aggregation, which GAMG reuses from the first tangent it saw (kept across frames it
        drifts u by 1e-13 against a resumed run, measured on a box), by a new KSP for GAMG.
        Everything else stays: the matrix and its sparsity, the near-nullspace, the KSP of the
        other solvers and their symbolic factorisation (a function of the sparsity alone); ILU,
        hypre and numeric factorisations are rebuilt from each tangent anyway. The frame loop
        calls this before every frame, so the kept solver computes what a new one would."""
        if self._petsc or self.ksp.getPC().getType() != "gamg":
            return
        # A new KSP: PCReset keeps enough of GAMG to differ from a new one by 4e-15 in u.
        self._insert_options({**KSP_OPTIONS[self.linear_solver], **self.options.petsc_options})
        self.ksp.destroy()
        self.ksp = self._make_ksp()

    def _insert_options(self, ksp_opts: dict) -> PETSc.Options:
        """This solver's options into PETSc's database, under its prefix, until the next solve
        has set up the KSP (``_release_options``)."""
        po = PETSc.Options()
        for k, v in ksp_opts.items():
            po[f"{self._prefix}{k}"] = v
        self._option_keys = [f"{self._prefix}{k}" for k in ksp_opts]
        return po

    def _make_ksp(self) -> PETSc.KSP:
        ksp = PETSc.KSP().create(self.problem.comm)
        ksp.setOptionsPrefix(self._prefix)
        ksp.setOperators(self.problem.A)
        ksp.setFromOptions()
        return ksp

    def add_line_search_filter(self, f: LineSearchFilter) -> None:
        """Register f(u, du) -> admissible fraction of du in (0, 1] (see the module docstring)."""
        if self._petsc and self.options.method == "newtontr":
            raise ValueError("line-search filters need solver.method = 'newtonls' (the trust "
                             "region takes no step fractions)")
        self.filters.append(f)

    # -- solve ---------------------------------------------------------------------------------
    def solve(self, step=None) -> SolveStats:
        p = self.problem
        p.timers.reset()
        t0 = time.perf_counter()
        self._t_linear = 0.0
        self._n_projected = self._n_cuts = 0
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
        try:
            if self._petsc:
                it, ok, reason, residuals = self._solve_snes()
            else:
                it, ok, reason, residuals = self._newton(e0)
        finally:
            self._release_options()
        energy = p.energy() if ok else float("nan")
        stats = SolveStats(it, ok, reason, residuals[-1] if residuals else float("nan"), energy,
                           list(residuals), p.timers.assembly, self._t_linear, p.timers.springs,
                           time.perf_counter() - t0, self.linear_solver, self.linear_solver_reason,
                           self._n_projected, self._n_cuts, STOPS.get(reason, ""))
        if not ok:
            backup.copy(u_vec)
            p.u.x.scatter_forward()
            p.refresh_fields()
            hist = ", ".join(f"{r:.3e}" for r in residuals)
            raise SolverError(f"step {step}: Newton did not converge ({reason}) after "
                              f"{it} iterations; residual history [{hist}]; the state before "
                              f"the step was restored{self._hint()}", reason, step,
                              list(residuals))
        backup.destroy()
        return stats

    def _hint(self) -> str:
        nu = max((m.poisson_ratio for m in self.problem.materials), default=0.0)
        if nu >= NEAR_INCOMPRESSIBLE:
            return (f". A Poisson ratio of {nu} is nearly incompressible: linear tets lock and "
                    f"the tangent's condition number grows like 1/(1 - 2ν); use ν <= "
                    f"{NEAR_INCOMPRESSIBLE} (e.g. 0.49) or apply the load in more steps")
        return ""

    # -- own Newton ----------------------------------------------------------------------------
    def _newton(self, e0: float):
        p, opts = self.problem, self.options
        x = compat.petsc_vec(p.u).copy()
        d, trial = x.duplicate(), x.duplicate()
        r = p.b
        self._assemble_residual(x)
        mode = opts.projected_newton
        project_next = mode is True
        residuals, r_ref = [], None
        self._free_history = []
        e = e0
        newton_step = None          # (‖δ‖, ‖R_free‖ before it) of a full exact feasible step
        update_rtol = opts.update_rtol if opts.update_rtol is not None else 10.0 * opts.rtol
        for it in range(opts.max_iterations + 1):
            feasible = self._bc_gap(x) <= self._bc_tol
            r_free = self._free_norm(r)
            residuals.append(self._free_norm(r, slice(None)))
            if r_ref is None:
                # The load this solve applies, in force units: on free rows the residual at the
                # start includes the lifting J_fb·(g − x_b) of the boundary increment.
                r_ref = r_free
            if not feasible:
                r_ref = max(r_ref, r_free)
            self._free_history.append(r_free)
            if feasible and self._converged(r_free, r_ref):
                return it, True, "CONVERGED", residuals
            if (feasible and newton_step is not None and r_free < newton_step[1]
                    and r_free <= update_rtol * r_ref):
                # the next update, predicted from this residual and the last step's compliance
                predicted = newton_step[0] * r_free / newton_step[1]
                if predicted <= update_rtol * x.norm():
                    return it, True, "CONVERGED_UPDATE", residuals
            newton_step = None
            if it == opts.max_iterations:
                return it, False, "DIVERGED_MAX_IT", residuals
            projected = project_next
            eta = self._forcing(residuals, r_ref)
            ok, slope = self._direction(d, r, projected, eta)
            descent = ok and (not feasible or slope < 0)
            if not descent and not projected:
                projected = True
                ok, slope = self._direction(d, r, projected, eta)
                descent = ok and (not feasible or slope < 0)
            if not ok:
                return it, False, f"DIVERGED_LINEAR_SOLVE ({self._ksp_reason()})", residuals
            # Constrained rows of the step exactly g − x_b: a Krylov solve leaves them off by its
            # tolerance, which would move a feasible state off g (and out of the energy tests).
            compat.fpetsc.set_bc(d, p.bcs, x)
            if projected:
                self._n_projected += 1
            newton_step = (d.norm(), r_free) if feasible and descent and not projected else None
            if not descent:
                # Even the projected tangent gives no descent (a Python term's indefinite
                # Hessian, or round-off): steepest descent, scaled to the Newton step's length.
                scale = d.norm() / max(r.norm(), 1e-300)
                r.copy(d)
                d.scale(-scale)
                slope = -scale * r.dot(r)
            alpha_max = self._filter_fraction(x, d)
            if not alpha_max > 0.0:
                return it, False, "DIVERGED_FILTER (a line-search filter admits no step)", residuals
            alpha, e_new, have_r = self._line_search(x, d, trial, e, slope, feasible, alpha_max,
                                                     r_free)
            if alpha == 0.0:
                return it, False, ("DIVERGED_LINE_SEARCH (no step of 2^-40 of the Newton step "
                                   "lowers the energy)" if feasible else
                                   "DIVERGED_NONFINITE (every step fraction from the boundary "
                                   "increment gives a non-finite energy)"), residuals
            trial.copy(x)                             # the problem's state is x already
            if alpha < 1.0:
                newton_step = None                    # a shortened step: no Newton model
            if not feasible and alpha == 1.0:
                compat.fpetsc.set_bc(x, p.bcs)        # exactly on g (round-off of x + (g − x))
                p.set_state(x)
                have_r = False
            e = e_new
            if mode == "adaptive":
                project_next = alpha < alpha_max
            if not have_r:
                self._assemble_residual(x)
            if feasible and alpha * d.norm() <= opts.stol * x.norm():
                residuals.append(self._free_norm(r, slice(None)))
                return it + 1, True, "CONVERGED_SNORM_RELATIVE", residuals
        return opts.max_iterations, False, "DIVERGED_MAX_IT", residuals

    def _converged(self, r_free: float, r_ref: float) -> bool:
        opts = self.options
        # atol is absolute for problems whose typical nodal force is 1 or more, and shrinks with
        # it below (an absolute 1e-10 would accept the start state of an E = 1e-300 body).
        if r_free <= opts.rtol * r_ref:
            return True
        return r_free <= opts.atol and r_free <= opts.atol * min(1.0, self._nodal_force_scale())

    def _forcing(self, residuals: list, r_ref: float) -> float:
        """Relative tolerance of an iterative linear solve (Eisenstat & Walker 1996, choice 2):
        loose far from the solution, tight as Newton converges quadratically, never tighter than
        the nonlinear target needs. Direct solvers ignore it."""
        if not self._krylov:
            return 0.0
        target = self.options.rtol * r_ref / max(residuals[-1], 1e-300)
        eta = EW_FIRST if len(residuals) < 2 else \
            EW_GAMMA * (residuals[-1] / max(residuals[-2], 1e-300)) ** 2
        return float(np.clip(eta, max(KSP_RTOL_FLOOR, 0.1 * target), EW_MAX))

    def _direction(self, d, r, projected: bool, eta: float = 0.0):
        """Solve J d = −R with the exact or projected tangent; (solved, ∇Π·d)."""
        p = self.problem
        p.assemble_jacobian(p.A, projected=projected)
        if self._force_scale is None:
            self._force_scale = self._diag_force_scale()
        if self._krylov:
            self.ksp.setTolerances(rtol=eta)
        t0 = time.perf_counter()
        r.scale(-1.0)
        try:
            self.ksp.solve(r, d)
            ok = self.ksp.getConvergedReason() > 0
        except PETSc.Error:
            ok = False
        finally:
            r.scale(-1.0)
        self._t_linear += time.perf_counter() - t0
        ok = ok and math.isfinite(d.norm())
        if not ok and not projected and self._may_switch_to_direct():
            return self._direction(d, r, projected)
        return ok, (r.dot(d) if ok else math.nan)

    def _may_switch_to_direct(self) -> bool:
        """"auto" picked CG and an exact tangent was indefinite (CG breaks down): from now on
        this solver factorises (LDLᵀ handles indefinite tangents; projecting every such
        iteration would converge only linearly where elements stay indefinite, e.g. active
        muscle)."""
        if self.options.linear_solver != "auto" or not self.linear_solver.startswith("cg-"):
            return False
        reason = self._ksp_reason()
        self.linear_solver = "mumps-cholesky"
        self.linear_solver_reason += f"; switched to mumps-cholesky: {reason} on an exact tangent"
        self.ksp.setType("preonly")
        pc = self.ksp.getPC()
        pc.setType("cholesky")
        pc.setFactorSolverType("mumps")
        self.ksp.setOperators(self.problem.A)
        self._krylov = False
        return True

    def _line_search(self, x, d, trial, e0, slope, feasible, alpha, r_free):
        """(accepted fraction or 0, energy there, whether p.b already holds the residual there)."""
        p, opts = self.problem, self.options
        armijo = feasible and opts.line_search == "backtracking"
        for _ in range(MAX_HALVINGS):
            trial.waxpy(alpha, d, x)
            p.set_state(trial)
            e = p.energy()
            if math.isfinite(e):
                if not armijo or e <= e0 + ARMIJO * alpha * slope:
                    return alpha, e, False
                if abs(e - e0) <= ROUNDOFF * max(abs(e0), abs(e), p.energy_scale):
                    # Π cannot resolve this step: accept it if it lowers the residual.
                    self._assemble_residual(trial)
                    if self._free_norm(p.b) < r_free:
                        return alpha, e, True
            alpha *= 0.5
            self._n_cuts += 1
        p.set_state(x)
        self._assemble_residual(x)
        return 0.0, e0, True

    def _filter_fraction(self, x, d) -> float:
        if not self.filters:
            return 1.0
        d.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)
        alpha = 1.0
        with x.localForm() as xl, d.localForm() as dl:
            u_loc, du_loc = xl.getArray(readonly=True), dl.getArray(readonly=True)
            for f in self.filters:
                alpha = min(alpha, float(f(u_loc, du_loc)))
        alpha = self.problem.comm.allreduce(alpha if math.isfinite(alpha) else 0.0, op=MPI.MIN)
        return alpha

    # -- helpers -------------------------------------------------------------------------------
    def _assemble_residual(self, x):
        self.problem.assemble_residual(x, self.problem.b)

    def _free_norm(self, r, rows=None) -> float:
        """‖R‖ over unconstrained dofs (all dofs with ``rows=slice(None)``), scaled so that tiny
        forces (E = 1e-300) do not underflow when squared."""
        comm = self.problem.comm
        free = r.getArray(readonly=True)[self.problem.free_owned if rows is None else rows]
        big = comm.allreduce(float(np.abs(free).max(initial=0.0)), op=MPI.MAX)
        if big == 0.0 or not math.isfinite(big):
            return big
        scaled = free / big
        return big * math.sqrt(comm.allreduce(float(scaled @ scaled), op=MPI.SUM))

    def _bc_gap(self, x) -> float:
        """max |x − g| over the constrained dofs."""
        tmp = x.copy()
        compat.fpetsc.set_bc(tmp, self.problem.bcs)
        tmp.axpy(-1.0, x)
        gap = tmp.norm(PETSc.NormType.INFINITY)
        tmp.destroy()
        return gap

    @property
    def _bc_tol(self) -> float:
        return 1e-13 * max(1.0, float(np.ptp(self.problem.mesh.X, axis=0).max()))

    def _diag_force_scale(self) -> float:
        """Mean |tangent diagonal| over unconstrained dofs × mean element size: a typical
        nodal force, the unit of atol."""
        p = self.problem
        diag = p.A.getDiagonal()
        vals = np.abs(diag.getArray(readonly=True)[p.free_owned])
        diag.destroy()
        comm = p.comm
        n = comm.allreduce(len(vals), op=MPI.SUM)
        mean_diag = comm.allreduce(float(vals.sum()), op=MPI.SUM) / max(n, 1)
        own = p.cellkin.measure[: p.mesh.num_cells_owned]
        size = comm.allreduce(float((own ** (1.0 / p.mesh.dim)).sum()), op=MPI.SUM) / \
            max(comm.allreduce(len(own), op=MPI.SUM), 1)
        return mean_diag * size

    def _nodal_force_scale(self) -> float:
        if self._force_scale is None:
            self.problem.assemble_jacobian(self.problem.A)
            self._force_scale = self._diag_force_scale()
        return self._force_scale

    def _ksp_reason(self) -> str:
        code = self.ksp.getConvergedReason()
        names = {v: k for k, v in vars(PETSc.KSP.ConvergedReason).items() if isinstance(v, int)}
        return f"{self.linear_solver}: {names.get(code, code)}"

    def _release_options(self):
        """Drop this solver's entries from the global PETSc options database once KSP and the
        preconditioner (GAMG reads its level options at set-up) have consumed them; a process
        that builds many problems would otherwise hit PETSc's limit of 512 options."""
        po = PETSc.Options()
        for key in self._option_keys:
            if po.hasName(key):
                po.delValue(key)
        self._option_keys = []

    # -- PETSc SNES (trust region, PETSc's line searches) ---------------------------------------
    def _make_snes(self, po):
        p, opts = self.problem, self.options
        snes = PETSc.SNES().create(p.comm)
        snes.setOptionsPrefix(self._prefix)
        po[f"{self._prefix}snes_type"] = opts.method
        self._option_keys.append(f"{self._prefix}snes_type")
        if opts.method == "newtonls":
            # With an objective set, PETSc's bt tests decrease of the energy, not of ‖R‖.
            po[f"{self._prefix}snes_linesearch_type"] = opts.line_search
            self._option_keys.append(f"{self._prefix}snes_linesearch_type")
            snes.setLineSearchPreCheck(self._snes_precheck)
        snes.setTolerances(rtol=opts.rtol, atol=opts.atol, stol=opts.stol,
                           max_it=opts.max_iterations)
        snes.setFunction(lambda s, x, b: (p.set_state(x), p.assemble_residual(x, b)), p.b)
        snes.setJacobian(self._snes_jacobian, p.A)
        if opts.method == "newtonls":
            # Not for the trust region: PETSc >= 3.21 then judges its steps by the energy,
            # whose change near the solution is below roundoff, and ends in DIVERGED_TR_DELTA
            # at 1e-10; older PETSc ignores the objective there and judges by ‖R‖ (as now).
            snes.setObjective(self._snes_objective)
        snes.setMonitor(lambda s, it, fnorm: self._snes_residuals.append(float(fnorm)))
        snes.setFromOptions()
        return snes

    def _snes_jacobian(self, snes, x, A, P):
        p = self.problem
        p.set_state(x)
        mode = self.options.projected_newton
        r = self._snes_residuals
        projected = mode is True or (mode == "adaptive" and not (r and r[-1] <= 1e-3 * r[0]))
        self._n_projected += projected
        p.assemble_jacobian(A, projected=projected)

    def _snes_objective(self, snes, x):
        self.problem.set_state(x)
        e = self.problem.energy()
        return e if math.isfinite(e) else math.inf

    def _snes_precheck(self, x, y):
        """PETSc will step x − y: shorten y to the filters' admissible fraction."""
        d = x.duplicate()
        y.copy(d)
        d.scale(-1.0)
        alpha = self._filter_fraction(x, d)
        d.destroy()
        if alpha < 1.0:
            y.scale(max(alpha, 0.0))
        self.problem.set_state(x)
        return y

    def _solve_snes(self):
        p = self.problem
        p.apply_bcs_to_state()
        self._snes_residuals = []
        x = compat.petsc_vec(p.u).copy()
        t0 = time.perf_counter()
        self.snes.solve(None, x)
        self._t_linear += time.perf_counter() - t0 - p.timers.assembly - p.timers.springs
        reason = self.snes.getConvergedReason()
        names = {v: k for k, v in vars(PETSc.SNES.ConvergedReason).items() if isinstance(v, int)}
        ok = reason > 0
        if ok:
            p.set_state(x)
        x.destroy()
        return self.snes.getIterationNumber(), ok, names.get(reason, str(reason)), self._snes_residuals


def _fmt_cells(cells, n=10):
    cells = list(map(int, cells))
    return ", ".join(map(str, cells[:n])) + (f" … ({len(cells)} in all)" if len(cells) > n else "")


def _fmt_options(opts: dict) -> str:
    return ", ".join(f"{k} = {v!r}" for k, v in opts.items())


def _petsc_message(err: PETSc.Error) -> str:
    return {86: "unknown type name", 56: "no support for this operation",
            62: "invalid argument", 63: "argument out of range"}.get(err.ierr, "see PETSc's message above")


def _rigid_body_modes(problem: Problem) -> PETSc.NullSpace:
    """Six rigid-body modes of the P1 displacement space (near-nullspace for AMG)."""
    coords = compat.petsc_vec(problem.u).duplicate()
    coords.setBlockSize(3)
    coords.setArray(problem.mesh.X[: problem.mesh.num_dofs_owned].ravel())
    return PETSc.NullSpace().createRigidBody(coords)
