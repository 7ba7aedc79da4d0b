"""Newton on the total energy Π, with the boundary increment carried by the linearised step.

One solve (``Solver.solve``) takes the problem from its current state to equilibrium under the
current boundary values, loads and anchors; callers never move constrained dofs themselves.
This module holds our Newton: its tangent, line search, convergence tests and the forcing of
iterative linear solves. Elsewhere in ``fem_skin.solver``: the options and their lists of choices
(``options.py``), the linear-solver policy (``linear.py``: which KSP, its PETSc options, the
kept AMG hierarchy, the switch to a factorisation), the PETSc SNES path (``snes.py``: ``method = "newtontr"`` and the
line searches bt, l2, cp, from the boundary values applied to the state, no filters with the
trust region).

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
4. with prescribed motions only (``Solver.expand``): a full projected step that lowered Π by at
   least 0.9 of ∇Π·d (a quadratic model's own step: 1/2) comes from a tangent far stiffer than Π
   along d, so 2d, 4d, … (up to 16d, each admitted by the filters in full) are tried while Π
   keeps falling that steeply, and the best is taken.

**Line-search filters** (``add_line_search_filter(f)``; contact's continuous collision check):
``f(u, du)`` gets two local arrays in the layout of ``problem.u.x.array`` (owned then ghost dofs,
3 per vertex; ``reshape(-1, 3)`` for blocks): the current displacement and the full Newton step,
both read-only and ghost-updated. It returns the largest admissible fraction in (0, 1] of du;
fractions are combined with min, then MIN across ranks, before the first energy evaluation. A
fraction ≤ 0 stops the solve (DIVERGED_FILTER).
A filter may also check end points: ``f.admits(u, u_trial)`` (same local layout) → False
refuses a trial state, and the line search halves it as it does a non-finite energy (any rank
refusing refuses; step expansion stops there). Contact's InversionGuard refuses a step that
inverts a tet that was not inverted. A filter's ``failure_report()`` (None, or message part and failure-record
fields, as a motion's) goes into a failed solve's message.

**Prescribed motions** (``add_prescribed_motion(m)``; contact's rigid bones, fem_skin.contact.motion):
state outside u that a solve moves from where it is to a target, inside Newton (IPC's scripted
motion, ipc-sim/IPC Optimizer::solveSub_IP). Once the boundary values are on g, each iteration
while a motion is off target: ``m.advance_free()`` may move it on by itself (nothing in its way);
the direction solves J d = −(R + Σ lifting) (``m.add_lifting``: J_uX ΔX for its remaining step
ΔX) with the projected tangent; the filters see the combined step (``m.begin_iteration``); the
line search moves it with u (``m.move(α)``) and judges the merit Φ = Π + ρ/2 Σ‖X − X*‖² with
slope ∇Π·d + ``m.energy_slope()`` − ρ ``m.distance2()``, ρ = max(ρ so far, ``m.penalty_floor()``,
2 |∇Π·d + energy slope| / distance²); ``m.accept(α)`` takes the fraction (α = 1 lands exactly on
the target). ``m.after_iteration()`` may change the energy between iterations (contact's κ); Π
and R are then re-evaluated. The state is feasible only with every motion on target. A motion
that gets less than 1e-3 of its remaining way in 8 iterations, or says it is ``m.blocked()``,
fails the solve (DIVERGED_MOTION_BLOCKED); any failure with a motion off target carries ``m.failure_report()``
in the message and ``SolverError.details``; ``m.restore()`` puts it back.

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
- ``"newton_step"`` (with prescribed motions only): IPC's test on the Newton direction, a full
  step with ‖d‖∞ ≤ update_rtol × the mesh's bounding-box diagonal (IPC: 1e-2·bbox·dt). Barrier
  forces make ‖R‖ stall at round-off of stiff pairs while the state no longer moves; on the
  no-contact bicep (bbox 1.37) the last steps of its six solves were 1e-9 to 2.3e-7 and the ones
  before 2.2e-6 to 3.9e-5, so at 1.4e-8 it never ends a solve before the residual test;
- ``"step"``: the Newton direction below stol·‖x‖ (a step a filter or the line search cut to
  nothing is a stall, not convergence).

**Accuracy in length units** (``require_update_below(length)``; the skin asks for a fraction of
its edge length). A residual of rtol·R_ref leaves an error of about rtol·R_ref/k in a mode of
stiffness k, large where the skin is soft (relaxed normal springs, a crumpled membrane), and the
update rule's bound update_rtol·‖u‖ grows with every frame a limb travels; neither says how far
one vertex is from its solution, which is what the skin's anchors follow. With a requirement, a
solve stops by either rule only once the largest component of the next update predicted from the
last full exact step (as for ``"update"``, max over dofs) is at most ``length``; the residual rule
stops as before when there is no such step (the last one was shortened or projected), when the
prediction no longer shrinks by STALLED an iteration (a floor above the length), or after
ACCURACY_WAIT iterations of waiting. Measured on
scenes/lbs_limb.toml (19k triangles, 12 frames, rtol 1e-7, default solver; serial against 2
ranks, every frame): without it the update rule stopped frames 10 and 11 at 10× the others'
residual and the skins 1.4e-3 h apart; gating only that rule, 6e-5 to 4.2e-4 h apart (frame 11,
residual rule, varying with the partition); both rules at 1e-4 h, 7e-7 h, for 72 Newton
iterations instead of 63 (raccoon: 114 instead of 99 over 36 frames; 1e-6 h cost 161, its frames
28–29 converging only linearly). The SNES path (``method = "newtontr"``, PETSc line searches)
keeps its own tests.

**Across frames** one Solver serves a whole run (``new_frame`` before each frame); what a
checkpoint must carry for a resumed run to compute the same is ``state()`` /
``restore_state()``.

A failed solve raises ``SolverError`` (reason, step, residual history, details) and restores
the state.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np
from mpi4py import MPI
from petsc4py import PETSc

from fem_skin.fem import compat
from fem_skin.fem.problem import Problem
from fem_skin.solver.linear import LinearSolver, OptionEntries
from fem_skin.solver.options import STOPS, SolverError, SolverOptions
from fem_skin.solver.snes import PetscSnes

MAX_HALVINGS = 40          # 2⁻⁴⁰ of the Newton step is ~1e-12: give up and report
ARMIJO = 1e-4              # sufficient decrease: Π(x + αd) ≤ Π(x) + ARMIJO·α·∇Π·d
ROUNDOFF = 1e-10           # |ΔΠ| ≤ ROUNDOFF·energy scale: Π cannot tell, ask ‖R‖
NEAR_INCOMPRESSIBLE = 0.499
# Eisenstat-Walker forcing (see _forcing). EW_MAX 1e-8: at 1e-6 the inexact last step moved the
# iterate the "update" criterion stops at (bench box error 1.551e-9; 1.543e-9 at 1e-8, LU 1.544e-9).
EW_FIRST, EW_GAMMA, EW_MAX = 1e-10, 1e-4, 1e-8
KSP_RTOL_FLOOR = 1e-12
# Step expansion (``_expand``): a full projected step whose Π decrease is at least EXPAND_RATIO
# of the linear prediction ∇Π·d is doubled, up to MAX_EXPAND times.
EXPAND_RATIO, MAX_EXPAND = 0.9, 4
# A prescribed motion that gets less than STALL_PROGRESS of its remaining way in STALL_WINDOW
# iterations in a row is blocked (a bone pushed into flesh held on its far side): the solve fails.
STALL_WINDOW, STALL_PROGRESS = 8, 1e-3
# require_update_below holds the residual rule back only while each iteration shrinks the longest
# predicted update below STALLED of the last one, and for ACCURACY_WAIT iterations at most: a
# round-off floor above the length, or slow convergence, must not turn a solve the residual rule
# accepts into DIVERGED_MAX_IT
STALLED = 0.9
ACCURACY_WAIT = 8

LineSearchFilter = Callable[[np.ndarray, np.ndarray], float]   # (u, du) -> admissible fraction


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
    linear_iterations: int = 0          # Krylov iterations over the solve (1 per factorised solve)
    preconditioner_setups: int = 0      # preconditioner / factorisation set-ups over the solve


class Solver:
    """Newton on a compiled ``Problem``; keep one for a whole run (its matrix, KSP, kept AMG
    hierarchy and force scale serve every solve)::

        solver = Solver(problem)
        for k in range(1, steps + 1):
            end.value = k * pull / steps      # a fem.Constant the problem's Dirichlet BC reads
            stats = solver.solve(step=k)      # from the state as it is

    ``solve`` takes the state to equilibrium under the current boundary values and carries the
    boundary increment itself (module docstring); moving constrained dofs first only costs
    iterations."""
    _count = 0

    def __init__(self, problem: Problem, options: SolverOptions | None = None):
        self.problem = problem
        self.options = opts = options or SolverOptions()
        problem.set_hessian_projection(opts.hessian_projection)
        self.filters: list[LineSearchFilter] = []
        self.motions: list = []
        # With prescribed motions (contact's bones): step expansion (``_expand``) and the
        # "newton_step" stop; off elsewhere, so scenes without them solve as they always did.
        self.expand = self.step_stop = False
        Solver._count += 1
        entries = OptionEntries(f"fem_skin_{Solver._count}_")
        self.linear = LinearSolver(problem, opts.linear_solver, opts.petsc_options, entries)
        self._snes: PetscSnes | None = None
        try:
            if opts.in_snes:
                self._snes = PetscSnes(problem, opts, entries, self._filter_fraction)
                self.linear.adopt(self._snes.ksp)
            else:
                self.linear.create_ksp()
        except PETSc.Error as e:
            entries.release()
            raise self.linear.refused(e) from None
        self._force_scale = None
        self.max_update: float | None = None     # require_update_below

    @property
    def linear_solver(self) -> str:
        """The linear solver in use (``choose_linear_solver``'s pick, or what it switched to)."""
        return self.linear.name

    @property
    def linear_solver_reason(self) -> str:
        return self.linear.reason

    # -- across frames -------------------------------------------------------------------------
    def new_frame(self) -> None:
        """The frame loop calls this before every frame, so the kept solver computes what a new
        one would (``LinearSolver.new_frame``: GAMG's aggregation is rebuilt)."""
        self.linear.new_frame()

    def state(self) -> dict:
        """What this solver carries from frame to frame and a new one would not have: the
        linear solver ("auto" may have switched to a factorisation) and the force scale (the
        unit of atol, fixed at the first solve; absent before it)."""
        state = {"linear_solver": self.linear.name}
        if self._force_scale is not None:
            state["force_scale"] = self._force_scale
        return state

    def restore_state(self, state: dict) -> None:
        """Inverse of ``state``: this solver then computes what the one that gave it would."""
        name = str(state["linear_solver"])
        if name != self.linear.name:        # "auto" had switched to a factorisation
            self.linear.use(name)
        fs = state.get("force_scale")
        self._force_scale = None if fs is None else float(fs)

    def add_line_search_filter(self, f: LineSearchFilter) -> None:
        """Register f(u, du) -> admissible fraction of du in (0, 1] (see the module docstring)."""
        if self._snes is not None and self.options.method == "newtontr":
            raise ValueError("line-search filters need solver.method = 'newtonls' (the trust "
                             "region takes no step fractions)")
        self.filters.append(f)

    def add_prescribed_motion(self, m) -> None:
        """Register a prescribed motion (see "Prescribed motions" in the module docstring)."""
        if self._snes is not None:
            raise ValueError("prescribed motions (contact's moving bones) need the own Newton: "
                             "solver.method = 'newtonls' with line_search = 'backtracking' or "
                             "'basic'")
        self.motions.append(m)
        self.expand = self.step_stop = True

    def require_update_below(self, length: float) -> None:
        """Stop a solve only when the predicted next Newton update is at most ``length`` in every
        dof (see the module docstring); the smallest requirement holds."""
        if not (length > 0.0 and math.isfinite(length)):
            raise ValueError(f"require_update_below: {length!r} is not a positive length")
        self.max_update = length if self.max_update is None else min(self.max_update, length)

    # -- solve ---------------------------------------------------------------------------------
    def solve(self, step=None) -> SolveStats:
        p = self.problem
        p.timers.reset()
        t0 = time.perf_counter()
        self._t_linear = 0.0
        self._n_projected = self._n_cuts = self._n_expanded = self._n_krylov = 0
        setups = self.linear.setups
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
        self._failure_text, self._failure_details = "", {}
        try:
            if self._snes is not None:
                it, ok, reason, residuals = self._snes.solve()
                self._t_linear, self._n_projected = self._snes.t_linear, self._snes.n_projected
            else:
                it, ok, reason, residuals = self._newton(e0)
        except BaseException:
            for m in self.motions:
                m.restore()
            raise
        finally:
            self.linear.entries.release()
        energy = p.energy() if ok else float("nan")
        stats = SolveStats(it, ok, reason, residuals[-1] if residuals else float("nan"), energy,
                           list(residuals), p.timers.assembly, self._t_linear, p.timers.springs,
                           time.perf_counter() - t0, self.linear.name, self.linear.reason,
                           self._n_projected, self._n_cuts, STOPS.get(reason, ""),
                           self._n_krylov, self.linear.setups - setups)
        if not ok:
            for m in self.motions:
                m.restore()
            backup.copy(u_vec)
            p.u.x.scatter_forward()
            p.refresh_fields()
            hist = ", ".join(f"{r:.3e}" for r in residuals)
            raise SolverError(f"step {step}: Newton did not converge ({reason}) after "
                              f"{it} iterations{self._failure_text}; residual history [{hist}]; "
                              f"the state before the step was restored{self._hint()}", reason,
                              step, list(residuals), self._failure_details)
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
        newton_step = None          # (‖δ‖, ‖R_free‖ before it, max|δ|) of a full exact feasible step
        held = []                   # the longest predicted updates require_update_below held back
        update_rtol = opts.update_rtol if opts.update_rtol is not None else 10.0 * opts.rtol
        motions = self.motions
        step_tol = update_rtol * self._length_scale() if self.step_stop else 0.0
        rho = 0.0                   # the merit's penalty weight while a motion moves
        moved = []                  # the fraction of its remaining way each motion step took
        for it in range(opts.max_iterations + 1):
            bc_ok = self._bc_gap(x) <= self._bc_tol
            if bc_ok and any([m.advance_free() for m in motions if not m.on_target()]):
                # a motion moved on by itself (nothing in its way): Π and R changed here
                e = p.energy()
                self._assemble_residual(x)
            on_target = all(m.on_target() for m in motions)
            feasible = bc_ok and on_target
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
                # require_update_below holds the residual rule back while the predicted largest
                # update exceeds the length and still shrinks (not at a round-off floor), for
                # at most ACCURACY_WAIT iterations
                longest = self._predicted_longest_update(newton_step, r_free)
                if (longest is None or longest <= self.max_update or len(held) >= ACCURACY_WAIT
                        or (held and longest > STALLED * held[-1])):
                    return it, True, "CONVERGED", residuals
                held.append(longest)
            if (feasible and newton_step is not None and r_free < newton_step[1]
                    and r_free <= update_rtol * r_ref):
                # the next update, predicted from this residual and the last step's compliance
                predicted = newton_step[0] * r_free / newton_step[1]
                longest = self._predicted_longest_update(newton_step, r_free)
                if predicted <= update_rtol * x.norm() and (longest is None or longest <= self.max_update):
                    return it, True, "CONVERGED_UPDATE", residuals
            newton_step = None
            if it == opts.max_iterations:
                self._motion_failure()
                return it, False, "DIVERGED_MAX_IT", residuals
            eta = self._forcing(residuals, r_ref)
            # Motions move once the boundary values are on g (their step and the boundary
            # increment would otherwise share one line search with two meanings). While they
            # move, the merit judges the step, not its own descent, so the tangent is the
            # projected one (IPC projects every Hessian): the flesh's part of the step is the
            # response of a convex model, never a jump along a negative curvature.
            lift = bc_ok and not on_target
            for m in motions:
                m.begin_iteration(lift)
            projected = project_next or lift
            ok, slope = self._direction(d, r, projected, eta, lift)
            descent = ok and (not feasible or slope < 0)
            if not descent and not projected:
                projected = True
                ok, slope = self._direction(d, r, projected, eta, lift)
                descent = ok and (not feasible or slope < 0)
            if not ok:
                self._motion_failure()
                return it, False, f"DIVERGED_LINEAR_SOLVE ({self.linear.failure()})", residuals
            # Constrained rows of the step exactly g − x_b: a Krylov solve leaves them off by its
            # tolerance, which would move a feasible state off g (and out of the energy tests).
            compat.fpetsc.set_bc(d, p.bcs, x)
            if projected:
                self._n_projected += 1
            newton_step = ((d.norm(), r_free, d.norm(PETSc.NormType.INFINITY))
                           if feasible and descent and not projected else None)
            if not descent:
                # Even the projected tangent gives no descent (a Python term's indefinite
                # Hessian, or round-off): steepest descent, scaled to the Newton step's length.
                scale = d.norm() / max(r.norm(), 1e-300)
                r.copy(d)
                d.scale(-scale)
                slope = -scale * r.dot(r)
            alpha_max = self._filter_fraction(x, d)
            if not alpha_max > 0.0:
                self._motion_failure()
                return it, False, "DIVERGED_FILTER (a line-search filter admits no step)", residuals
            merit = None
            if lift:
                # Φ = Π + ρ/2 Σ‖X − X*‖² along (d, ΔX): ρ at least the motions' floor (a stiff
                # pull, IPC's ρ) and large enough that the combined step descends.
                slope = slope + sum(m.energy_slope() for m in motions)
                w = sum(m.distance2() for m in motions)
                rho = max(rho, 2.0 * abs(slope) / max(w, 1e-300),
                          max(m.penalty_floor() for m in motions))
                merit = (rho, w)
                slope = slope - rho * w
            alpha, e_new, have_r = self._line_search(x, d, trial, e, slope, bc_ok, alpha_max,
                                                     r_free, merit)
            if (self.expand and projected and feasible and alpha == 1.0
                    and opts.line_search == "backtracking"
                    and e_new - e <= EXPAND_RATIO * slope < 0.0):
                alpha, e_new, have_r = self._expand(x, d, trial, e, slope, e_new, have_r)
            if alpha == 0.0:
                self._motion_failure()
                return it, False, ("DIVERGED_LINE_SEARCH (no step of 2^-40 of the Newton step "
                                   "lowers the energy)" if bc_ok else
                                   "DIVERGED_NONFINITE (every step fraction from the boundary "
                                   "increment gives a non-finite energy)"), residuals
            trial.copy(x)                             # the problem's state is x already
            if alpha != 1.0:
                newton_step = None                    # shortened or expanded: no Newton model
            if not bc_ok and alpha == 1.0:
                compat.fpetsc.set_bc(x, p.bcs)        # exactly on g (round-off of x + (g − x))
                p.set_state(x)
                have_r = False
            e = e_new
            changed = False
            if merit is not None:
                for m in motions:
                    changed |= bool(m.accept(alpha))
            for m in motions:
                # the energy may change between iterations, never within (contact's κ)
                changed |= bool(m.after_iteration())
            if changed:
                e = p.energy()
                have_r = False
            if mode == "adaptive":
                project_next = alpha < alpha_max
            if not have_r:
                self._assemble_residual(x)
            if merit is not None:
                moved.append(alpha)
                off = [m for m in motions if not m.on_target()]
                stalled = len(moved) >= STALL_WINDOW and sum(moved[-STALL_WINDOW:]) < STALL_PROGRESS
                if off and (stalled or any(m.blocked() for m in off)):
                    self._motion_failure()
                    residuals.append(self._free_norm(r, slice(None)))
                    return it + 1, False, ("DIVERGED_MOTION_BLOCKED (a prescribed motion stopped "
                                           "making way: its last steps took "
                                           + ", ".join(f"{a:.1e}" for a in moved[-4:])
                                           + " of its remaining way)"), residuals
            if (self.step_stop and feasible and alpha == 1.0 and not changed
                    and d.norm(PETSc.NormType.INFINITY) <= step_tol):
                # IPC's Newton-step test: the full step's ∞-norm below update_rtol × the scene's
                # bounding-box diagonal (where IPC uses 1e-2·bbox·dt). On the no-contact
                # bicep the residual test always ends a solve first.
                residuals.append(self._free_norm(r, slice(None)))
                done = self._converged(self._free_norm(r), r_ref)     # the residual agrees
                return it + 1, True, "CONVERGED" if done else "CONVERGED_NEWTON_STEP", residuals
            # The Newton direction itself below round-off; a step that a filter or the line
            # search cut to nothing is a stall, not convergence (the residual says so).
            if feasible and d.norm() <= opts.stol * x.norm():
                residuals.append(self._free_norm(r, slice(None)))
                return it + 1, True, "CONVERGED_SNORM_RELATIVE", residuals
        return opts.max_iterations, False, "DIVERGED_MAX_IT", residuals

    def _motion_failure(self) -> None:
        """What stopped the prescribed motions still off target, and what the filters refused
        (``failure_report``, where a filter has one: message part, record fields)."""
        for f in self.filters:
            rep = f.failure_report() if hasattr(f, "failure_report") else None
            if rep is not None:
                self._failure_text += f"; {rep[0]}"
                self._failure_details.update(rep[1])
        for m in self.motions:
            if not m.on_target():
                text, details = m.failure_report()
                self._failure_text += f"; {text}"
                self._failure_details.update(details)

    def _length_scale(self) -> float:
        """The diagonal of the mesh's bounding box over all ranks (IPC's bbox)."""
        X = self.problem.mesh.X[: self.problem.mesh.num_dofs_owned]
        comm = self.problem.comm
        lo = X.min(axis=0) if len(X) else np.full(3, np.inf)
        hi = X.max(axis=0) if len(X) else np.full(3, -np.inf)
        # buffer reductions: the pickled allreduce cannot take the MIN of two arrays
        comm.Allreduce(MPI.IN_PLACE, lo, op=MPI.MIN)
        comm.Allreduce(MPI.IN_PLACE, hi, op=MPI.MAX)
        return float(np.linalg.norm(hi - lo))

    def _predicted_longest_update(self, newton_step, r_free: float) -> float | None:
        """The largest component of the next update, predicted from the last full exact step
        (scaled by the residual's decrease), where ``require_update_below`` asks for it; None
        without a requirement or without such a step."""
        if self.max_update is None or newton_step is None:
            return None
        return newton_step[2] * r_free / newton_step[1]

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
        if not self.linear.krylov:
            return 0.0
        target = self.options.rtol * r_ref / max(residuals[-1], 1e-300)
        eta = EW_FIRST if len(residuals) < 2 else \
            EW_GAMMA * (residuals[-1] / max(residuals[-2], 1e-300)) ** 2
        return float(np.clip(eta, max(KSP_RTOL_FLOOR, 0.1 * target), EW_MAX))

    def _direction(self, d, r, projected: bool, eta: float = 0.0, lift: bool = False):
        """Solve J d = −R with the exact or projected tangent; (solved, ∇Π·d). ``lift``: the
        prescribed motions still have their step ΔX to take, so J d = −(R + J_uX ΔX), the
        response of u to that step (their lifting, as the boundary increment's)."""
        p = self.problem
        p.assemble_jacobian(p.A, projected=projected)
        if self._force_scale is None:
            self._force_scale = self._diag_force_scale()
        self.linear.set_forcing(eta)
        rhs = r
        if lift:
            rhs = r.copy()
            with rhs.localForm() as bl:
                arr = bl.array_w.reshape(-1, 3)
                for m in self.motions:
                    m.add_lifting(arr)
        t0 = time.perf_counter()
        ok = self.linear.solve(rhs, d)
        self._t_linear += time.perf_counter() - t0
        self._n_krylov += self.linear.iterations
        if rhs is not r:
            rhs.destroy()
        ok = ok and math.isfinite(d.norm())
        if not ok and self.linear.switch_to_direct(projected):
            return self._direction(d, r, projected, eta, lift)
        return ok, (r.dot(d) if ok else math.nan)

    def _line_search(self, x, d, trial, e0, slope, feasible, alpha, r_free, merit=None):
        """(accepted fraction or 0, energy there, whether p.b already holds the residual there).
        ``merit = (ρ, w)``: the prescribed motions move with the step, and Armijo judges
        Φ(α) = Π(α) + ρ/2 (1 − α)² w (w = Σ‖X − X*‖²) instead of Π; the energy returned is Π."""
        p, opts = self.problem, self.options
        armijo = feasible and opts.line_search == "backtracking"
        moving = merit is not None
        phi0 = e0 + (0.5 * merit[0] * merit[1] if moving else 0.0)
        for _ in range(MAX_HALVINGS):
            trial.waxpy(alpha, d, x)
            if not self._admitted(x, trial):
                alpha *= 0.5
                self._n_cuts += 1
                continue
            if moving:
                for m in self.motions:
                    m.move(alpha)
            p.set_state(trial)
            e = p.energy()
            if math.isfinite(e):
                phi = e + (0.5 * merit[0] * (1.0 - alpha) ** 2 * merit[1] if moving else 0.0)
                if not armijo or phi <= phi0 + ARMIJO * alpha * slope:
                    return alpha, e, False
                if not moving and abs(e - e0) <= ROUNDOFF * max(abs(e0), abs(e), p.energy_scale):
                    # Π cannot resolve this step: accept it if it lowers the residual.
                    self._assemble_residual(trial)
                    if self._free_norm(p.b) < r_free:
                        return alpha, e, True
            alpha *= 0.5
            self._n_cuts += 1
        if moving:
            for m in self.motions:
                m.move(0.0)
        p.set_state(x)
        self._assemble_residual(x)
        return 0.0, e0, True

    def _expand(self, x, d, trial, e0, slope, e1, have_r):
        """The full projected step lowered Π by more than EXPAND_RATIO of its linear prediction
        (a quadratic model's own step gives 1/2): the tangent is far stiffer than Π along d.
        That is a projected tangent in a soft, rolling mode (a muscle on a convex bone), which
        otherwise creeps at steps of 1e-3 for dozens of iterations. Try 2d, 4d, … (each
        admitted by the filters in full) while Π keeps falling that steeply; the best is taken.
        Returns (α, Π there, whether p.b holds the residual there)."""
        p = self.problem
        best, e_best = 1.0, e1
        alpha = 1.0
        for _ in range(MAX_EXPAND):
            alpha *= 2.0
            d.scale(alpha)
            admitted = self._filter_fraction(x, d) >= 1.0
            d.scale(1.0 / alpha)
            if not admitted:
                break
            trial.waxpy(alpha, d, x)
            if not self._admitted(x, trial):
                break
            p.set_state(trial)
            e = p.energy()
            if not (math.isfinite(e) and e < e_best):
                break
            best, e_best = alpha, e
            if e - e0 > EXPAND_RATIO * alpha * slope:
                break                                 # the curvature shows: stop growing
        self._n_expanded += best > 1.0
        trial.waxpy(best, d, x)
        p.set_state(trial)
        return best, e_best, have_r and best == 1.0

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

    def _admitted(self, x, trial) -> bool:
        """Every filter's end-point check (``admits``) accepts the trial state, on every rank."""
        guards = [f.admits for f in self.filters if hasattr(f, "admits")]
        if not guards:
            return True
        trial.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)
        with x.localForm() as xl, trial.localForm() as tl:
            u_loc, v_loc = xl.getArray(readonly=True), tl.getArray(readonly=True)
            ok = all(bool(g(u_loc, v_loc)) for g in guards)
        return bool(self.problem.comm.allreduce(ok, op=MPI.LAND))

    # -- helpers -------------------------------------------------------------------------------
    def _assemble_residual(self, x):
        """The residual at x; the lifting only while x is off g (on g it is exactly zero)."""
        self.problem.assemble_residual(x, self.problem.b, lifting=self._bc_gap(x) > 0.0)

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


def _fmt_cells(cells, n=10):
    cells = list(map(int, cells))
    return ", ".join(map(str, cells[:n])) + (f" … ({len(cells)} in all)" if len(cells) > n else "")
