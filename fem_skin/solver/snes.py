"""The PETSc SNES path of a Solver: ``method = "newtontr"`` (trust region) and ``newtonls`` with
PETSc's own line searches (``bt``, ``l2``, ``cp``).

SNES starts from the boundary values applied to the state (``start_on_boundary_values``), not
from the boundary increment carried by the linearised step as our Newton does (newton.py).
Moving the constrained dofs alone crushes the outer element layer, which costs Newton iterations
(the README's example: 21 instead of 6), so the Problem offers no such call: only this path, and
tests that start feasible on purpose, use it.
Line-search filters shorten PETSc's step in its pre-check (``newtonls`` only: the trust region
takes no step fractions). The tangent is projected while the residual is above 10⁻³ of its
first value under ``projected_newton = "adaptive"``, always under ``true``.
"""
from __future__ import annotations

import math
import time
from typing import Callable

from petsc4py import PETSc

from fem_skin.fem import compat
from fem_skin.fem.problem import Problem
from fem_skin.solver.linear import OptionEntries
from fem_skin.solver.options import SolverOptions


def start_on_boundary_values(problem: Problem) -> None:
    """Move the constrained dofs of the problem's state onto their prescribed values (the rest
    of the body stays where it is)."""
    x = compat.petsc_vec(problem.u)
    compat.fpetsc.set_bc(x, problem.bcs)
    problem.u.x.scatter_forward()


class PetscSnes:
    """One SNES on ``problem``, its options entered under ``entries``' prefix. After each
    ``solve``: ``t_linear`` (its time outside our assembly) and ``n_projected`` (projected
    tangents)."""

    def __init__(self, problem: Problem, options: SolverOptions, entries: OptionEntries,
                 filter_fraction: Callable):
        self.problem, self.options = problem, options
        self._filter_fraction = filter_fraction     # (x, d) -> admissible fraction of d
        self.residuals: list[float] = []
        self.t_linear, self.n_projected = 0.0, 0
        p, opts = problem, options
        snes = PETSc.SNES().create(p.comm)
        snes.setOptionsPrefix(entries.prefix)
        entries.add("snes_type", opts.method)
        if opts.method == "newtonls":
            # With an objective set, PETSc's bt tests decrease of the energy, not of ‖R‖.
            entries.add("snes_linesearch_type", opts.line_search)
            snes.setLineSearchPreCheck(self._precheck)
        snes.setTolerances(rtol=opts.rtol, atol=opts.atol, stol=opts.stol,
                           max_it=opts.max_iterations)
        snes.setFunction(lambda s, x, b: (p.set_state(x), p.assemble_residual(x, b)), p.b)
        snes.setJacobian(self._jacobian, p.A)
        if opts.method == "newtonls":
            # Not for the trust region: PETSc >= 3.21 then judges its steps by the energy,
            # whose change near the solution is below roundoff, and ends in DIVERGED_TR_DELTA
            # at 1e-10; older PETSc ignores the objective there and judges by ‖R‖ (as now).
            snes.setObjective(self._objective)
        snes.setMonitor(lambda s, it, fnorm: self.residuals.append(float(fnorm)))
        snes.setFromOptions()
        self.snes = snes

    @property
    def ksp(self) -> PETSc.KSP:
        return self.snes.getKSP()

    def _jacobian(self, snes, x, A, P):
        p = self.problem
        p.set_state(x)
        mode = self.options.projected_newton
        r = self.residuals
        projected = mode is True or (mode == "adaptive" and not (r and r[-1] <= 1e-3 * r[0]))
        self.n_projected += projected
        p.assemble_jacobian(A, projected=projected)

    def _objective(self, snes, x):
        self.problem.set_state(x)
        e = self.problem.energy()
        return e if math.isfinite(e) else math.inf

    def _precheck(self, x, y):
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

    def solve(self) -> tuple[int, bool, str, list[float]]:
        """(iterations, converged, PETSc's reason, residual history); the state is the solution
        when converged."""
        p = self.problem
        start_on_boundary_values(p)
        self.residuals = []
        self.n_projected = 0
        x = compat.petsc_vec(p.u).copy()
        t0 = time.perf_counter()
        self.snes.solve(None, x)
        self.t_linear = time.perf_counter() - t0 - p.timers.assembly - p.timers.springs
        reason = self.snes.getConvergedReason()
        names = {v: k for k, v in vars(PETSc.SNES.ConvergedReason).items() if isinstance(v, int)}
        ok = reason > 0
        if ok:
            p.set_state(x)
        x.destroy()
        return self.snes.getIterationNumber(), ok, names.get(reason, str(reason)), self.residuals
