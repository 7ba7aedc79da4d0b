"""What a scene may ask of the solver: ``SolverOptions``, the lists of choices it is checked
against, the names of the stopping rules, and ``SolverError``.

No PETSc here (``tests/test_architecture.py`` checks it): the scene schema
(``fem_skin.run.scene.SOLVER``) validates against these same lists before anything is built, and
reading an option needs no linear algebra. The rules the options select are stated by their code:
Newton, line search, convergence and forcing in ``newton.py``, the linear-solver policy in
``linear.py``, the PETSc SNES path in ``snes.py``.
"""
from __future__ import annotations

from dataclasses import dataclass, field

# Each list of choices is written here once; the scene schema and the validation below read it.
METHODS = ("newtonls", "newtontr")
LINE_SEARCHES = ("backtracking", "bt", "l2", "cp", "basic")
PETSC_LINE_SEARCHES = ("bt", "l2", "cp")          # run in PETSc SNES (snes.py)
LINEAR_SOLVERS = ("auto", "mumps", "mumps-cholesky", "cg-gamg", "cg-hypre", "gmres-ilu")
PROJECTED_NEWTON = (True, False, "adaptive")
HESSIAN_PROJECTIONS = ("abs", "clamp")

# The rule that ended a solve (``SolveStats.stop``), by the reason our Newton or PETSc's SNES
# gives; see newton.py for the rules.
STOPS = {"CONVERGED": "residual", "CONVERGED_UPDATE": "update", "CONVERGED_SNORM_RELATIVE": "step",
         "CONVERGED_NEWTON_STEP": "newton_step",
         "CONVERGED_FNORM_RELATIVE": "residual", "CONVERGED_FNORM_ABS": "residual"}   # own, SNES


class SolverError(RuntimeError):
    """A failed solve: the reason (a PETSc-style name such as DIVERGED_LINE_SEARCH), the step
    the caller named, the residual history and ``details`` (plain values for the run's failure
    record: which prescribed motion stopped short, how far, how close it came). The state
    before the solve is restored."""

    def __init__(self, message: str, reason: str, step, residuals: list[float],
                 details: dict | None = None):
        super().__init__(message)
        self.reason, self.step, self.residuals = reason, step, residuals
        self.details = dict(details or {})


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
                             ("hessian_projection", HESSIAN_PROJECTIONS)):
            if getattr(self, key) not in allowed:
                raise ValueError(f"solver.{key} = {getattr(self, key)!r}: expected one of "
                                 f"{', '.join(map(repr, allowed))}")
        if self.projected_newton not in PROJECTED_NEWTON:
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

    @property
    def in_snes(self) -> bool:
        """The trust region and PETSc's own line searches run in PETSc SNES (snes.py)."""
        return self.method == "newtontr" or self.line_search in PETSC_LINE_SEARCHES
